"""run_summary.summarise: estimate, errors and the scan-to-pose latency of a recorded run."""

from __future__ import annotations

import numpy as np
import pytest

from raspectloc_common import codec, keys
from raspectloc_common import messages as m
from raspectloc_common.recording import RecordingWriter
from raspectloc_common.run_summary import summarise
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


def test_a_recording_without_poses_says_what_it_lacks(tmp_path):
    path = tmp_path / "empty.mcap"
    with RecordingWriter(path, root="test/summary"):
        pass
    with pytest.raises(ValueError, match="needs loc/pose and sim/truth"):
        summarise(path)
