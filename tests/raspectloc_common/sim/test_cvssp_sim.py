"""The simulator on the real CVSSP map and tour 0 (skipped without the dataset)."""

from __future__ import annotations

import numpy as np
import pytest

from raspectloc_common.cvssp import import_cvssp
from raspectloc_common.geometry import relative
from raspectloc_common.sim.presets import load_preset
from raspectloc_common.sim.scenario import Scenario
from raspectloc_common.trajectory import read_tum

pytestmark = pytest.mark.dataset


@pytest.fixture(scope="module")
def cvssp(cvssp_dataset, tmp_path_factory):
    world = import_cvssp(cvssp_dataset, tmp_path_factory.mktemp("cvssp_map"))
    return world, read_tum(cvssp_dataset / "groundtruth" / "tour0.tum")


def test_cluttered_tour0(cvssp):
    world, truth = cvssp
    sc = Scenario.build(world, truth, load_preset("cluttered"), seed=0, with_ranges=True)
    assert len(sc.clutter) == 40
    for ob in sc.clutter:
        xy = world.cell_to_world(ob.cells)
        d = np.hypot(*(truth.positions[:, None, :] - xy[None, :, :]).transpose(2, 0, 1)).min()
        assert d >= 0.6
    r = sc.scan(200)
    assert r.has_spectrum.mean() > 0.8  # indoors, 12 m: most bearings see a material
    hit = np.isfinite(r.ranges)
    assert np.abs(r.ranges[hit] - r.truth_range[hit]).max() < 0.06  # 0.01 m sigma, 361 draws


def test_odometry_drift_on_tour0_is_wheel_like(cvssp):
    _, truth = cvssp
    preset = load_preset("paper")
    sc = Scenario.build(cvssp[0], truth, preset, seed=3)
    odo = sc.odometry
    assert odo.stamps[0] == truth.stamps[0] and odo.stamps[-1] == truth.stamps[-1]
    np.testing.assert_allclose(np.diff(odo.stamps)[:-1], 1.0 / preset.odometry.rate_hz, atol=1e-6)
    # Compare the motion over each 10 s window: odometry vs truth.
    idx = np.searchsorted(odo.stamps, np.arange(truth.stamps[0], truth.stamps[-1], 10.0))
    t_at = truth.interpolate(odo.stamps[idx]).poses
    d_true = relative(t_at[:-1], t_at[1:])
    d_odo = relative(odo.poses[idx[:-1]], odo.poses[idx[1:]])
    moved = np.hypot(d_true[:, 0], d_true[:, 1]) > 1.0
    err = np.hypot(*(d_odo - d_true)[moved, :2].T) / np.hypot(*d_true[moved, :2].T)
    assert 0.002 < np.median(err) < 0.1  # a few percent of the distance per window
