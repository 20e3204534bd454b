"""raspectloc export rosbag2, and raspectloc localise over the bag it writes: the same estimate
as over the recording; bad inputs exit 2 with one line naming the path."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from raspectloc_common.trajectory import read_tum
from services.cli import main
from tests.services.attached_map import recording_with_map

REPO = Path(__file__).resolve().parents[3]
FIXTURE = REPO / "tests" / "fixtures" / "recordings" / "0.1.0-hotel-probe36.mcap"
HOTEL = REPO / "maps" / "hotel"


def _localise(recording: Path, out: Path, *extra: str) -> list[str]:
    return ["localise", "--map", str(HOTEL), "--recording", str(recording), "--preset", "probe36",
            "--init-sigma", "0.3", "0.3", "0.3", "--quiet", "--out", str(out), *extra]  # fmt: skip


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("export") / "fixture_bag"
    assert main(["export", "rosbag2", str(FIXTURE), str(out), "--map", str(HOTEL), "--quiet"]) == 0
    return out


def test_summary_lists_the_topics_and_what_was_left_out(tmp_path, capsys):
    out = tmp_path / "b"
    assert main(["export", "rosbag2", str(FIXTURE), str(out), "--map", str(HOTEL), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert f"wrote {out}: rosbag2 (MCAP, CDR, jazzy definitions), 580 messages from 933" in text
    rows = {line.split()[0]: line.split()[1:] for line in text.splitlines()[2:8]}
    assert rows == {
        "/amcl_pose": ["geometry_msgs/msg/PoseWithCovarianceStamped", "5"],
        "/map": ["nav_msgs/msg/OccupancyGrid", "1"],
        "/odom": ["nav_msgs/msg/Odometry", "351"],
        "/raman_scan": ["raspectloc_msgs/msg/RamanScan", "7"],
        "/sim/truth": ["geometry_msgs/msg/PoseStamped", "211"],
        "/tf": ["tf2_msgs/msg/TFMessage", "5"],
    }
    assert f"map: {HOTEL}" in text
    assert "not exported (no ROS 2 counterpart): loc/diagnostics 1, sim/clock 358" in text


def test_localise_over_the_bag_gives_the_recordings_estimate(bag, tmp_path, capsys):
    assert main(_localise(FIXTURE, tmp_path / "mcap.tum")) == 0
    from_mcap = capsys.readouterr().out
    assert main(_localise(bag, tmp_path / "bag.tum")) == 0
    from_bag = capsys.readouterr().out
    assert "updates 7 from 7 scans" in from_bag and "final 0.0563 m" in from_bag
    assert from_bag.split("; filter")[0] == from_mcap.split("; filter")[0]
    a, b = read_tum(tmp_path / "mcap.tum"), read_tum(tmp_path / "bag.tum")
    np.testing.assert_array_equal(a.stamps, b.stamps)
    np.testing.assert_allclose(b.poses, a.poses, rtol=0, atol=1e-9)


def test_an_existing_out_is_refused_then_replaced_with_force(bag, capsys):
    before = (bag / "metadata.yaml").read_bytes()
    assert main(["export", "rosbag2", str(FIXTURE), str(bag), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.strip() == (
        f"raspectloc export: error: {bag}: exists already (use --force to replace it)"
    )
    assert (bag / "metadata.yaml").read_bytes() == before
    args = ["export", "rosbag2", str(FIXTURE), str(bag), "--force", "--distribution", "kilted"]
    assert main([*args, "--map", str(HOTEL), "--quiet"]) == 0
    assert "kilted definitions" in capsys.readouterr().out
    assert "raspectloc.distribution: kilted" in (bag / "metadata.yaml").read_text()


def test_help_explains_the_formats_and_topics(capsys):
    with pytest.raises(SystemExit) as done:
        main(["export", "--help"])
    assert done.value.code == 0
    text = capsys.readouterr().out
    assert "rosbag2" in text and "/amcl_pose" in text and "raspectloc_msgs/msg/RamanScan" in text
    with pytest.raises(SystemExit) as done:
        main(["export", "rosbag2", "--help"])
    assert done.value.code == 0 and "--distribution" in capsys.readouterr().out
    with pytest.raises(SystemExit) as done:
        main(["export"])  # a format is required
    assert done.value.code == 2


def test_a_bag_without_map_says_why(bag, capsys):
    assert main(["localise", "--recording", str(bag), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"raspectloc localise: error: --map: required with the rosbag2 bag {bag}")
    assert "carries no materials" in err and len(err.splitlines()) == 1


def test_absent_or_corrupt_bags_name_the_path(bag, tmp_path, capsys):
    absent = tmp_path / "absent_bag"
    assert main(_localise(absent, tmp_path / "x.tum")) == 2
    assert str(absent) in capsys.readouterr().err
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "metadata.yaml").write_text("rosbag2_bagfile_information: [\n")
    assert main(_localise(broken, tmp_path / "x.tum")) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"raspectloc localise: error: {broken}: not a readable rosbag2 bag")
    assert main(["export", "rosbag2", str(tmp_path / "none.mcap"), str(tmp_path / "o")]) == 2
    assert "none.mcap: no such recording" in capsys.readouterr().err


def test_a_missing_rosbags_names_the_extra(tmp_path, monkeypatch, capsys):
    for name in ("rosbags", "rosbags.rosbag2", "rosbags.highlevel", "rosbags.typesys"):
        monkeypatch.setitem(sys.modules, name, None)
    assert main(["export", "rosbag2", str(FIXTURE), str(tmp_path / "o"), "--quiet"]) == 2
    assert "needs the 'all' extra: pip install 'raspectloc[all]'" in capsys.readouterr().err
    assert not (tmp_path / "o").exists() and not list(tmp_path.iterdir())


def test_a_damaged_recording_exports_with_exit_1(tmp_path, capsys):
    cut = tmp_path / "cut.mcap"
    data = FIXTURE.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    assert main(["export", "rosbag2", str(cut), str(tmp_path / "b"), "--quiet"]) == 1
    out = capsys.readouterr().out
    assert f"recording damaged: {cut}: " in out and "messages recovered before it" in out
    assert (tmp_path / "b" / "metadata.yaml").is_file()


def test_localise_over_a_recording_uses_its_attached_map_without_map(tmp_path, capsys):
    recording = recording_with_map(tmp_path)
    assert main(_localise(recording, tmp_path / "given.tum")) == 0
    given = capsys.readouterr().out
    args = _localise(recording, tmp_path / "attached.tum", "--report", str(tmp_path / "r.json"))
    args.remove("--map"), args.remove(str(HOTEL))
    assert main(args) == 0
    attached = capsys.readouterr().out
    assert f"map: {HOTEL}" in given and f"map: {recording}:map.tar" in attached
    assert (
        given.split("\n", 1)[1].split("; filter")[0]
        == attached.split("\n", 1)[1].split("; filter")[0]
    )
    np.testing.assert_array_equal(read_tum(tmp_path / "given.tum").poses,
                                  read_tum(tmp_path / "attached.tum").poses)  # fmt: skip
    import json

    assert json.loads((tmp_path / "r.json").read_text())["map"] == f"{recording}:map.tar"


def test_a_recording_without_attached_map_needs_map(capsys):
    args = _localise(FIXTURE, Path("unused.tum"))
    args.remove("--map"), args.remove(str(HOTEL))
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        f"raspectloc localise: error: --map: required: {FIXTURE} carries no map.tar (record "
        "with `raspectloc record --map DIR` to attach one), give the material map folder"
    )
