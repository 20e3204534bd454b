"""``raspectloc odometry``: help text with an example config, one-line errors for bad configs."""

from __future__ import annotations

import subprocess
import sys

import yaml

from services.cli import build_parser
from services.odometry.cli import SECTION
from services.odometry.service import parse_section
from tests.services.probe.harness import REPO


def example_config(help_text: str, marker: str = "Example 1") -> dict:
    """The YAML example embedded in the help text (the indented block after ``marker``)."""
    block = help_text.split(marker, 1)[1].split("\n\n", 2)[1]
    return yaml.safe_load(block)


def test_help_explains_the_config_with_an_example_that_parses() -> None:
    parser, _ = build_parser("odometry")
    text = parser.format_help()
    for word in ("--config", "--root", "--connect", "--name", "lockstep", "tum"):
        assert word in text
    config = example_config(text)
    assert set(config) == {"bus", SECTION}
    params, source = parse_section(config[SECTION], "example")
    assert params.source == "sim" and source.map == "maps/hotel" and source.speed == 4.0
    tum = example_config(text, "Example 2")
    assert parse_section(tum[SECTION], "example 2")[1].file == "odom.tum"


def run_cli(*args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "services.cli", "odometry", *args]
    return subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=30)


def test_bad_config_is_one_line_naming_the_key_and_exit_2(tmp_path) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump({"bus": {"connect": ["tcp/127.0.0.1:7447"]},
                                    "odometry": {"sim": {"route": {"tum": "x.tum"}, "sedd": 1}}}))  # fmt: skip
    done = run_cli("--config", str(path))
    assert done.returncode == 2
    last = done.stderr.strip().splitlines()[-1]
    assert (
        last.startswith("raspectloc odometry: error:")
        and "odometry.sim: unknown key 'sedd'" in last
    )
    path.write_text("bus: {}\nodometer: {}\n")
    done = run_cli("--config", str(path))
    assert done.returncode == 2 and "unknown key 'odometer'" in done.stderr
