"""deploy/sim.yaml adapted to run on this machine, for the demo, benchmarks and tests.

One place for the adjustments every local run needs: an absolute working folder (default: the
current one), a free loopback port for the router, its own key root (so runs side by side do
not hear each other), and optionally no viewer, another speed or seed. The file is the
package's copy (``raspectloc_common.embedded``), so this works from an installed wheel too.
"""

from __future__ import annotations

import socket
from pathlib import Path
from typing import Any

import yaml

from raspectloc_common import embedded

REPO = Path(__file__).resolve().parents[2]
"""The checkout's root, for tests and benchmarks (meaningless in an installed package)."""
SIM_DEPLOYMENT = embedded.root() / embedded.DEPLOY / "sim.yaml"


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def local_sim_deployment(
    robot: str,
    *,
    viewer: bool = True,
    speed: float | None = None,
    seed: int | None = None,
    workdir: Path | None = None,
) -> tuple[dict[str, Any], str]:
    """(deployment mapping, router endpoint) of deploy/sim.yaml adjusted to run here.

    ``workdir`` (default: the current folder) is written as an absolute path, so the file
    means the same wherever it is written and whoever reads it.
    """
    data = yaml.safe_load(SIM_DEPLOYMENT.read_text())
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    data["workdir"] = str((workdir or Path.cwd()).resolve())
    data["robot"] = robot
    data["router"]["listen"] = [endpoint]
    services = data["services"]
    if not viewer:
        services.pop("viewer")
        for spec in services.values():
            if "after" in spec:
                spec["after"] = [a for a in spec["after"] if a != "viewer"]
    if speed is not None:
        services["odometry"]["config"]["sim"]["speed"] = speed
    if seed is not None:
        data["scenario"]["seed"] = seed
    return data, endpoint


def write_deployment(data: dict[str, Any], path: Path, header: str = "") -> Path:
    """Write a deployment mapping as YAML (``header`` as a leading comment)."""
    path.write_text((f"# {header}\n" if header else "") + yaml.safe_dump(data, sort_keys=False))
    return path
