"""Scenario: schedules inside the truth's span, lazy scans that equal a full run's."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from raspectloc_common.geometry import interpolate_poses
from raspectloc_common.sim.presets import ScanParams, load_preset
from raspectloc_common.sim.scenario import KIDNAP_GAP_S, Scenario, build_schedule
from raspectloc_common.trajectory import Trajectory

from .conftest import line_truth, tiny_map


def _preset(name="paper", **scan):
    p = load_preset(name)
    return dataclasses.replace(p, scan=dataclasses.replace(p.scan, **scan)) if scan else p


def test_sweep_schedule():
    s = build_schedule(ScanParams(bearings=5, rate_hz=4.0), 10.0, 11.1)
    assert s.stamps.shape == (5, 5)
    np.testing.assert_allclose(s.scan_stamps, [10.0, 10.25, 10.5, 10.75, 11.0])
    assert np.all(s.stamps == s.stamps[:, :1])  # all readings at the scan stamp
    np.testing.assert_allclose(np.degrees(s.bearings[0]), [-180, -90, 0, 90, -180])


def test_rotating_schedule():
    s = build_schedule(ScanParams(mode="rotating", bearings=36, rotation_hz=1.0), 0.0, 2.5)
    assert s.stamps.shape == (2, 36)
    flat = s.stamps.ravel()
    np.testing.assert_allclose(np.diff(flat), 1.0 / 36.0)
    step = np.degrees(np.diff(np.unwrap(s.bearings.ravel())))
    np.testing.assert_allclose(step, 10.0)
    # A rotation that would end after t1 is not scheduled; the last one ends inside.
    assert flat[-1] <= 2.5
    one = ScanParams(mode="rotating", bearings=36)
    assert build_schedule(one, 0.0, 35 / 36).stamps.shape == (1, 36)
    assert build_schedule(one, 0.0, 35 / 36 - 1e-3).stamps.shape == (0, 36)


def test_readings_lie_within_the_truth_span():
    truth = line_truth(duration=5.3)
    for name in ("paper", "probe36"):
        sc = Scenario.build(tiny_map(), truth, load_preset(name), seed=1)
        assert sc.schedule.stamps.min() >= truth.stamps[0]
        assert sc.schedule.stamps.max() <= truth.stamps[-1]
        assert (
            sc.odometry.stamps[0] == truth.stamps[0] and sc.odometry.stamps[-1] == truth.stamps[-1]
        )


def test_lazy_scans_equal_a_full_run():
    truth = line_truth(duration=3.0)
    preset = _preset(bearings=37)
    full = Scenario.build(tiny_map(), truth, preset, seed=7, with_ranges=True)
    every = list(full.scans())
    lazy = Scenario.build(tiny_map(), truth, preset, seed=7, with_ranges=True)
    for i in (11, 3, 11, 0):
        a, b = lazy.scan(i), every[i]
        np.testing.assert_array_equal(a.spectra, b.spectra)
        np.testing.assert_array_equal(a.ranges, b.ranges)
        np.testing.assert_array_equal(a.stamps, b.stamps)
    np.testing.assert_array_equal(lazy.odometry.poses, full.odometry.poses)
    other = Scenario.build(tiny_map(), truth, preset, seed=8, with_ranges=True)
    assert not np.array_equal(other.scan(3).ranges, every[3].ranges, equal_nan=True)
    assert not np.array_equal(other.odometry.poses, full.odometry.poses)


def test_each_reading_uses_the_truth_at_its_own_stamp():
    truth = line_truth(duration=3.0)
    sc = Scenario.build(tiny_map(), truth, load_preset("probe36"), seed=0)
    r = sc.scan(1)
    np.testing.assert_allclose(
        r.truth_poses, interpolate_poses(truth.stamps, truth.poses, r.stamps)
    )
    assert np.ptp(r.truth_poses[:, 0]) == pytest.approx(0.2 * 35 / 36)  # moved during the turn
    # Facing east from (x, 1.05): the bearing-0 reading sees wall A at x = 3.0.
    k = int(np.argmin(np.abs(r.bearings)))
    assert math.isclose(r.bearings[k], 0.0, abs_tol=1e-12)
    assert r.truth_range[k] == pytest.approx(3.0 - r.truth_poses[k, 0])


def test_clutter_goes_into_the_world_map_only():
    truth = line_truth(duration=3.0)
    preset = load_preset("cluttered")
    preset = dataclasses.replace(preset, clutter=dataclasses.replace(preset.clutter, count=3))
    world = tiny_map()
    sc = Scenario.build(world, truth, preset, seed=2)
    assert len(sc.clutter) == 3
    assert sc.map is world and len(world.materials) == 3
    assert sc.world_map.occupied.sum() > world.occupied.sum()


def test_scan_index_and_seed_checks_and_report():
    sc = Scenario.build(tiny_map(), line_truth(duration=1.0), load_preset("paper"), seed=0)
    with pytest.raises(IndexError, match="scan index"):
        sc.scan(len(sc))
    with pytest.raises(ValueError, match="seed"):
        Scenario.build(tiny_map(), line_truth(duration=1.0), load_preset("paper"), seed=-1)
    rep = sc.report()
    assert rep["preset"]["bearings"] == 361 and rep["scans"] == len(sc) == 6
    assert rep["clutter_obstacles_placed"] == 0


def _east(x0: float, x1: float, y: float, speed: float = 0.2, rate: float = 30.0) -> Trajectory:
    t = np.arange(0.0, (x1 - x0) / speed + 1e-9, 1.0 / rate)
    return Trajectory(t, np.column_stack([x0 + speed * t, np.full_like(t, y), np.zeros_like(t)]))


def test_kidnapped_truth_jumps_but_the_odometry_does_not():
    before, after = _east(0.5, 1.5, 1.05), _east(0.5, 2.0, 2.55)  # teleport 1 m back, 1.5 m up
    sc = Scenario.build_kidnapped(tiny_map(), before, after, load_preset("paper"), seed=3)
    (t_jump,) = sc.kidnap_stamps
    assert t_jump == pytest.approx(before.stamps[-1] + KIDNAP_GAP_S)
    assert sc.truth.stamps[-1] == pytest.approx(t_jump + after.duration)
    # Truth: one step of about 1.8 m at the jump, ordinary 30 Hz steps elsewhere.
    step = np.hypot(*np.diff(sc.truth.poses[:, :2], axis=0).T)
    k = int(np.argmax(step))
    assert sc.truth.stamps[k + 1] == t_jump and step[k] == pytest.approx(math.hypot(1.0, 1.5))
    assert np.delete(step, k).max() < 0.2 / 30.0 + 1e-9
    # Odometry: no step anywhere larger than driving allows (0.2 m/s at 50 Hz, plus noise).
    odo_step = np.hypot(*np.diff(sc.odometry.poses[:, :2], axis=0).T)
    assert odo_step.max() < 1.5 * 0.2 / 50.0
    # Over the second segment it integrates the driving only: 1.5 m east in its own frame.
    i0 = int(np.searchsorted(sc.odometry.stamps, t_jump))
    seen = interpolate_poses(sc.odometry.stamps, sc.odometry.poses, [t_jump, sc.truth.stamps[-1]])
    assert np.hypot(*(seen[1, :2] - seen[0, :2])) == pytest.approx(1.5, rel=0.05)
    assert sc.odometry.stamps[i0 - 1] <= t_jump <= sc.odometry.stamps[i0]
    # Readings after the jump see the second place (scans come from the truth).
    j = int(np.argmax(sc.schedule.scan_stamps > t_jump))
    pose = interpolate_poses(sc.truth.stamps, sc.truth.poses, sc.schedule.stamps[j, :1])[0]
    assert pose[1] == pytest.approx(2.55)
    assert sc.report()["kidnap_stamps"] == [t_jump]


def test_kidnap_rejects_short_segments():
    one = Trajectory([0.0], [[0.5, 1.05, 0.0]])
    with pytest.raises(ValueError, match="at least 2 poses each"):
        Scenario.build_kidnapped(tiny_map(), one, _east(0.5, 1.0, 1.05), load_preset("paper"), 0)
