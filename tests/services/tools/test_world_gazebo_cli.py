"""raspectloc world import-gazebo: the action, its output, its errors."""

from __future__ import annotations

import argparse
import json

import pytest

from raspectloc_common.errors import ConfigError
from services.cli import main
from services.tools import _world_gazebo_cli as cli
from tests.raspectloc_common.world.test_gazebo import MAPPING, make_sdf
from tests.raspectloc_common.world.test_registration import room_map


@pytest.fixture
def room(tmp_path):
    room_map().save(tmp_path / "map")
    (tmp_path / "world.sdf").write_text(make_sdf())
    (tmp_path / "mapping.yaml").write_text(MAPPING)
    return tmp_path


def _args(*argv):
    parser = argparse.ArgumentParser()
    cli.add_parser(parser.add_subparsers(dest="action"))
    return parser.parse_args(["import-gazebo", *argv])


def test_run_prints_the_summary(room, capsys):
    args = _args(str(room / "world.sdf"), str(room / "out"), "--map", str(room / "map"), "--materials", str(room / "mapping.yaml"))
    assert args.world_run is cli.run
    assert cli.run(args) == 0
    text = capsys.readouterr().out
    assert "transform (registered, world -> map)" in text and "skipped meshes: 1 (vase)" in text
    assert (room / "out" / "world.yaml").is_file()


def test_json_offset_and_no_register(room, capsys):
    base = [str(room / "world.sdf"), "--map", str(room / "map"), "--materials", str(room / "mapping.yaml"), "--json"]
    assert cli.run(_args(base[0], str(room / "a"), *base[1:], "--offset", "0.3", "-0.2", "0.0")) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["transform"] == [0.3, -0.2, 0.0] and doc["transform_source"] == "offset"
    assert cli.run(_args(base[0], str(room / "b"), *base[1:], "--no-register", "--height", "0.5")) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["transform_source"] == "none" and doc["height_m"] == 0.5
    with pytest.raises(SystemExit):
        _args(base[0], str(room / "c"), *base[1:], "--no-register", "--offset", "0", "0", "0")


def test_flag_errors_name_the_flag(room):
    with pytest.raises(ConfigError, match="--resolution"):
        cli.run(_args(str(room / "world.sdf"), str(room / "o"), "--map", str(room / "map"), "--resolution", "-1"))
    with pytest.raises(ConfigError, match="--height"):
        cli.run(_args(str(room / "world.sdf"), str(room / "o"), "--map", str(room / "map"), "--height", "nan"))
    assert not (room / "o").exists()


def test_through_the_raspectloc_command(room, capsys):
    argv = ["world", "import-gazebo", str(room / "world.sdf"), str(room / "out"), "--map", str(room / "map"),
            "--materials", str(room / "mapping.yaml")]  # fmt: skip
    assert main(argv) == 0
    assert "cells: wall" in capsys.readouterr().out
    (room / "far.sdf").write_text(make_sdf((-60.0, 0.0, 0.0)))
    argv[2], argv[3] = str(room / "far.sdf"), str(room / "far")
    assert main(argv) == 2
    assert "does not overlap the map" in capsys.readouterr().err
    assert not (room / "far").exists()


def test_help_describes_the_transform(capsys):
    with pytest.raises(SystemExit):
        main(["world", "import-gazebo", "--help"])
    text = capsys.readouterr().out
    assert "world -> map" in text and "--materials" in text and "--no-register" in text
