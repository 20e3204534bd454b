"""``raspectloc probe``: help text with an example config, one-line errors for bad configs."""

from __future__ import annotations

import subprocess
import sys

import yaml

from services.cli import build_parser
from services.probe.cli import SECTION
from services.probe.service import parse_section
from tests.services.probe.harness import REPO


def example_config(help_text: str) -> dict:
    """The YAML example embedded in the help text (the indented block after 'Example')."""
    block = help_text.split("Example", 1)[1].split("\n\n", 2)[1]
    return yaml.safe_load(block)


def test_help_explains_the_config_with_an_example_that_parses() -> None:
    parser, _ = build_parser("probe")
    text = parser.format_help()
    for word in ("--config", "--root", "--connect", "--name", "srv/probe/config", "per_reading"):
        assert word in text
    config = example_config(text)
    assert set(config) == {"bus", SECTION}
    params, driver = parse_section(config[SECTION], "example")
    assert params.driver == "sim" and driver.map == "maps/hotel"


def run_cli(*args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "services.cli", "probe", *args]
    return subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=30)


def test_bad_config_is_one_line_naming_the_key_and_exit_2(tmp_path) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump({"bus": {"connect": ["tcp/127.0.0.1:7447"]},
                                    "probe": {"sim": {"route": {"tum": "x.tum"}, "sedd": 1}}}))  # fmt: skip
    done = run_cli("--config", str(path))
    assert done.returncode == 2
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("raspectloc probe: error:") and "probe.sim: unknown key 'sedd'" in last
    path.write_text("bus: {}\nprob: {}\n")
    done = run_cli("--config", str(path))
    assert done.returncode == 2 and "unknown key 'prob'" in done.stderr
