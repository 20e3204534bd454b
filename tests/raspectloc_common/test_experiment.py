"""Offline runs: the simulated scenario through the filter, and the checks on the truth."""

from pathlib import Path

import numpy as np
import pytest

from raspectloc_common.errors import ConfigError, TrajectoryError
from raspectloc_common.experiment import InitialPose, filter_params_for, run_scenario
from raspectloc_common.material_map import MaterialMap
from raspectloc_common.sim.presets import load_preset
from raspectloc_common.sim.scenario import Scenario
from raspectloc_common.sim.spec import check_truth
from raspectloc_common.spectra import PreprocessingParams
from raspectloc_common.trajectory import Trajectory, read_tum

HOTEL = Path(__file__).resolve().parents[2] / "maps" / "hotel"


def corridor_truth(duration=20.0, speed=0.5):
    """Along the hotel corridor (y = 7.5 m) eastwards from x = 3 m, 30 Hz."""
    t = np.arange(0.0, duration + 1e-9, 1 / 30)
    return Trajectory(
        t, np.column_stack([3.0 + speed * t, np.full_like(t, 7.5), np.zeros_like(t)]), "corridor"
    )


@pytest.fixture(scope="module")
def hotel():
    return MaterialMap.load(HOTEL)


@pytest.fixture(scope="module")
def small_preset(tmp_path_factory):
    path = tmp_path_factory.mktemp("preset") / "small.yaml"
    path.write_text(
        "base: paper\nscan:\n  bearings: 91\n  bearing_start_deg: -180\n  bearing_stop_deg: 180\n"
    )
    return load_preset(path)


def test_filter_params_from_preset_and_overrides(small_preset):
    params = filter_params_for(small_preset, particles=200, function="sam")
    assert params.update_min_d == pytest.approx(0.26) and params.update_min_a == pytest.approx(0.26)
    assert params.motion.alpha1 == pytest.approx(small_preset.filter["alpha1"])
    assert params.max_range == small_preset.probe.max_range_m
    assert params.particles == 200 and params.function == "sam"
    with pytest.raises(ConfigError, match="unknown key 'partcles'"):
        filter_params_for(small_preset, partcles=3)
    with pytest.raises(ConfigError, match="particles"):
        filter_params_for(small_preset, particles=0)


def test_truth_checks(hotel):
    check_truth(corridor_truth(), hotel, "corridor.tum")
    outside = corridor_truth()
    poses = outside.poses.copy()
    poses[5, 0] = 100.0
    with pytest.raises(TrajectoryError, match=r"bad.tum: pose 5 .* outside the map"):
        check_truth(Trajectory(outside.stamps, poses), hotel, "bad.tum")
    walls = Trajectory(
        outside.stamps, np.column_stack([poses[:, 0] * 0 + 0.02, poses[:, 1], poses[:, 2]])
    )
    with pytest.raises(TrajectoryError, match="free cells"):
        check_truth(walls, hotel, "walls.tum")


def test_run_on_the_hotel_converges_and_reports(hotel, small_preset):
    truth = corridor_truth()
    scenario = Scenario.build(hotel, truth, small_preset, seed=3)
    params = filter_params_for(small_preset, particles=300)
    result = run_scenario(scenario, params, PreprocessingParams(), InitialPose((0.5, 0.5, 0.5)))
    report = result.report
    for key in ("preset", "filter", "metrics", "updates", "timing"):
        assert key in report
    for key in ("bearings", "max_range_m", "peak_signal_e_at_1m", "read_noise_e", "fluorescence",
                "clutter_obstacles", "odometry"):  # fmt: skip
        assert key in report["preset"]
    assert report["preset"]["bearings"] == 91
    assert report["timing"]["filter_wall_s"] > 0 and report["timing"]["simulation_wall_s"] > 0
    assert report["updates"] == len(result.estimate) >= 30
    assert result.errors[-1] < 0.15
    assert report["metrics"]["ate"]["translation_m"]["rmse"] < 0.3
    cons = report["consistency"]
    assert cons["updates"] == report["updates"] and cons["nees_2d_mean"] > 0
    assert 0 < cons["ess_ratio_median"] <= 1
    again = run_scenario(Scenario.build(hotel, truth, small_preset, seed=3), params, PreprocessingParams(),
                         InitialPose((0.5, 0.5, 0.5)))  # fmt: skip
    np.testing.assert_array_equal(again.estimate.poses, result.estimate.poses)


@pytest.mark.dataset
def test_short_cvssp_run_converges(cvssp_dataset, tmp_path):
    from raspectloc_common.cvssp import import_cvssp

    cvssp = import_cvssp(cvssp_dataset, tmp_path / "cvssp")
    full = read_tum(cvssp_dataset / "groundtruth" / "tour0.tum")
    tour = full.between(full.stamps[0], full.stamps[0] + 40.0)
    preset = load_preset("paper")
    scenario = Scenario.build(cvssp, tour, preset, seed=0)
    params = filter_params_for(preset, particles=500)
    result = run_scenario(scenario, params, PreprocessingParams(), InitialPose((2.0, 2.0, 2.0)))
    assert result.errors[-1] < 0.05
    assert np.median(result.errors) < 0.05


def _record_scenario(path, scenario):
    """Write the scenario's odometry, truth and scans as a recording (no Zenoh needed)."""
    from raspectloc_common import codec, keys
    from raspectloc_common import messages as m
    from raspectloc_common.recording import RecordingWriter, WriterParams

    writer = RecordingWriter(path, WriterParams(), root="test")
    events = []
    for t, p in zip(scenario.odometry.stamps, scenario.odometry.poses, strict=True):
        events.append(
            (
                round(t * 1e9),
                keys.ODOM,
                m.Odometry(
                    header=m.Header(stamp_ns=round(t * 1e9)),
                    pose=m.Pose2D(x=p[0], y=p[1], yaw=p[2]),
                ),
            )
        )
    for t, p in zip(scenario.truth.stamps, scenario.truth.poses, strict=True):
        events.append(
            (
                round(t * 1e9),
                keys.SIM_TRUTH,
                m.Truth(
                    header=m.Header(stamp_ns=round(t * 1e9)),
                    pose=m.Pose2D(x=p[0], y=p[1], yaw=p[2]),
                ),
            )
        )
    for i in range(len(scenario)):
        r = scenario.scan(i)
        ns = np.rint(r.stamps * 1e9).astype(np.int64)
        scan = m.ProbeScan(
            header=m.Header(seq=i, stamp_ns=int(ns.max())), stamps_ns=ns, bearings=r.bearings, ranges=r.ranges,
            spectra=np.where(r.has_spectrum[:, None], r.spectra, 0.0), has_spectrum=r.has_spectrum, axis=r.axis,
            integration_time_s=0.01, laser_power_mw=100.0,
        )  # fmt: skip
        events.append((int(ns.max()) + 1, keys.PROBE_SCAN, scan))
    for t_ns, topic, msg in sorted(events, key=lambda e: e[0]):
        writer.write(topic, msg.ENCODING, codec.encode(msg), t_ns, t_ns)
    writer.close()


def test_run_over_a_recording_matches_the_simulated_run(hotel, small_preset, tmp_path):
    from raspectloc_common.experiment import run_recording

    truth = corridor_truth(duration=10.0)
    scenario = Scenario.build(hotel, truth, small_preset, seed=2)
    path = tmp_path / "run.mcap"
    _record_scenario(path, scenario)
    params = filter_params_for(small_preset, particles=200)
    live = run_scenario(scenario, params, PreprocessingParams(), InitialPose((0.3, 0.3, 0.3)))
    replayed = run_recording(
        path, hotel, params, PreprocessingParams(), InitialPose((0.3, 0.3, 0.3)), seed=2
    )
    assert replayed.report["updates"] == live.report["updates"]
    np.testing.assert_allclose(
        replayed.estimate.poses[:, :2], live.estimate.poses[:, :2], atol=1e-6
    )
    assert replayed.report["metrics"]["ate"]["translation_m"]["rmse"] < 0.3
    from raspectloc_common.recording import RecordingWriter, WriterParams

    bare = tmp_path / "bare.mcap"
    RecordingWriter(bare, WriterParams(), root="test").close()
    with pytest.raises(TrajectoryError, match=r"bare.mcap: needs odom and probe/scan messages"):
        run_recording(bare, hotel, params, PreprocessingParams(), InitialPose((0.3, 0.3, 0.3)))


def test_metrics_of_a_run_shorter_than_the_rpe_step_report_no_rpe():
    from raspectloc_common.experiment import _metrics

    stamps = np.arange(5.0)
    poses = np.c_[np.linspace(0.0, 0.5, 5), np.zeros(5), np.zeros(5)]
    out = _metrics(Trajectory(stamps, poses), Trajectory(stamps, poses + [0.01, 0.0, 0.0]))
    assert out["ate"]["translation_m"]["rmse"] == pytest.approx(0.01)
    assert out["rpe"] is None and "0.500 m" in out["rpe_note"]


def test_the_paper_setting_is_unchanged_by_the_new_inputs(hotel, small_preset):
    """Estimates saved from commit 0d35576 (before extrinsics, lidar and the readings buffer):
    a sweep preset keeps AMCL's gating and the probe's ranges, bit for bit."""
    params = filter_params_for(small_preset, particles=300)
    assert not params.accumulate_readings and params.probe_mount == (0.0, 0.0, 0.0)
    scenario = Scenario.build(hotel, corridor_truth(), small_preset, seed=3)
    result = run_scenario(scenario, params, PreprocessingParams(), InitialPose((0.5, 0.5, 0.5)))
    poses = result.estimate.poses
    assert len(poses) == 34 and result.report["counters"]["scans_gated"] == 67
    np.testing.assert_allclose(
        poses[-1], [12.9057813453319, 7.500822195119549, -0.0005370459409772543], rtol=1e-9
    )
    assert float(poses.sum()) == pytest.approx(525.867509216373, rel=1e-12)


def test_a_run_with_a_lidar_uses_it_as_the_range_input(hotel, tmp_path):
    path = tmp_path / "lidar.yaml"
    path.write_text(
        "base: paper\nscan:\n  bearings: 91\n  bearing_start_deg: -180\n  bearing_stop_deg: 180\n"
        "lidar:\n  enabled: true\n  mount: [-0.05, 0.02, 0.1]\n"
    )
    preset = load_preset(path)
    params = filter_params_for(preset, particles=300, eps_range=0.5, eps_material=0.5)
    assert params.lidar_mount == (-0.05, 0.02, 0.1)
    scenario = Scenario.build(hotel, corridor_truth(), preset, seed=3)
    result = run_scenario(scenario, params, PreprocessingParams(), InitialPose((0.5, 0.5, 0.5)))
    counters = result.report["counters"]
    assert counters["lidar_scans_used"] == result.report["updates"]
    assert counters["lidar_scans_synthesised"] == counters["lidar_scans_used"]
    assert result.report["metrics"]["ate"]["translation_m"]["rmse"] < 0.2


def test_consistency_nees_against_scipy_chi2():
    """A consistent estimator's 2-D NEES is chi-square with 2 degrees of freedom (mean 2)."""
    from scipy.stats import chi2

    from raspectloc_common.experiment import consistency

    rng = np.random.default_rng(0)
    k = 4000
    a = rng.normal(size=(k, 2, 2))
    cov = a @ np.transpose(a, (0, 2, 1)) + 0.1 * np.eye(2)
    errors = np.array([rng.multivariate_normal(np.zeros(2), c) for c in cov])
    c = consistency(errors, cov, np.full(k, 0.3))
    assert abs(c["nees_2d_mean"] - chi2(2).mean()) < 0.15
    assert abs(c["nees_2d_median"] - chi2(2).median()) < 0.1
    assert c["ess_ratio_median"] == 0.3 and c["ess_below_half_fraction"] == 1.0
    over = consistency(3.0 * errors, cov, np.full(k, 0.8))  # errors 3x the claimed spread
    assert abs(over["nees_2d_mean"] - 9 * chi2(2).mean()) < 1.5
    assert over["ess_below_half_fraction"] == 0.0
    assert consistency(np.empty((0, 2)), np.empty((0, 2, 2)), np.empty(0)) == {"updates": 0}
