"""No reading wasted: the bounded readings buffer, and gated scans' readings at the next update."""

import numpy as np
import pytest

from raspectloc_common.geometry import compose
from raspectloc_common.mcl.filter import MaterialMcl, Scan
from raspectloc_common.mcl.params import FilterParams
from raspectloc_common.mcl.readings import Readings, ReadingsBuffer
from raspectloc_common.sim.probe import ProbePhysicsParams, ProbeSimulator
from raspectloc_common.spectra import PreprocessingParams, Preprocessor


def _readings(t0, n, m=2):
    stamps = t0 + 0.01 * np.arange(n)
    return Readings(
        stamps,
        np.zeros(n),
        np.full(n, np.nan),
        np.ones(n, bool),
        np.full((n, m), 0.5),
        np.ones(n, bool),
    )


def test_the_buffer_never_exceeds_its_bound_and_drops_the_oldest_first():
    buffer = ReadingsBuffer(max_readings=25, max_age_s=100.0)
    for k in range(10):
        buffer.add(_readings(float(k), 7))
        assert len(buffer) <= 25
    assert len(buffer) == 25 and buffer.dropped_count == 70 - 25 and buffer.dropped_age == 0
    kept = Readings.concatenate(buffer.take())
    # The newest 25: the last 3 scans whole and the newest 4 of the one before.
    np.testing.assert_allclose(kept.stamps[:4], 6.0 + 0.01 * np.arange(3, 7))
    assert kept.stamps[-1] == pytest.approx(9.06) and len(buffer) == 0
    # A single scan larger than the bound keeps its newest readings.
    buffer.add(_readings(20.0, 40))
    assert len(buffer) == 25 and buffer.oldest_stamp == pytest.approx(20.15)


def test_the_buffer_drops_readings_older_than_its_age():
    buffer = ReadingsBuffer(max_readings=1000, max_age_s=2.0)
    for k in range(5):
        buffer.add(_readings(float(k), 10))
    assert buffer.oldest_stamp == pytest.approx(2.09) and buffer.dropped_age == 29
    parts = buffer.take(newest_stamp=5.5)
    assert sum(len(p) for p in parts) == 10 and buffer.dropped_age == 40


def _filter_run(room, accumulate, steps=10, readings_per_scan=12, **overrides):
    """A drive east at 0.1 m per scan: the 0.25 m gate passes every third scan or so."""
    params = FilterParams(
        particles=200,
        update_min_d=0.25,
        update_min_a=1.0,
        accumulate_readings=accumulate,
        **overrides,
    )
    mcl = MaterialMcl(room, params, Preprocessor(PreprocessingParams(), room.axis), 0)
    start = np.array([2.0, 3.0, 0.0])
    mcl.initialise_gaussian(start, np.array([0.1, 0.1, 0.05]))
    probe = ProbeSimulator(room, ProbePhysicsParams())
    rng = np.random.default_rng(1)
    bearings = np.linspace(-np.pi, np.pi, readings_per_scan, endpoint=False)
    updates = []
    for k in range(steps):
        pose = compose(start, np.array([0.1 * k, 0.0, 0.0]))
        # Odometry at 10 samples per scan; readings spread over the scan's second.
        for j in range(10):
            mcl.add_odometry(k + j / 10, compose(start, np.array([0.1 * (k + j / 10), 0.0, 0.0])))
        stamps = k + np.linspace(0.0, 0.9, readings_per_scan)
        r = probe.read(np.repeat(pose[None], bearings.size, 0), bearings, rng)
        before = mcl.counters["readings_used"]
        result = mcl.process_scan(Scan(stamps, bearings, r.ranges, r.spectra, r.has_spectrum))
        if result is not None:
            updates.append(mcl.counters["readings_used"] - before)
    return mcl, updates


def test_an_update_after_gated_scans_sees_all_their_readings(room):
    mcl, used = _filter_run(room, accumulate=True)
    c = mcl.counters
    assert c["scans_gated"] >= 3 and c["updates"] == len(used)
    # Every reading of every scan since the first update was used exactly once.
    assert c["readings_used"] == 12 * c["scans"]
    assert c["readings_accumulated"] == 12 * c["scans_gated"] == c["readings_buffered"]
    assert max(used) >= 24 and c["readings_dropped_buffer"] == 0
    # Without accumulation (AMCL's gating) a gated scan's readings are lost.
    plain, used_plain = _filter_run(room, accumulate=False)
    assert plain.counters["readings_used"] == 12 * plain.counters["updates"]
    assert set(used_plain) == {12} and plain.counters["readings_buffered"] == 0


def test_the_filter_honours_the_buffer_bound(room):
    mcl, used = _filter_run(room, accumulate=True, buffer_max_readings=15)
    c = mcl.counters
    assert max(used) <= 15 + 12 and c["readings_dropped_buffer"] > 0
    assert c["readings_used"] + c["readings_dropped_buffer"] == 12 * c["scans"]
