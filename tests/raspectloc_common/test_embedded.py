"""raspectloc_common.embedded: the package's deployments and hotel map are the repository's
(links), every file of them is package data, and names resolve from any folder."""

from __future__ import annotations

import fnmatch
import tomllib
from pathlib import Path

import pytest

from raspectloc_common import embedded
from raspectloc_common.errors import ConfigError
from raspectloc_common.material_map import MaterialMap

REPO = Path(__file__).resolve().parents[2]


def test_the_embedded_files_are_the_repositorys() -> None:
    root = embedded.root()
    assert (root / "deploy").resolve() == REPO / "deploy"
    assert (root / "maps" / "hotel").resolve() == REPO / "maps" / "hotel"


def test_package_data_covers_every_embedded_file() -> None:
    """A file added to deploy/ or maps/hotel that the patterns miss would be left out of the
    wheel (tests/test_packaging.py checks the wheel's copies byte for byte)."""
    config = tomllib.loads((REPO / "pyproject.toml").read_text())
    patterns = config["tool"]["setuptools"]["package-data"]["raspectloc_common.embedded"]
    root = embedded.root()
    files = [p for folder in ("deploy", "maps/hotel") for p in (root / folder).rglob("*")
             if p.is_file()]
    assert len(files) >= 9
    for f in files:
        rel = f.relative_to(root).as_posix()
        assert any(fnmatch.fnmatchcase(rel, pat) for pat in patterns), rel


def test_locate_prefers_the_path_then_the_embedded_entry(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    assert embedded.locate("maps/hotel") == REPO / "maps" / "hotel"
    assert embedded.locate("maps/nowhere") == Path("maps/nowhere")
    assert embedded.locate("maps/nowhere", tmp_path) == tmp_path / "maps/nowhere"
    assert embedded.locate(tmp_path / "maps/hotel") == tmp_path / "maps/hotel"  # absolute: as is
    (tmp_path / "maps" / "hotel").mkdir(parents=True)
    assert embedded.locate("maps/hotel") == Path("maps/hotel")  # the user's own wins
    assert embedded.locate("maps/hotel", tmp_path) == tmp_path / "maps/hotel"


def test_deployment_names(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert embedded.deployments() == ["fleet", "replay", "ros2", "secure", "sim", "split"]
    assert embedded.deployment("sim") == REPO / "deploy" / "sim.yaml"
    assert embedded.deployment("deploy/split.yaml") == REPO / "deploy" / "split.yaml"
    (tmp_path / "sim").write_text("deployment: mine\n")
    assert embedded.deployment("sim") == Path("sim")
    with pytest.raises(ConfigError, match=r"^sim\.yaml: no such deployment file.*one of: fleet, replay"):
        embedded.deployment("sim.yaml")


def test_the_embedded_map_loads_from_any_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    m = MaterialMap.load("maps/hotel")
    assert (m.width, m.height) == (800, 300)
    assert Path(m.source) == REPO / "maps" / "hotel"
