"""services/cli.py: the missing-extra message, EXTRAS against pyproject.toml, --version."""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
import types
from pathlib import Path

import pytest

from services import cli

REPO = Path(__file__).resolve().parents[2]
IMPORT_NAMES = {"pyserial": "serial", "rerun-sdk": "rerun", "eclipse-zenoh": "zenoh", "pyusb": "usb",
                "dynamixel-sdk": "dynamixel_sdk"}
"""Distribution -> import name where they differ."""


def test_extras_table_matches_pyproject() -> None:
    """Every import name in EXTRAS is installed by the extra it names; every package of a
    runtime extra (not the dev tools) is in EXTRAS."""
    extras = tomllib.loads((REPO / "pyproject.toml").read_text())["project"][
        "optional-dependencies"
    ]
    dists = {extra: {re.split(r"[<>=\[ ;]", req, maxsplit=1)[0] for req in reqs}
             for extra, reqs in extras.items()}  # fmt: skip
    module_of = lambda dist: IMPORT_NAMES.get(dist, dist)  # noqa: E731
    for module, extra in cli.EXTRAS.items():
        assert module in {module_of(d) for d in dists[extra]}, (module, extra)
    tools = {"raspectloc", "pytest", "hypothesis", "ruff"}
    for extra, names in dists.items():
        for dist in names - tools:
            assert module_of(dist) in cli.EXTRAS, f"{dist} (extra {extra!r}) missing from EXTRAS"


def _fake_command(monkeypatch: pytest.MonkeyPatch, missing: str) -> None:
    def run(_args) -> int:
        raise ModuleNotFoundError(f"No module named {missing!r}", name=missing)

    module = types.SimpleNamespace(__doc__="fake", add_arguments=lambda p: None, run=run)
    monkeypatch.setitem(sys.modules, "tests_fake_command", module)
    monkeypatch.setitem(cli.COMMANDS, "record", ("tests_fake_command", "fake"))


def test_a_missing_extra_is_one_line_and_exit_2(monkeypatch, capsys) -> None:
    _fake_command(monkeypatch, "mcap")
    assert cli.main(["record"]) == 2
    assert capsys.readouterr().err.splitlines() == [
        "raspectloc record needs the 'all' extra: pip install 'raspectloc[all]' "
        "(no module named 'mcap')"
    ]
    _fake_command(monkeypatch, "serial.tools")
    assert cli.main(["record"]) == 2
    assert "needs the 'probe' extra: pip install 'raspectloc[probe]'" in capsys.readouterr().err


def test_a_missing_module_that_is_no_extra_is_a_bug(monkeypatch) -> None:
    _fake_command(monkeypatch, "raspectloc_common.nothing")
    with pytest.raises(ModuleNotFoundError):
        cli.main(["record"])


def test_version_names_the_commit_in_a_checkout() -> None:
    out = subprocess.run([sys.executable, "-m", "services.cli", "--version"], cwd=REPO,
                         capture_output=True, text=True, check=True).stdout  # fmt: skip
    if not (REPO / ".git").exists():
        pytest.skip("not a git checkout")
    head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True,
                          text=True, check=True).stdout.strip()  # fmt: skip
    match = re.fullmatch(r"raspectloc \S+ \(commit ([0-9a-f]{12})(-dirty)?, checkout (.+)\)\n", out)
    assert match and head.startswith(match[1]) and Path(match[3]) == REPO, out
