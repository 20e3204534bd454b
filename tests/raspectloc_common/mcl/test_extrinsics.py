"""Sensor mounts: the filter casts each reading from the sensor, as the simulator does."""

from pathlib import Path

import numpy as np
import pytest

from raspectloc_common.experiment import filter_params_for
from raspectloc_common.geometry import compose, wrap_angle
from raspectloc_common.material_map import MaterialMap
from raspectloc_common.mcl.filter import MaterialMcl
from raspectloc_common.mcl.observation import Observation, sensor_offsets
from raspectloc_common.mcl.params import FilterParams
from raspectloc_common.mcl.sensors import ScanGeometry
from raspectloc_common.sim.presets import load_preset
from raspectloc_common.sim.scenario import Scenario
from raspectloc_common.spectra import PreprocessingParams, Preprocessor
from raspectloc_common.trajectory import Trajectory

HOTEL = Path(__file__).resolve().parents[3] / "maps" / "hotel"
MOUNT = (0.3, 0.15, 0.4)


@pytest.fixture(scope="module")
def hotel():
    return MaterialMap.load(HOTEL)


def _scenario(hotel, tmp_path, mount):
    path = tmp_path / "mounted.yaml"
    path.write_text(
        "base: paper\nscan:\n  bearings: 91\n  bearing_start_deg: -180\n  bearing_stop_deg: 180\n"
        f"mount:\n  actual: {list(mount)}\n  nominal: {list(mount)}\n"
    )
    preset = load_preset(path)
    t = np.arange(0.0, 6.0 + 1e-9, 1 / 30)
    truth = Trajectory(
        t, np.column_stack([3.0 + 0.5 * t, np.full_like(t, 7.5), 0.05 * t]), "corridor"
    )
    return Scenario.build(hotel, truth, preset, seed=1, with_ranges=True), preset


def _geometry(hotel, scenario, params, i):
    readings = scenario.scan(i)
    true_pose = scenario.truth.interpolate(scenario.schedule.stamps[i][:1]).poses
    motion = np.zeros((len(readings), 3))  # idealised timing: one stamp per scan
    obs = Observation(
        offsets=sensor_offsets(motion, params.probe_frame),
        bearings=readings.bearings,
        ranges=readings.ranges,
        has_spectrum=readings.has_spectrum,
        material_likelihood=np.zeros((len(readings), 1)),
    )
    mcl = MaterialMcl(hotel, params, Preprocessor(PreprocessingParams(), hotel.axis))
    return readings, ScanGeometry(true_pose, obs, mcl.cache)


def test_nominal_equal_to_actual_mount_gives_the_simulators_rays(hotel, tmp_path):
    scenario, preset = _scenario(hotel, tmp_path, MOUNT)
    params = filter_params_for(preset, particles=10)
    assert params.probe_mount == MOUNT  # the preset's nominal mount
    readings, geometry = _geometry(hotel, scenario, params, 5)
    sensor = geometry.reading_poses[0]
    # The ray starts at the sensor (truth ⊕ mount) and runs along truth yaw + mount yaw + motor.
    np.testing.assert_allclose(sensor[:, :2], readings.truth_poses[:, :2], atol=1e-12)
    motor = scenario.schedule.bearings[5]
    np.testing.assert_allclose(
        wrap_angle(geometry.beam_angles[0] - (readings.truth_poses[:, 2] + motor)), 0.0, atol=1e-12
    )
    exact = hotel.cast_rays(sensor[:, :2], geometry.beam_angles[0], params.max_range).range
    np.testing.assert_allclose(exact, readings.truth_range, rtol=0, atol=1e-9)
    # The panorama (cast from the sensor's cell centre, bearings in 1 degree bins) agrees to
    # about a cell where the ray meets a wall face-on.
    cached = geometry.ray_range[0]
    both = np.isfinite(cached) & np.isfinite(readings.truth_range)
    assert both.sum() > 0.8 * len(readings)
    assert np.median(np.abs(cached[both] - readings.truth_range[both])) < hotel.resolution


def test_without_the_mount_the_rays_miss(hotel, tmp_path):
    scenario, preset = _scenario(hotel, tmp_path, MOUNT)
    params = filter_params_for(preset, particles=10, probe_mount=(0.0, 0.0, 0.0))
    readings, geometry = _geometry(hotel, scenario, params, 5)
    shift = geometry.reading_poses[0, :, :2] - readings.truth_poses[:, :2]
    assert np.min(np.hypot(shift[:, 0], shift[:, 1])) > 0.3
    exact = hotel.cast_rays(
        np.array(geometry.reading_poses[0, :, :2]), geometry.beam_angles[0], 12.0
    )
    both = np.isfinite(exact.range) & np.isfinite(readings.truth_range)
    assert np.median(np.abs(exact.range[both] - readings.truth_range[both])) > 0.1


def test_probe_mount_yaw_is_not_added_to_robot_frame_bearings():
    """Probe bearings already include the mount's yaw (ProbeScan: robot frame)."""
    obs = Observation(
        offsets=sensor_offsets(
            np.zeros((2, 3)), FilterParams(probe_mount=(0.2, 0.0, 0.7)).probe_frame
        ),
        bearings=np.array([0.0, np.pi / 2]),
        ranges=np.full(2, np.nan),
        has_spectrum=np.zeros(2, bool),
        material_likelihood=np.zeros((2, 1)),
    )
    pose = np.array([[1.0, 2.0, np.pi / 2]])
    geometry = ScanGeometry(pose, obs, cache=None)
    np.testing.assert_allclose(geometry.reading_poses[0, 0], [1.0, 2.2, np.pi / 2], atol=1e-12)
    np.testing.assert_allclose(geometry.beam_angles[0], [np.pi / 2, np.pi], atol=1e-12)


def test_sensor_offsets_compose_motion_then_mount():
    motion = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, np.pi / 2]])
    mount = (0.1, 0.2, 0.3)
    np.testing.assert_allclose(sensor_offsets(motion, mount), compose(motion, np.array(mount)))
    assert sensor_offsets(motion, (0.0, 0.0, 0.0)) is motion


def test_mounts_from_the_preset_and_checks():
    field = load_preset("field")
    params = filter_params_for(field)
    assert params.probe_mount == tuple(field.mount.nominal)
    assert params.lidar_mount == tuple(field.lidar.mount)
    assert (
        params.accumulate_readings
        and not filter_params_for(load_preset("paper")).accumulate_readings
    )
    assert filter_params_for(field, lidar_mount=(0.0, 0.0, 1.0)).lidar_mount == (0.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="probe_mount"):
        FilterParams(probe_mount=(0.0, np.nan, 0.0))
    with pytest.raises(ValueError, match="paper_sum"):
        FilterParams(range_source="lidar", fusion="paper_sum", eps_range=1.0)
    with pytest.raises(ValueError, match="buffer_max_age_s"):
        FilterParams(buffer_max_age_s=0.0)
