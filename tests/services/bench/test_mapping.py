"""bench mapping: the localiser's poses between updates, the targets, bad arguments."""

from __future__ import annotations

import numpy as np
import pytest

from raspectloc_common.geometry import compose
from raspectloc_common.trajectory import Trajectory
from services.bench._mapping_report import target_lines
from services.bench.mapping import localiser_poses
from services.cli import main


def test_localiser_poses_apply_the_last_update_to_the_odometry():
    t = np.linspace(0.0, 10.0, 101)
    truth = np.column_stack([0.3 * t, np.sin(t), 0.1 * t])
    odom_frame = np.array([5.0, -2.0, 0.7])  # the odometry's own origin
    odometry = Trajectory(t, compose(odom_frame, truth))
    updates = Trajectory(t[10::20], truth[10::20])  # perfect updates, every 2 s
    rebuilt = localiser_poses(updates, odometry)
    assert rebuilt.stamps[0] == pytest.approx(1.0) and rebuilt.stamps[-1] == pytest.approx(10.0)
    np.testing.assert_allclose(rebuilt.poses, truth[10:], atol=1e-9)


def test_targets_say_met_or_missed():
    def row(name, ate):
        return {"world": "w", "map": name, "tour": 0, "runs": {"c": {"ate": {"rmse": ate}}}}

    loc = [row("painted", 0.04), row("learned, truth poses", 0.045),
           row("learned, localiser poses", 0.07)]  # fmt: skip
    lines = target_lines(loc, ["w"], [0], {"c": {}}, 1.5, 0.05)
    assert lines[0].endswith("learned 0.045 m vs painted 0.040 m (x1.12): within 1.5x met, "
                             "under 0.05 m met; both: MET")  # fmt: skip
    assert "(x1.75): within 1.5x MISSED, under 0.05 m MISSED; both: MISSED" in lines[1]


@pytest.mark.parametrize(("extra", "message"), [
    (["--tours", "3"], "--tours: the dataset has tours 0, 1, 2"),
    (["--seeds", "-1"], "--seeds: seeds must be >= 0"),
    (["--duration-s", "0"], "--duration-s: must be > 0"),
])  # fmt: skip
def test_bad_arguments_are_one_clear_line(tmp_path, capsys, extra, message):
    (tmp_path / "groundtruth").mkdir()
    assert main(["bench", "mapping", "--dataset", str(tmp_path), *extra]) == 2
    assert message in capsys.readouterr().err


def test_ray_coverage_counts_rays_ending_on_labelled_cells():
    from raspectloc_common.sim.presets import load_preset
    from services.bench.mapping import ray_coverage
    from tests.raspectloc_common import _learn_world as lw

    world, preset = lw.world_map(), load_preset("field")
    full = ray_coverage(world, lw.truth(), preset)
    bare = ray_coverage(lw.occupancy_map(world), lw.truth(), preset)
    assert full["rays"] == bare["rays"] > 0 and full["hit"] == bare["hit"] > 0
    assert full["labelled"] == full["hit"] and bare["labelled"] == 0
