"""``raspectloc map learn`` over a recording, ``map render --confidence``: output and errors."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from raspectloc_common.material_map import MaterialMap
from raspectloc_common.trajectory import Trajectory, write_tum
from services.cli import main
from tests.raspectloc_common import _learn_world as lw


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A mapping run recorded with sim/truth and loc/pose, the occupancy map, a library."""
    tmp = tmp_path_factory.mktemp("learn")
    world = lw.world_map()
    sc = lw.scenario(world, bearings=41)
    rec = lw.write_recording(tmp / "run.mcap", sc, loc_pose=sc.truth)
    lw.occupancy_map(world).save(tmp / "occ")
    lw.library_map().save(tmp / "lib")
    return tmp, world, sc, rec


def _names(m: MaterialMap) -> np.ndarray:
    return np.array([mat.name for mat in m.materials] + ["-"])[m.legend_id]


def test_help(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["map", "learn", "--help"])
    assert exc.value.code == 0
    assert "usage: raspectloc map learn" in capsys.readouterr().out


@pytest.mark.parametrize("poses", ["sim/truth", "tum", None])
def test_learn_labels_the_walls(run, poses, capsys):
    tmp, world, sc, rec = run
    out = tmp / f"out-{poses and poses.replace('/', '-')}"
    args = [
        "map",
        "learn",
        str(rec),
        str(out),
        "--map",
        str(tmp / "occ"),
        "--library",
        str(tmp / "lib"),
    ]
    if poses == "tum":
        write_tum(tmp / "truth.tum", sc.truth)
        args += ["--poses", str(tmp / "truth.tum")]
    elif poses is not None:
        args += ["--poses", poses]
    assert main(args) == 0
    text = capsys.readouterr().out
    source = {"tum": str(tmp / "truth.tum"), None: f"{rec}:loc/pose"}.get(poses, f"{rec}:{poses}")
    assert f"poses from {source}" in text
    assert "new material 'learned 1'" in text and "learned.npz" in text
    learned = MaterialMap.load(out)
    hits = np.load(out / "learned.npz")["hits"] > 0
    want = np.where(_names(world) == "steel", "learned 1", _names(world))
    np.testing.assert_array_equal(_names(learned)[hits], want[hits])
    assert np.all(_names(learned)[:, 41:][world.occupied[:, 41:]] == "unknown")
    assert learned.spectrum_names == ("brick", "wood", "glass", "learned 1")
    assert "segments:" in (out / "learned.yaml").read_text()


def test_render_confidence(run, capsys):
    tmp, _, _, rec = run
    out = tmp / "rendered"
    assert main(["map", "learn", str(rec), str(out), "--map", str(tmp / "occ"),
                 "--library", str(tmp / "lib"), "--poses", "sim/truth"]) == 0  # fmt: skip
    capsys.readouterr()
    assert (
        main(["map", "render", str(out), str(tmp / "c.png"), "--confidence", "--scale", "2"]) == 0
    )
    assert main(["map", "render", str(out), str(tmp / "p.png"), "--scale", "2"]) == 0
    shaded, plain = Image.open(tmp / "c.png"), Image.open(tmp / "p.png")
    assert min(shaded.size[1], plain.size[1]) >= 2 * lw.H  # the legend has one row more
    a = np.asarray(shaded)[: 2 * lw.H, : 2 * lw.W]
    b = np.asarray(plain)[: 2 * lw.H, : 2 * lw.W]
    assert np.any(a != b) and np.all(a.astype(int) >= b.astype(int))  # paler, never darker
    # a map that was not learned has no confidence layer
    assert main(["map", "render", str(tmp / "occ"), str(tmp / "x.png"), "--confidence"]) == 2
    assert "learned.npz: no such file" in capsys.readouterr().err


def test_errors_name_the_file_or_field(run, tmp_path, capsys):
    tmp, world, sc, rec = run
    base = ["map", "learn", str(rec), str(tmp_path / "o"), "--map", str(tmp / "occ"),
            "--library", str(tmp / "lib")]  # fmt: skip

    def error(*extra: str, args=None) -> str:
        assert main((args or base) + list(extra)) == 2
        return capsys.readouterr().err.strip()

    bare = lw.write_recording(tmp_path / "bare.mcap", sc, truth_key=False)
    err = error(args=["map", "learn", str(bare), str(tmp_path / "o"), "--map", str(tmp / "occ")])
    assert f"--poses: {bare} has neither loc/pose nor sim/truth messages" in err
    late = Trajectory(sc.truth.stamps + 1000.0, sc.truth.poses)
    write_tum(tmp_path / "late.tum", late)
    err = error("--poses", str(tmp_path / "late.tum"))
    assert "the poses do not cover the recording" in err and "late.tum" in err
    assert "--poses: nowhere.tum: neither loc/pose, sim/truth nor a TUM file" in error(
        "--poses", "nowhere.tum")  # fmt: skip
    err = error(args=["map", "learn", str(bare), str(tmp_path / "o"), "--map", str(tmp / "occ"),
                      "--poses", "sim/truth"])  # fmt: skip
    assert f"{bare}: --poses sim/truth: 0 pose messages" in err
    free = MaterialMap(
        0.1, (0, 0, 0), np.full((4, 4), -1), [], np.zeros((0, lw.AXIS.n)), [], lw.AXIS
    )
    free.save(tmp_path / "free")
    err = error(
        args=["map", "learn", str(rec), str(tmp_path / "o"), "--map", str(tmp_path / "free")]
    )
    assert "no occupied cells: nothing to learn" in err and "free" in err
    assert "--library: " in error("--library", str(tmp_path))
    assert f"{tmp_path / 'none.mcap'}: no such recording" in error(
        args=["map", "learn", str(tmp_path / "none.mcap"), "o", "--map", str(tmp / "occ")])  # fmt: skip
    assert "max_range: must be > 0" in error("--max-range", "0")
    (tmp_path / "p.yaml").write_text("footprint: 1\n")
    assert "footprint" in error("--params", str(tmp_path / "p.yaml"))


def test_a_library_folder_keeps_its_metadata_and_gains_the_new_material(run, tmp_path, capsys):
    from raspectloc_common.library import migrate, read_library

    tmp, _, _, rec = run
    lw.library_map().save(tmp_path / "lib")
    migrate(tmp_path / "lib")  # the spectra as a library folder (library/library.yaml)
    out = tmp_path / "out"
    assert main(["map", "learn", str(rec), str(out), "--map", str(tmp / "occ"),
                 "--library", str(tmp_path / "lib" / "library")]) == 0  # fmt: skip
    capsys.readouterr()
    lib = read_library(out / "library")
    assert lib.names == ("brick", "wood", "glass", "learned 1")
    assert lib.metadata("brick")["source"] == "migrated from spectra.csv"
    assert lib.metadata("learned 1")["readings_used"] >= 5
