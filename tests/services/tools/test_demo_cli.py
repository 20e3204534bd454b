"""raspectloc demo: --duration cuts the tour; the run folder is absolute and under the folder
the demo starts in (the full run from a wheel: tests/test_packaging.py)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml

from raspectloc_common.errors import ConfigError
from services.tools import demo_cli
from services.tools.demo_cli import cut_waypoints

TOUR = [[1.5, 7.5], [30.0, 7.5], [30.0, 5.0]]


def test_cut_waypoints_keeps_the_first_metres() -> None:
    assert cut_waypoints(TOUR, 5.0) == [[1.5, 7.5], [6.5, 7.5]]
    assert cut_waypoints(TOUR, 28.5) == [[1.5, 7.5], [30.0, 7.5]]
    assert cut_waypoints(TOUR, 29.5) == [[1.5, 7.5], [30.0, 7.5], [30.0, 6.5]]
    assert cut_waypoints(TOUR, 100.0) == TOUR
    assert TOUR == [[1.5, 7.5], [30.0, 7.5], [30.0, 5.0]]  # input untouched


def test_deployment_copy_is_absolute_and_cut(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    out = Path("runs/demo").resolve()
    path = demo_cli._deployment_copy(out, speed=3.0, seed=4, duration=10.0)
    assert path == tmp_path / "runs" / "demo" / "deployment.yaml"
    data = yaml.safe_load(path.read_text())
    assert data["workdir"] == str(tmp_path) and data["scenario"]["seed"] == 4
    route = data["scenario"]["route"]
    (x0, y0), (x1, y1) = route["waypoints"]
    assert math.isclose(math.hypot(x1 - x0, y1 - y0), 10.0 * route["speed_m_s"])
    assert data["services"]["odometry"]["config"]["sim"]["speed"] == 3.0


@pytest.mark.parametrize("duration", [0.0, -1.0, math.inf, math.nan])
def test_duration_must_be_positive(tmp_path: Path, duration: float) -> None:
    with pytest.raises(ConfigError, match="--duration: must be a positive number"):
        demo_cli._deployment_copy(tmp_path, None, None, duration)
