"""The odometry service: a source from ``sources.SOURCES`` behind Zenoh (see the package doc)."""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from raspectloc_common import keys
from raspectloc_common.bus import BusConfig, open_session
from services._service_cli import parse_backend_section
from services.odometry.sources import SOURCES

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class OdometryServiceParams:
    """The ``odometry:`` section (besides the source's own sub-section, named after it)."""

    source: str = "sim"
    """Source name, one of sources.SOURCES."""
    block: bool = True
    """Wait when the network is congested instead of dropping a message (lock-step needs it)."""
    watchdog_stall_s: float = 5.0
    """The health token is withdrawn (the supervisor restarts the service as hung) when the
    source's loop is stuck this long [s]; sources tick at least every 0.5 s, waits included."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.watchdog_stall_s) and self.watchdog_stall_s > 0):
            raise ValueError(
                f"watchdog_stall_s: must be finite and > 0, got {self.watchdog_stall_s}"
            )
        if self.source not in SOURCES:
            raise ValueError(f"source: {self.source!r} is not one of {', '.join(SOURCES)}")


def parse_section(
    section: Mapping[str, Any] | None, where: str
) -> tuple[OdometryServiceParams, Any]:
    """The service params and the chosen source's params from the ``odometry:`` mapping."""
    return parse_backend_section(section, where, OdometryServiceParams, SOURCES, "source")


def main(
    params: OdometryServiceParams,
    source_params: Any,
    bus_config: BusConfig,
    name: str,
    stop: threading.Event,
) -> int:
    """Run the source until it ends or ``stop`` is set; returns the exit status (0)."""
    source = SOURCES[params.source].build(source_params)
    if stop.is_set():
        return 0
    with open_session(bus_config) as bus:
        source.declare(bus)
        watchdog = bus.loop_watchdog(name, params.watchdog_stall_s)
        log.info("ready: source %s publishing on %s", params.source, bus.key(keys.ODOM))
        source.run(bus, stop, params.block, watchdog.tick)
    log.info("stopped" if stop.is_set() else "finished")
    return 0
