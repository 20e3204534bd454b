"""Feeder: the offline runner's odometry chunks, stamp conversions, scans, latency figures."""

from __future__ import annotations

import numpy as np
import pytest

from raspectloc_common.messages import Header, ProbeScan
from raspectloc_common.spectra import SpectralAxis
from services.localiser.feeder import (
    LatencyWindow,
    OdometryFeeder,
    ScanRing,
    engine_scan,
    ns_to_s,
    s_to_ns,
)


class _Recorder:
    def __init__(self) -> None:
        self.chunks: list[np.ndarray] = []

    def add_odometry(self, stamps, poses) -> None:
        assert poses.shape == (len(stamps), 3)
        self.chunks.append(np.array(stamps))


def _offline_chunks(odom_t: np.ndarray, scan_t: np.ndarray) -> list[np.ndarray]:
    """experiment.run_scenario's feeding, as a plain loop."""
    chunks, fed = [], 0
    for t_end in scan_t:
        upto = min(int(np.searchsorted(odom_t, t_end, side="right")) + 1, len(odom_t))
        if upto > fed:
            chunks.append(odom_t[fed:upto])
            fed = upto
    return chunks


@pytest.mark.parametrize("interleaved", [False, True])
def test_chunks_match_the_offline_runner(interleaved):
    rng = np.random.default_rng(4)
    odom_t = np.arange(0, 300) * 0.02
    scan_t = np.sort(np.concatenate([odom_t[::7], rng.uniform(0, 5.9, 20), [0.011, 0.013]]))
    feeder, engine = OdometryFeeder(), _Recorder()
    j = 0
    for t_end in scan_t:
        while j < len(odom_t) and (not interleaved or odom_t[j] <= t_end + 0.025):
            feeder.push(float(odom_t[j]), (0.0, 0.0, 0.0))
            j += 1
        assert feeder.ready_for(t_end)
        feeder.feed(engine, t_end)
    expected = _offline_chunks(odom_t, scan_t)
    assert len(engine.chunks) == len(expected)
    for got, want in zip(engine.chunks, expected, strict=True):
        np.testing.assert_array_equal(got, want)


def test_stale_and_repeated_odometry_is_rejected_and_counted():
    feeder = OdometryFeeder()
    assert feeder.push(1.0, (0, 0, 0)) and feeder.push(2.0, (0, 0, 0))
    assert not feeder.push(2.0, (1, 0, 0)) and not feeder.push(0.5, (1, 0, 0))
    assert (feeder.received, feeder.rejected, feeder.pending) == (2, 2, 2)
    assert not feeder.ready_for(2.0) and feeder.ready_for(1.5)
    assert feeder.ready_for(2.0, exact=False) and not feeder.ready_for(2.1, exact=False)


def test_ns_round_trip_is_exact_for_whole_nanosecond_stamps():
    t = np.arange(0, 100_000) / 50.0  # 50 Hz stamps as the sim makes them (t0 + k / rate)
    back = np.array([ns_to_s(s_to_ns(v)) for v in t])
    np.testing.assert_array_equal(back, t)
    multiplied = np.array([s_to_ns(v) * 1e-9 for v in t])
    assert np.mean(multiplied != t) > 0.1  # why ns_to_s divides
    assert ns_to_s(np.array([1_500_000_000])).tolist() == [1.5]
    assert s_to_ns(1.0000000004) == 1_000_000_000


def _scan(axis: SpectralAxis, spectra: np.ndarray) -> ProbeScan:
    r = spectra.shape[0]
    return ProbeScan(header=Header(), stamps_ns=np.arange(r) * 10**8, bearings=np.zeros(r),
                     ranges=np.full(r, np.nan), spectra=spectra, has_spectrum=np.ones(r, bool),
                     axis=axis, integration_time_s=0.1, laser_power_mw=1.0)  # fmt: skip


def test_engine_scan_converts_stamps_and_resamples_other_axes():
    axis = SpectralAxis.linear(100.0, 200.0, 11)
    spectra = np.tile(np.linspace(0, 10, 11), (2, 1)).astype(np.float32)
    same = engine_scan(_scan(axis, spectra), axis)
    assert same.counts.dtype == np.float64 and same.stamps.tolist() == [0.0, 0.1]
    fine = SpectralAxis.linear(100.0, 200.0, 21)
    other = engine_scan(_scan(axis, spectra), fine)
    np.testing.assert_allclose(other.counts[0], np.linspace(0, 10, 21))


def test_latency_window_percentiles():
    window = LatencyWindow(size=100)
    assert window.summary("x") == {"x_count": 0}
    for v in range(1, 201):
        window.add(v / 1000)
    s = window.summary("x")
    assert s["x_count"] == 200 and s["x_last_s"] == 0.2 and s["x_max_s"] == 0.2
    assert s["x_p50_s"] == pytest.approx(np.percentile(np.arange(101, 201) / 1000, 50))


def test_scan_ring_drops_the_oldest_and_counts():
    axis = SpectralAxis.linear(100.0, 200.0, 11)
    ring = ScanRing(capacity=2)
    scans = [_scan(axis, np.full((1, 11), float(i))) for i in range(3)]
    for scan in scans:
        ring.push(scan)
    assert ring.dropped == 1
    first, second = ring.get(0.0), ring.get(0.0)
    assert first[0] is scans[1] and second[0] is scans[2] and first[1] <= second[1]
    assert ring.get(0.01) is None


class _Buffered:
    """The engine's own odometry buffer behind add_odometry (it refuses stamps that do not
    increase)."""

    def __init__(self) -> None:
        from raspectloc_common.mcl.odometry_buffer import OdometryBuffer

        self.odometry = OdometryBuffer(60.0)
        self.chunks: list[np.ndarray] = []

    def add_odometry(self, stamps, poses) -> None:
        self.odometry.add(stamps, poses)
        self.chunks.append(np.array(stamps))


def test_extrapolation_follows_the_last_step_and_later_samples_stay_increasing():
    # Constant velocity 0.5 m/s along x with a turn through +-pi: the extrapolated sample lies
    # on the line, the late sample at its stamp is dropped, the next one fed as usual.
    feeder, engine = OdometryFeeder(), _Buffered()
    for k in range(3):
        feeder.push(0.02 * k, (0.01 * k, -2.0, np.pi - 0.05 + 0.04 * k))
    assert not feeder.ready_for(0.05, exact=False)
    assert not feeder.ready_for(0.05, exact=False, extrapolate_s=0.005)  # 10 ms ahead
    assert not feeder.ready_for(0.05, exact=True, extrapolate_s=0.02)  # lock-step waits
    assert feeder.ready_for(0.05, exact=False, extrapolate_s=0.02)
    assert feeder.feed(engine, 0.05, extrapolate_s=0.02) == 4
    assert feeder.counts["extrapolated"] == 1
    np.testing.assert_array_equal(engine.chunks[-1], [0.05])
    pose = engine.odometry.at([0.05])[0]
    np.testing.assert_allclose(pose[:2], [0.025, -2.0], atol=1e-12)
    assert pose[2] == pytest.approx(float(np.angle(np.exp(1j * (np.pi - 0.05 + 0.1)))), abs=1e-12)
    feeder.push(0.05, (0.025, -2.0, 0.0))  # in flight while the scan went ahead: superseded
    feeder.push(0.06, (0.03, -2.0, np.pi - 0.05 + 0.12))
    assert feeder.ready_for(0.055) and feeder.feed(engine, 0.055, extrapolate_s=0.02) == 1
    assert feeder.counts["superseded"] == 1
    np.testing.assert_array_equal(engine.chunks[-1], [0.06])
    assert engine.odometry.covers(np.array([0.0, 0.06]))


def test_extrapolation_needs_two_samples_of_the_current_time_line():
    feeder, engine = OdometryFeeder(), _Buffered()
    feeder.push(1.0, (0.0, 0.0, 0.0))
    assert not feeder.ready_for(1.01, exact=False, extrapolate_s=0.05)
    assert feeder.feed(engine, 1.01, extrapolate_s=0.05) == 1  # the one sample, nothing made up
    assert feeder.counts["extrapolated"] == 0
    feeder.push(1.02, (0.01, 0.0, 0.0))
    assert feeder.ready_for(1.03, exact=False, extrapolate_s=0.05)
    assert not feeder.ready_for(1.08, exact=False, extrapolate_s=0.05)  # beyond the horizon


def test_a_rebased_time_line_does_not_extrapolate_from_the_old_one():
    from services.localiser.feeder import OdometryPolicy

    feeder = OdometryFeeder(OdometryPolicy(rebase_after=3))
    for k in range(3):
        feeder.push(100.0 + 0.02 * k, (0.02 * k, 0.0, 0.0), arrival_s=float(k))
    for k in range(3):  # the clock stepped back to 0: rejected twice, then a new time line
        feeder.push(0.02 * k, (1.0, 0.0, 0.0), arrival_s=3.0 + k)
    assert feeder.rebased and feeder.counts["rebases"] == 1
    assert not feeder.ready_for(0.05, exact=False, extrapolate_s=0.05)  # one sample on it
    feeder.push(0.06, (1.0, 0.0, 0.0), arrival_s=6.0)
    assert feeder.ready_for(0.07, exact=False, extrapolate_s=0.05)
