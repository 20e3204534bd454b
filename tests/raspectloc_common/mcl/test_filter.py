"""The particle filter end to end on the four-wall room with simulated probe readings."""

from dataclasses import replace

import numpy as np
import pytest

from raspectloc_common.geometry import compose
from raspectloc_common.mcl.filter import MaterialMcl, Scan
from raspectloc_common.mcl.motion import OdometryMotionModelParams
from raspectloc_common.mcl.params import FilterParams
from raspectloc_common.sim.probe import ProbePhysicsParams, ProbeSimulator
from raspectloc_common.spectra import PreprocessingParams, Preprocessor

BEARINGS = np.deg2rad(np.arange(-180, 180, 2.0))


def _drive(n_steps=12):
    """Truth poses of a drive east then north through the room, 0.3 m per step."""
    poses = [np.array([2.0, 1.5, 0.0])]
    for k in range(n_steps):
        step = np.array([0.3, 0.0, 0.0]) if k < 8 else np.array([0.3, 0.0, 0.3])
        poses.append(compose(poses[-1], step))
    return np.array(poses)


def _run(room, params, seed=0, start_offset=(0.5, -0.4, 0.4), sigma=(1.0, 1.0, 1.0), nan_at=None):
    truth = _drive()
    probe = ProbeSimulator(room, ProbePhysicsParams())
    pre = Preprocessor(PreprocessingParams(), room.axis)
    mcl = MaterialMcl(room, params, pre, seed)
    mcl.initialise_gaussian(truth[0] + np.asarray(start_offset), np.asarray(sigma))
    # Odometry = truth here (frame offset by a constant): the filter only uses increments.
    odom = compose(np.array([10.0, -3.0, 1.0]), truth)
    rng = np.random.default_rng(seed + 100)
    estimates = []
    for k, pose in enumerate(truth):
        mcl.add_odometry(float(k), odom[k])
        readings = probe.read(np.repeat(pose[None], BEARINGS.size, 0), BEARINGS, rng)
        counts = readings.spectra
        if nan_at == k:
            counts = np.where(readings.has_spectrum[:, None], np.nan, counts)
        scan = Scan(
            np.full(BEARINGS.size, float(k)),
            BEARINGS,
            readings.ranges,
            counts,
            readings.has_spectrum,
        )
        if nan_at == k:
            with pytest.raises(ValueError, match="NaN"):
                mcl.process_scan(scan)
            continue
        result = mcl.process_scan(scan)
        if result is not None:
            assert np.all(np.isfinite(result.estimate.pose))
            estimates.append((k, result.estimate.pose))
    errors = [np.hypot(*(truth[k, :2] - est[:2])) for k, est in estimates]
    return mcl, estimates, np.array(errors)


# The odometry below is exact, so the motion noise only needs to keep the cloud alive.
PARAMS = FilterParams(
    particles=300, update_min_d=0.2, update_min_a=0.2, max_range=12.0,
    motion=OdometryMotionModelParams(alpha1=0.02, alpha2=0.02, alpha3=0.02, alpha4=0.02),
)  # fmt: skip


def test_materials_only_converges_from_a_coarse_start(room):
    mcl, estimates, errors = _run(room, PARAMS)
    assert len(estimates) == 13  # first update forced, then every 0.3 m step passes the gate
    # The start is 0.7 m and 0.4 rad off; four uniform walls only fix the pose at the corners,
    # so convergence takes a few steps here (the CVSSP map converges at the first update).
    assert errors[0] < 0.7
    assert np.mean(errors[-5:]) < 0.1


@pytest.mark.parametrize(
    "overrides",
    [
        {"combination": "sum_of_cubes"},
        {"anneal_first_update": False},
        {"eps_range": 0.5, "eps_material": 0.5},
        {"eps_range": 1.0, "eps_material": 0.0, "range_model": "beam"},
        {"material_model": "likelihood_field", "eps_range": 0.2, "eps_material": 0.8},
        {"alpha_slow": 0.001, "alpha_fast": 0.1},
    ],
)
def test_every_configuration_runs_and_stays_finite(room, overrides):
    _, estimates, errors = _run(room, replace(PARAMS, **overrides))
    assert len(estimates) == 13 and np.all(np.isfinite(errors))


def test_seeded_runs_repeat_bit_for_bit(room):
    a, _, _ = _run(room, PARAMS, seed=7)
    b, _, _ = _run(room, PARAMS, seed=7)
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.log_weights, b.log_weights)
    c, _, _ = _run(room, PARAMS, seed=8)
    assert not np.array_equal(a.poses, c.poses)


@pytest.mark.parametrize("overrides", [{}, {"eps_range": 0.5, "eps_material": 0.5,
                                           "range_model": "beam"}])  # fmt: skip
def test_a_bounded_panorama_cache_changes_no_pose(room, overrides):
    # 0.02 MB holds 18 panoramas at 360 bins; the 300 particles' cells are many more, so the
    # cache drops and recasts cells every update, and a recast row is the same cast.
    a, _, _ = _run(room, replace(PARAMS, **overrides), seed=3)
    b, _, _ = _run(room, replace(PARAMS, panorama_cache_mb=0.02, **overrides), seed=3)
    assert b.counters["panorama_cells_dropped"] > 0 and "panorama_cells_dropped" not in a.counters
    assert b.cache.cells_filled < a.cache.cells_filled
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.log_weights, b.log_weights)


def test_kld_adapts_the_particle_count(room):
    params = replace(
        PARAMS,
        kld=__import__("raspectloc_common.mcl.resampling", fromlist=["KldParams"]).KldParams(
            min_particles=100, max_particles=2000
        ),
    )
    mcl, _, errors = _run(room, params)
    assert 100 <= mcl.poses.shape[0] < 2000


def test_gating_and_odometry_coverage(room):
    pre = Preprocessor(PreprocessingParams(), room.axis)
    mcl = MaterialMcl(room, PARAMS, pre, 0)
    mcl.initialise_global()
    scan = Scan(
        np.array([5.0]),
        np.array([0.0]),
        np.array([np.nan]),
        np.zeros((1, room.axis.n)),
        np.array([False]),
    )
    assert mcl.process_scan(scan) is None  # no odometry yet
    assert mcl.counters["scans_outside_odometry"] == 1
    mcl.add_odometry([0.0, 10.0], np.zeros((2, 3)))
    assert mcl.process_scan(scan) is not None  # the first update is forced
    assert mcl.process_scan(scan) is None  # no motion since
    assert mcl.counters["scans_gated"] == 1


def test_restarted_odometry_starts_a_new_time_line_without_moving_particles(room):
    pre = Preprocessor(PreprocessingParams(), room.axis)
    mcl = MaterialMcl(room, PARAMS, pre, 0)
    mcl.initialise_gaussian(np.array([2.0, 1.5, 0.0]), np.array([0.1, 0.1, 0.1]))
    mcl.add_odometry([100.0, 101.0], np.array([[1.0, 2.0, 0.0], [1.0, 2.0, 0.0]]))
    mcl.process_scan(Scan(np.array([101.0]), np.array([0.0]), np.array([np.nan]),
                          np.zeros((1, room.axis.n)), np.array([False])))  # fmt: skip
    before, last = mcl.poses.copy(), mcl.last_update_odometry
    mcl.restart_odometry()
    assert mcl.odometry.span is None and not mcl.needs_update(101.0)
    mcl.add_odometry([0.0, 1.0], np.array([[1.0, 2.0, 0.0], [1.0, 2.0, 0.0]]))  # clock stepped back
    assert mcl.odometry.span == (0.0, 1.0)
    np.testing.assert_array_equal(mcl.poses, before)
    np.testing.assert_array_equal(mcl.last_update_odometry, last)


def test_bad_spectra_are_rejected_and_the_filter_stays_usable(room):
    mcl, estimates, errors = _run(room, PARAMS, nan_at=5)
    assert len(estimates) == 12 and np.all(np.isfinite(errors))


def test_vanished_weights_recover_and_say_so(room, monkeypatch):
    pre = Preprocessor(PreprocessingParams(), room.axis)
    mcl = MaterialMcl(room, replace(PARAMS, anneal_first_update=False), pre, 0)
    mcl.initialise_gaussian(np.array([4.0, 3.0, 0.0]), np.array([0.5, 0.5, 0.5]))
    monkeypatch.setattr(
        mcl, "_log_likelihood", lambda poses, obs, ranges=None: np.full(poses.shape[0], -np.inf)
    )
    mcl.add_odometry([0.0, 1.0], np.zeros((2, 3)))
    scan = Scan(
        np.array([0.5]),
        np.array([0.0]),
        np.array([np.nan]),
        np.zeros((1, room.axis.n)),
        np.array([False]),
    )
    result = mcl.process_scan(scan)
    assert result.recovered and mcl.counters["recoveries"] == 1
    assert np.all(np.isfinite(result.estimate.pose)) and np.all(np.isfinite(mcl.poses))


def test_params_are_checked():
    with pytest.raises(ValueError, match="particles"):
        FilterParams(particles=0)
    with pytest.raises(ValueError, match="eps_range"):
        FilterParams(eps_range=0.0, eps_material=0.0)
    with pytest.raises(ValueError, match="function"):
        FilterParams(function="cosine")
    with pytest.raises(ValueError, match="alpha_fast"):
        FilterParams(alpha_slow=0.1, alpha_fast=0.05)
    for bad in (0.0, -1.0, float("nan"), float("inf"), 1e-4):
        with pytest.raises(ValueError, match="panorama_cache_mb"):
            FilterParams(panorama_cache_mb=bad)


@pytest.mark.parametrize(
    "overrides",
    [
        {},
        {"eps_range": 0.5, "eps_material": 0.5},
        {"eps_range": 1.0, "eps_material": 0.0, "range_model": "beam"},
    ],
)
def test_compiled_and_numpy_paths_agree(room, monkeypatch, overrides):
    from raspectloc_common.mcl import _kernels, panorama, sensors

    if not _kernels.available:
        pytest.skip("numba not installed")
    params = replace(PARAMS, **overrides)
    compiled, _, _ = _run(room, params, seed=5)
    monkeypatch.setattr(panorama._kernels, "available", False)
    monkeypatch.setattr(sensors, "_compiled", False)
    plain, _, _ = _run(room, params, seed=5)
    np.testing.assert_allclose(plain.poses, compiled.poses, rtol=0, atol=1e-9)


@pytest.mark.parametrize(
    "overrides", [{}, {"eps_range": 0.5, "eps_material": 0.5, "material_model": "likelihood_field"}]
)
def test_warm_up_leaves_the_filter_as_it_was(room, overrides):
    pre = Preprocessor(PreprocessingParams(), room.axis)
    mcl = MaterialMcl(room, replace(PARAMS, **overrides), pre, 0)
    mcl.initialise_gaussian(np.array([4.0, 3.0, 0.0]), np.array([0.5, 0.5, 0.5]))
    poses, weights, state = mcl.poses.copy(), mcl.log_weights.copy(), mcl.rng.bit_generator.state
    mcl.warm_up()
    np.testing.assert_array_equal(mcl.poses, poses)
    np.testing.assert_array_equal(mcl.log_weights, weights)
    assert mcl.rng.bit_generator.state == state and mcl.counters["updates"] == 0


def test_thread_count_is_checked_and_capped_at_numbas():
    import numba

    from raspectloc_common.mcl import _kernels
    from raspectloc_common.mcl.params import FilterParams

    with pytest.raises(ValueError, match="threads: must be >= 0"):
        FilterParams(threads=-1)
    before = numba.get_num_threads()
    try:
        assert _kernels.use_threads(10_000) == numba.config.NUMBA_NUM_THREADS
        assert numba.get_num_threads() == numba.config.NUMBA_NUM_THREADS
        assert _kernels.use_threads(1) == 1 and numba.get_num_threads() == 1
    finally:
        numba.set_num_threads(before)


def test_progress_is_called_before_every_likelihood_evaluation(room, monkeypatch):
    # The service ticks its loop watchdog here: a tempered first update evaluates the
    # likelihood once per stage and Metropolis step, so it must call progress as often.
    calls = {"progress": 0, "likelihood": 0}
    honest_likelihood, honest_init = MaterialMcl._log_likelihood, MaterialMcl.__init__

    def counted(self, *args, **kwargs):
        calls["likelihood"] += 1
        return honest_likelihood(self, *args, **kwargs)

    def init(self, *args, **kwargs):
        honest_init(self, *args, **kwargs)
        self.progress = lambda: calls.__setitem__("progress", calls["progress"] + 1)

    monkeypatch.setattr(MaterialMcl, "_log_likelihood", counted)
    monkeypatch.setattr(MaterialMcl, "__init__", init)
    mcl, estimates, _ = _run(room, PARAMS)
    assert mcl.counters["anneal_stages"] >= 1
    assert calls["progress"] == calls["likelihood"] > len(estimates)
