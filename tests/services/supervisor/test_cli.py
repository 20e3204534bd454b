"""raspectloc up: --dry-run prints the plan and starts nothing; --host is checked."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from raspectloc_common.errors import ConfigError
from services.supervisor import cli
from services.supervisor import deployment as dep_mod

REPO = Path(__file__).resolve().parents[3]


def args(path: Path, **kw) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    argv = [str(path)] + [x for k, v in kw.items() for x in (f"--{k.replace('_', '-')}", v)]
    return parser.parse_args([a for a in argv if a is not True])


@pytest.fixture(autouse=True)
def _installed(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(dep_mod, "installed", lambda kind: True)


def test_dry_run_prints_order_commands_and_configs(capsys, tmp_path: Path) -> None:
    a = args(REPO / "deploy" / "sim.yaml", dry_run=True, log_dir=str(tmp_path / "r"))
    assert cli.run(a) == 0
    out = capsys.readouterr().out
    order = [
        line.split(".")[1].split()[0] for line in out.splitlines() if line[:5].strip()[:1].isdigit()
    ]
    assert order.index("localiser") < order.index("viewer") < order.index("odometry")
    assert order.index("probe") < order.index("odometry")
    assert "-m services.cli localiser --config" in out and "exit_with" in out
    assert "connect: ['tcp/127.0.0.1:7447']" in out
    assert not (tmp_path / "r").exists()  # nothing written or started


def test_split_needs_a_known_host(tmp_path: Path, capsys) -> None:
    split = REPO / "deploy" / "split.yaml"
    with pytest.raises(ConfigError, match=r"choose the host to start with --host \(base, robot\)"):
        cli.run(args(split))
    with pytest.raises(ConfigError, match="--host moon: not one of base, robot"):
        cli.run(args(split, host="moon"))
    assert cli.run(args(split, host="robot", dry_run=True)) == 0
    out = capsys.readouterr().out
    assert "connect tcp/base-station.local:7447" in out and "localiser (localiser)" not in out
    with pytest.raises(ConfigError, match="has no 'hosts:'"):
        cli.run(args(REPO / "deploy" / "sim.yaml", host="robot"))


def test_a_shipped_deployment_is_named_without_a_path(
    capsys, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    assert cli.run(args("sim", dry_run=True)) == 0
    out = capsys.readouterr().out
    assert f"workdir {tmp_path}" in out and str(REPO / "maps" / "hotel") in out
    (tmp_path / "sim").write_text((REPO / "deploy" / "sim.yaml").read_text().replace(
        "deployment: sim", "deployment: mine"))  # fmt: skip
    assert cli.run(args("sim", dry_run=True)) == 0  # a file of that name wins
    assert "deployment mine" in capsys.readouterr().out
    with pytest.raises(ConfigError, match=r"simm: no such deployment file, and not a shipped "
                       r"deployment \(one of: fleet, replay, ros2, secure, sim, split\)"):  # fmt: skip
        cli.run(args("simm", dry_run=True))
