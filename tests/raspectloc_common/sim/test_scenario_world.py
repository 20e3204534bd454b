"""Scenario when the world is not the map: physical timing, the probe's clock, its mount, a
separate world, the lidar hooks, and the field preset's consistency."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from raspectloc_common.errors import ConfigError
from raspectloc_common.geometry import compose, interpolate_poses
from raspectloc_common.material_map import MaterialMap
from raspectloc_common.sim.presets import (
    MountParams,
    ProbeClockParams,
    ScanParams,
    load_preset,
)
from raspectloc_common.sim.scenario import Scenario, build_schedule, probe_clock

from .conftest import line_truth, room_map, tiny_map


def _with(preset, **sections):
    return dataclasses.replace(preset, **sections)


def test_physical_sweep_takes_integration_plus_dead_time_per_reading():
    scan = ScanParams(bearings=4, rate_hz=2.0, timing="physical", dead_time_s=0.05)
    s = build_schedule(scan, 10.0, 12.05, integration_time_s=0.1)
    # Readings one after another, each stamped at the middle of its 0.1 s integration.
    np.testing.assert_allclose(s.stamps[0], 10.0 + np.arange(4) * 0.15 + 0.05)
    np.testing.assert_allclose(s.stamps[:, 0], [10.05, 10.55, 11.05, 11.55])
    assert s.stamps.max() <= 12.05
    # A sweep whose last reading would end after t1 is not scheduled.
    assert build_schedule(scan, 10.0, 12.04, integration_time_s=0.1).stamps.shape == (3, 4)


def test_physical_rotating_schedule_stamps_mid_integration():
    scan = ScanParams(mode="rotating", bearings=20, rotation_hz=1.0, timing="physical")
    s = build_schedule(scan, 0.0, 2.98, integration_time_s=0.04)
    assert s.stamps.shape == (2, 20)  # a third rotation would end at 2.99 s
    assert build_schedule(scan, 0.0, 2.99, integration_time_s=0.04).stamps.shape == (3, 20)
    np.testing.assert_allclose(np.diff(s.stamps.ravel()), 0.05)
    np.testing.assert_allclose(s.stamps[0, 0], 0.02)


def test_a_physically_impossible_preset_is_rejected(tmp_path):
    f = tmp_path / "fast.yaml"
    f.write_text("base: paper\nscan:\n  timing: physical\n")  # 361 x 10 ms at 5 Hz
    with pytest.raises(ConfigError, match=r"fast\.yaml.*rate_hz.*3\.61 s"):
        load_preset(f)
    f.write_text("base: field\nscan:\n  rotation_hz: 2.0\n")  # 40 readings/s of 50 ms
    with pytest.raises(ConfigError, match=r"rotation_hz 2 Hz.*0\.025 s.*0\.05 s"):
        load_preset(f)
    f.write_text("base: field\nmount:\n  actual: [0, 0]\n")
    with pytest.raises(ConfigError, match=r"mount\.actual"):
        load_preset(f)


def test_field_preset_is_what_the_issue_asks_for():
    p = load_preset("field")
    assert p.scan.timing == "physical" and p.spectra == "instrument"
    assert p.readings_per_s() <= 20 and p.probe.max_range_m <= 3.0
    assert p.reading_period_s * p.readings_per_s() <= 1.0 + 1e-9
    inst = p.instrument
    assert inst.line_fwhm_cm >= 6.0 and inst.calibration_offset_cm >= 3.0
    assert inst.calibration_stretch >= 0.002
    cs = [m.cross_section for m in inst.materials]
    assert max(cs) / min(cs) >= 10.0
    assert sum(m.fluorescence[0] >= 1.0 for m in inst.materials) >= 2
    assert abs(p.clock.offset_s) >= 0.02
    actual, nominal = np.array(p.mount.actual), np.array(p.mount.nominal)
    assert math.hypot(*actual[:2]) >= 0.1
    assert math.isclose(math.hypot(*(actual - nominal)[:2]), 0.01, abs_tol=1e-9)
    assert math.isclose(abs(actual[2] - nominal[2]), math.radians(1.0), rel_tol=0.01)
    w = p.odometry.wheel
    assert p.odometry.model == "wheel" and min(abs(w.left_radius_error), abs(w.right_radius_error)) >= 0.005
    assert w.slip_rate_per_m > 0
    lid = p.lidar
    assert lid.enabled and lid.beams == 360 and lid.rate_hz == 10.0
    assert lid.sigma_m == 0.02 and lid.max_range_m == 12.0
    report = p.report()
    for key in ("instrument", "clock", "mount", "lidar", "spectra", "timing"):
        assert key in report


def test_probe_clock_offsets_and_drifts_the_stamps():
    t = np.array([100.0, 101.0, 110.0])
    np.testing.assert_array_equal(probe_clock(ProbeClockParams(), t, 100.0), t)
    out = probe_clock(ProbeClockParams(offset_s=0.02, drift_ppm=100.0), t, 100.0)
    np.testing.assert_allclose(out - t, [0.02, 0.02 + 1e-4, 0.02 + 1e-3])


def test_readings_carry_the_probe_clock_and_truth_is_taken_at_true_time():
    truth = line_truth(duration=3.0)
    base = load_preset("probe36")
    shifted = _with(base, clock=ProbeClockParams(offset_s=0.03))
    a = Scenario.build(tiny_map(), truth, base, seed=4)
    b = Scenario.build(tiny_map(), truth, shifted, seed=4)
    ra, rb = a.scan(1), b.scan(1)
    np.testing.assert_allclose(rb.stamps - ra.stamps, 0.03)
    np.testing.assert_array_equal(ra.truth_poses, rb.truth_poses)  # the world did not move
    np.testing.assert_array_equal(a.schedule.stamps, b.schedule.stamps)


def test_the_ray_starts_at_the_actual_mount_and_bearings_use_the_nominal_one():
    truth = line_truth(duration=2.0)
    base = load_preset("probe36")
    mount = MountParams(actual=(0.3, 0.1, 0.2), nominal=(0.25, 0.1, 0.15))
    sc = Scenario.build(room_map(), truth, _with(base, mount=mount), seed=2, with_ranges=True)
    r = sc.scan(0)
    body = interpolate_poses(truth.stamps, truth.poses, sc.schedule.stamps[0])
    np.testing.assert_allclose(r.truth_poses, compose(body, np.array(mount.actual)), atol=1e-12)
    motor = sc.schedule.bearings[0]
    np.testing.assert_allclose(
        np.angle(np.exp(1j * (r.bearings - motor))), 0.15, atol=1e-12
    )  # reported: motor angle + nominal yaw
    hits = sc.world_map.cast_rays(r.truth_poses[:, :2], r.truth_poses[:, 2] + motor, 6.0)
    np.testing.assert_allclose(r.truth_range, hits.range)  # cast along the actual yaw


def test_a_separate_world_is_what_the_probe_sees(tmp_path):
    grid = tiny_map()
    # The world: material A's wall moved 0.5 m west (cols 25 instead of 30).
    lid = np.array(grid.legend_id)
    lid[:, 30] = -1
    lid[:, 25] = 0
    world = MaterialMap(grid.resolution, grid.origin, lid, grid.materials, grid.spectra,
                        grid.spectrum_names, grid.axis)  # fmt: skip
    truth = line_truth(duration=1.0)
    preset = _with(load_preset("paper"), scan=ScanParams(bearings=1, bearing_start_deg=0.0,
                                                         bearing_stop_deg=0.0))  # fmt: skip
    on_map = Scenario.build(grid, truth, preset, seed=0)
    in_world = Scenario.build(grid, truth, preset, seed=0, world=world)
    assert in_world.map is grid and in_world.world is world and on_map.world is None
    x = truth.poses[0, 0]
    assert on_map.scan(0).truth_range[0] == pytest.approx(3.0 - x, abs=1e-9)
    assert in_world.scan(0).truth_range[0] == pytest.approx(2.5 - x, abs=1e-9)
    assert in_world.report()["world"]["world_is_map"] is False
    assert on_map.report()["world"]["world_is_map"] is True


def test_lidar_scans_come_from_the_world_and_repeat():
    truth = line_truth(duration=2.0)
    preset = load_preset("field")
    sc = Scenario.build(room_map(), truth, preset, seed=3)
    assert len(sc.lidar_stamps) == 21  # 10 Hz over 2 s, both ends
    a, b = sc.lidar_scan(5), sc.lidar_scan(5)
    np.testing.assert_array_equal(a.ranges, b.ranges)
    assert np.isfinite(a.ranges).mean() > 0.9  # a closed room: nearly every beam returns
    off = Scenario.build(room_map(), truth, load_preset("paper"), seed=3)
    assert len(off.lidar_stamps) == 0
    with pytest.raises(IndexError):
        off.lidar_scan(0)
