"""run_summary.summarise: estimate, errors and the scan-to-pose latency of a recorded run."""

from __future__ import annotations

import numpy as np
import pytest

from raspectloc_common import codec, keys
from raspectloc_common import messages as m
from raspectloc_common.recording import RecordingWriter
from raspectloc_common.run_summary import format_summary, summarise
from raspectloc_common.spectra import SpectralAxis

MS = 1_000_000


def _scan(seq: int, stamp_ns: int) -> m.ProbeScan:
    return m.ProbeScan(
        header=m.Header(seq=seq, stamp_ns=stamp_ns, frame="robot"),
        stamps_ns=np.array([stamp_ns], dtype=np.int64), bearings=np.zeros(1),
        ranges=np.ones(1), spectra=np.zeros((1, 4)), has_spectrum=np.zeros(1, bool),
        axis=SpectralAxis.linear(200.0, 2000.0, 4), integration_time_s=0.01, laser_power_mw=0.0,
    )  # fmt: skip


def _pose(seq: int, stamp_ns: int, x: float, from_update: bool) -> m.PoseEstimate:
    return m.PoseEstimate(
        header=m.Header(seq=seq, stamp_ns=stamp_ns, frame="map"), pose=m.Pose2D(x, 0.0, 0.0),
        covariance=np.eye(3) * 0.01, particle_count=100, converged=True,
        update_stamp_ns=stamp_ns, from_update=from_update,
    )  # fmt: skip


def test_latency_counts_the_filters_updates_not_the_poses_between_them(tmp_path):
    path = tmp_path / "run.mcap"
    # (log time [ms], key, message). Scan 1 (stamp 100 ms) arrives at 130 ms; a pose between
    # updates with the same stamp went out at 120 ms (from the odometry at 100 ms), the update's
    # pose at 150 ms: latency 20 ms. Scan 2 (200 ms) arrives at 210 ms, its update at 245 ms.
    events = [
        (0, keys.SIM_TRUTH, m.Truth(header=m.Header(stamp_ns=0, frame="map"), pose=m.Pose2D(0, 0, 0))),
        (120, keys.LOC_POSE, _pose(0, 100 * MS, 0.10, from_update=False)),
        (130, keys.PROBE_SCAN, _scan(0, 100 * MS)),
        (150, keys.LOC_POSE, _pose(1, 100 * MS, 0.11, from_update=True)),
        (210, keys.PROBE_SCAN, _scan(1, 200 * MS)),
        (245, keys.LOC_POSE, _pose(2, 200 * MS, 0.19, from_update=True)),
        (300, keys.SIM_TRUTH, m.Truth(header=m.Header(seq=1, stamp_ns=300 * MS, frame="map"),
                                      pose=m.Pose2D(0.3, 0, 0))),
    ]  # fmt: skip
    with RecordingWriter(path, root="test/summary") as w:
        for t_ms, key, msg in events:
            w.write(key, type(msg).ENCODING, codec.encode(msg), t_ms * MS, msg.header.stamp_ns)
    summary = summarise(path)
    np.testing.assert_allclose(summary.latency_s, [0.020, 0.035], rtol=0, atol=1e-12)
    # The estimate keeps the last pose published per stamp (the update's, here).
    np.testing.assert_allclose(summary.estimate.poses[:, 0], [0.11, 0.19])
    np.testing.assert_allclose(summary.errors, [0.01, 0.01], atol=1e-12)


def _write_updates(path, latencies_ms):
    """A recording whose i-th scan (stamp 100 ms * (i + 1)) arrives 10 ms after its stamp and
    its update's pose latencies_ms[i] after that."""
    with RecordingWriter(path, root="test/summary") as w:
        truth = [m.Truth(header=m.Header(seq=i, stamp_ns=i * 1000 * MS, frame="map"),
                         pose=m.Pose2D(0.1 * i, 0, 0)) for i in range(len(latencies_ms) + 2)]  # fmt: skip
        events = [(t.header.stamp_ns, keys.SIM_TRUTH, t) for t in truth]
        for i, lat in enumerate(latencies_ms):
            stamp = (i + 1) * 100 * MS
            events.append((stamp + 10 * MS, keys.PROBE_SCAN, _scan(i, stamp)))
            events.append((stamp + 10 * MS + int(lat * MS), keys.LOC_POSE,
                           _pose(i, stamp, 0.01 * i, from_update=True)))  # fmt: skip
        for t_ns, key, msg in sorted(events, key=lambda e: e[0]):
            w.write(key, type(msg).ENCODING, codec.encode(msg), t_ns, msg.header.stamp_ns)


def test_the_summary_lists_the_first_update_apart(tmp_path):
    # A global start: the tempered first update (600 ms) and the next, which waited for it
    # (150 ms), decide the p99 of a run of 100 updates; the summary gives that p99 and, apart,
    # the rest's (percentiles as numpy computes them).
    path = tmp_path / "run.mcap"
    latencies = [600.0, 150.0] + [10.0 + i % 5 for i in range(98)]  # then 10..14 ms
    _write_updates(path, latencies)
    summary = summarise(path)
    np.testing.assert_allclose(summary.latency_s * 1e3, latencies, atol=1e-6)
    text = format_summary(summary)
    every, rest = np.percentile(latencies, 99), np.percentile(latencies[1:], 99)
    assert every > 150 and rest < 20
    assert f"p50 12 ms, p99 {every:.0f} ms over 100 filter updates" in text
    assert (
        f"after the first     p50 12 ms, p99 {rest:.0f} ms, max 150 ms (the first: 600 ms" in text
    )


def test_a_single_update_has_no_rest_to_list(tmp_path):
    path = tmp_path / "run.mcap"
    _write_updates(path, [25.0])
    text = format_summary(summarise(path))
    assert "p50 25 ms, p99 25 ms over 1 filter updates" in text
    assert "(the first:" not in text


def test_a_recording_without_poses_says_what_it_lacks(tmp_path):
    path = tmp_path / "empty.mcap"
    with RecordingWriter(path, root="test/summary"):
        pass
    with pytest.raises(ValueError, match="needs loc/pose and sim/truth"):
        summarise(path)
