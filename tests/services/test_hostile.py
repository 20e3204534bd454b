"""Hostile but valid input through a running localiser (issue 17): message-level fuzzing.

tests/services/test_fuzz.py sends payloads the codec rejects; here every message decodes
(valid types and schemas) but carries hostile content (tests/services/hostile.py: extreme
values, maximal sizes, empty arrays, absurd, duplicated and reordered stamps, repeated
sequence numbers, bearings outside [-pi, pi], a foreign spectral axis, requests with absurd
poses), interleaved with a simulated corridor run into an in-process localiser on a loopback
router. Nothing may crash, no pose may be non-finite or off the map, memory stays bounded,
every message is accounted for (processed, or counted under one rejection reason: each hostile
category under the reason it must be refused for), and the localiser converges on the run.

benchmarks/hostile.py runs the same with 100,000 hostile messages.
"""

from __future__ import annotations

import uuid

import numpy as np
import pytest

from raspectloc_common.material_map import MaterialMap
from raspectloc_common.messages import LidarScan, ProbeScan
from raspectloc_common.spectra import SpectralAxis
from services.localiser.feeder import (
    MAX_READINGS,
    OdometryFeeder,
    lidar_problem,
    scan_problem,
    set_pose_problem,
)
from tests.services.hostile import HOTEL, RAW_CATEGORIES, HostileRun, Rates, corridor
from tests.services.localiser.conftest import free_port

SEED = 20261217
RATES = Rates(odom=3, lidar=3, scans=10, requests=1, raw=3)
DURATION_S, HOSTILE_UNTIL_S = 12.0, 9.0  # the last 3 s are clean
BIG_EVERY = 20  # a maximal scan (32 MiB) at real scans 20 and 40
RSS_GROWTH_MB = 100.0  # after the first maximal scans (the allocator keeps their pages)
FINAL_ERROR_M = 0.1  # measured 0.01 m (0.004 m without the hostile messages)

# Hostile categories and the counter that must count every one of them (checked exactly).
MUST_REFUSE = {
    "scans_rejected_empty": ("scan_empty",),
    "scans_rejected_readings": ("scan_max_readings",),
    "scans_rejected_bearings": ("scan_bearings_huge",),
    "scans_rejected_ranges": ("scan_ranges_huge",),
    "scans_rejected_spectra": ("scan_spectra_huge", "scan_spectra_negative",
                               "scan_spectra_f32_max", "scan_spectra_denormal"),
    "scans_rejected_axis": ("scan_axis_huge",),
    "odometry_rejected_implausible": ("odom_pose_huge", "odom_pose_negative_huge",
                                      "odom_yaw_huge"),
    "lidar_rejected_empty": ("lidar_empty",),
    "lidar_rejected_angles": ("lidar_angles_huge",),
    "lidar_rejected_ranges": ("lidar_ranges_huge", "lidar_range_max_huge"),
    "payloads_rejected_scan": ("scan_mismatched_lengths",),
    "payloads_rejected_odom": ("odom_wrong_axes",),
    "payloads_rejected_lidar": ("lidar_mismatched_lengths",),
    "requests_refused_set_pose": ("set_pose_huge", "set_pose_outside", "set_pose_yaw_huge",
                                  "set_pose_sigma_huge", "set_pose_sigma_denormal"),
}  # fmt: skip
# ... and the stamp categories, refused as out of order or from the future (at least these).
MUST_REFUSE_AT_LEAST = {
    "scans_rejected_order": ("scan_duplicate", "scan_reordered"),
    "scans_rejected_future": ("scan_stamp_2200", "scan_stamp_int64"),
    "odometry_rejected_order": ("odom_stamp_zero", "odom_stamp_1970", "odom_duplicate",
                                "odom_reordered"),
    "odometry_rejected_time_jump": ("odom_stamp_2200", "odom_stamp_int64"),
    "lidar_rejected_future": ("lidar_stamp_2200",),
}  # fmt: skip


def _sent(out, prefix: str) -> int:
    return sum(v for c, v in out.sent.items() if c.startswith(prefix) and c not in RAW_CATEGORIES)


def _sum(counters: dict, prefix: str) -> int:
    return sum(v for k, v in counters.items() if k.startswith(prefix))


@pytest.mark.reliability
@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")  # the +-1e308 axis
def test_hostile_valid_messages_are_refused_counted_and_survived(tmp_path, reliability_figures):
    built, preset = corridor(tmp_path, DURATION_S, SEED)
    run = HostileRun(built, preset, tmp_path, SEED, f"tcp/127.0.0.1:{free_port()}",
                     f"test/{uuid.uuid4().hex[:12]}")  # fmt: skip
    out = run.run(RATES, HOSTILE_UNTIL_S, big_every=BIG_EVERY, rss_every=250)
    c = out.counters
    # No crash; the loop ended when told to.
    assert out.crashed is None and not out.thread_alive
    # No non-finite pose, none off the map.
    assert out.poses > len(built) and out.poses_non_finite == 0 and c["poses_non_finite"] == 0
    hotel = MaterialMap.load(HOTEL)
    xy = np.array([p[1:3] for p in run.poses])
    assert hotel.in_bounds(hotel.world_to_cell(xy)).all()
    # Every message accounted for: received = processed + rejected or dropped by reason.
    assert c["scans_received"] == out.normal["scan"] + _sent(out, "scan_")
    scans_done = c["scans_processed"] + c["scans_dropped_odometry"] + c["scans_dropped_ring"]
    assert scans_done + _sum(c, "scans_rejected_") == c["scans_received"]
    assert c["scans_dropped_ring"] == 0  # paced: no real scan lost to the flood
    odom = c["odometry_received"] + c["odometry_rejected"]
    assert odom == out.normal["odom"] + _sent(out, "odom_")
    assert c["odometry_rejected"] == _sum(c, "odometry_rejected_")
    assert c["lidar_received"] == out.normal["lidar"] + _sent(out, "lidar_")
    lidar_done = c["lidar_accepted"] + c["lidar_dropped_ring"] + _sum(c, "lidar_rejected_")
    assert lidar_done == c["lidar_received"]
    for counter, categories in MUST_REFUSE.items():
        assert c[counter] == sum(out.sent[k] for k in categories), counter
    for counter, categories in MUST_REFUSE_AT_LEAST.items():
        assert c[counter] >= sum(out.sent[k] for k in categories), counter
    set_poses = sum(v for k, v in out.sent.items() if k.startswith("set_pose_"))
    assert sum(out.refused.values()) == set_poses and not set(out.answered) - {"status_seq_max"}
    assert all(k.endswith(":bad_request") for k in out.refused)
    assert c["odometry_rebases"] == 0 and c["reinitialisations"] == 0
    # Memory bounded: after the first maximal scans, RSS grows by less than the bound.
    warm = next(mb for sent, mb in out.rss_mb if sent >= out.rss_mb[-1][0] // 2)
    growth = max(mb for _, mb in out.rss_mb) - warm
    assert growth < RSS_GROWTH_MB, out.rss_mb
    # Still localising: converged, near the truth at the end of the clean part.
    assert out.final_converged and out.final_error_m < FINAL_ERROR_M
    reliability_figures |= {
        "hostile_messages": sum(out.sent.values()),
        "normal_messages": sum(out.normal.values()),
        "hostile_by_category": dict(sorted(out.sent.items())),
        "rejections_by_reason": {k: v for k, v in sorted(c.items()) if v and (
            "rejected" in k or "refused" in k or "dropped" in k)},  # fmt: skip
        "odometry_jumps": c["odometry_jumps"], "odometry_spikes": c["odometry_spikes"],
        "poses_published": out.poses, "poses_non_finite": out.poses_non_finite,
        "rss_mb_first_last_peak": [out.rss_mb[0][1], out.rss_mb[-1][1],
                                   max(mb for _, mb in out.rss_mb)],
        "rss_growth_after_warm_up_mb": round(growth, 1),
        "final_error_m": round(out.final_error_m, 4), "final_converged": out.final_converged,
        "seconds": round(out.seconds, 1),
    }  # fmt: skip


# ---------------------------------------------------------------- the checks one by one


def test_odometry_beyond_the_plausible_range_is_rejected_before_its_stamp_counts():
    f = OdometryFeeder()
    assert f.push(1.0, (0.0, 0.0, 0.0))
    for pose in ((1e308, 0.0, 0.0), (0.0, -2e6, 0.0), (0.0, 0.0, 1e17)):
        assert not f.push(2.0, pose)
    assert f.counts["rejected_implausible"] == 3 and f.rejected == 3
    assert f.newest_stamp == 1.0  # a rejected sample never moves the time line
    assert f.push(1.1, (0.01, 0.0, 0.0)) and f.counts["jumps"] == 0


def test_an_odometry_spike_is_undone_and_costs_no_motion():
    f = OdometryFeeder()
    for k in range(5):
        assert f.push(0.1 * k, (10.0 + 0.05 * k, 0.0, 0.0))
    # Two outliers (alike, so the second is no jump from the first), then back on the line.
    assert f.push(0.45, (5e5, -5e5, 3.0)) and f.push(0.47, (5e5, -5e5, 3.0))
    assert f.push(0.5, (10.25, 0.0, 0.0))
    assert f.counts["jumps"] == 1 and f.counts["spikes"] == 1
    assert np.allclose(f.newest_pose, (10.25, 0.0, 0.0))  # the motion since 0.4 s is all there
    # A real reset (the source restarted at the origin) stays a jump: later samples follow it.
    assert f.push(0.6, (0.0, 0.0, 0.0)) and f.push(0.7, (0.05, 0.0, 0.0))
    assert f.counts["jumps"] == 2 and f.counts["spikes"] == 1
    assert np.allclose(f.newest_pose, (10.30, 0.0, 0.0))


def _scan(**changes) -> ProbeScan:
    r, n = 3, 4
    fields = dict(stamps_ns=np.arange(r), bearings=np.zeros(r), ranges=np.ones(r),
                  spectra=np.ones((r, n)), has_spectrum=np.ones(r, bool),
                  axis=SpectralAxis.linear(200.0, 2000.0, n), integration_time_s=0.1,
                  laser_power_mw=1.0)  # fmt: skip
    return ProbeScan(**(fields | changes))


def test_scan_lidar_and_set_pose_bounds():
    assert scan_problem(_scan()) is None
    assert scan_problem(_scan(bearings=np.array([0.0, 7.0, -20.0]))) is None  # wrapped: fine
    assert scan_problem(_scan(bearings=np.array([0.0, 0.0, 1e4]))) == "bearings"
    assert scan_problem(_scan(ranges=np.array([np.nan, 0.0, 5e-324]))) is None
    assert scan_problem(_scan(ranges=np.array([1.0, 1e7, 1.0]))) == "ranges"
    assert scan_problem(_scan(spectra=np.full((3, 4), -1e16))) == "spectra"
    assert scan_problem(_scan(spectra=np.full((3, 4), 5e-324))) == "spectra"  # subnormal
    assert scan_problem(_scan(spectra=np.zeros((3, 4)))) is None
    # Every dtype the wire carries: uint16 counts at their extremes, float32 beyond the bound,
    # and float32's smallest subnormal (a normal double: no underflow in the preprocessor).
    assert scan_problem(_scan(spectra=np.full((3, 4), 65535, np.uint16))) is None
    assert scan_problem(_scan(spectra=np.full((3, 4), 3e38, np.float32))) == "spectra"
    assert scan_problem(_scan(spectra=np.full((3, 4), 1e-45, np.float32))) is None
    assert scan_problem(_scan(spectra=np.full((3, 4), -(2**62), np.int64))) == "spectra"
    wide = SpectralAxis(np.array([0.0, 1e6, 2e6, 3e6]))
    assert scan_problem(_scan(axis=wide)) == "axis"
    k = MAX_READINGS + 1
    many = _scan(stamps_ns=np.arange(k), bearings=np.zeros(k), ranges=np.ones(k),
                 spectra=np.ones((k, 4)), has_spectrum=np.ones(k, bool))  # fmt: skip
    assert scan_problem(many) == "readings"
    lidar = dict(angles=np.zeros(3), ranges=np.ones(3), range_min=0.1, range_max=10.0)
    assert lidar_problem(LidarScan(**lidar)) is None
    assert (
        lidar_problem(LidarScan(**(lidar | {"angles": np.zeros(0), "ranges": np.zeros(0)})))
        == "empty"
    )
    assert lidar_problem(LidarScan(**(lidar | {"angles": np.full(3, -1e308)}))) == "angles"
    assert lidar_problem(LidarScan(**(lidar | {"range_max": 1e308}))) == "ranges"
    ok = np.array([5.0, 7.5, 0.0])
    assert set_pose_problem(ok, np.array([0.1, 0.1, 0.1]), 42.7) is None
    assert "yaw" in set_pose_problem(ok + [0, 0, 1e308], np.array([0.1, 0.1, 0.1]), 42.7)
    assert "sigma" in set_pose_problem(ok, np.array([1e154, 0.1, 0.1]), 42.7)
    assert "sigma" in set_pose_problem(ok, np.array([0.1, 0.1, 1e154]), 42.7)
