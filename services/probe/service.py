"""The probe service: a driver from ``drivers.DRIVERS`` behind Zenoh (see the package doc)."""

from __future__ import annotations

import hmac
import logging
import math
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

from raspectloc_common import keys
from raspectloc_common.bus import Bus, BusConfig, LoopWatchdog, RouterWatch, open_session
from raspectloc_common.errors import DriverError
from raspectloc_common.messages import (
    ERR_BAD_REQUEST,
    ERR_REFUSED,
    ERR_UNAVAILABLE,
    Clock,
    ErrorReply,
    Header,
    Message,
    ProbeConfigReply,
    ProbeConfigRequest,
)
from services._service_cli import parse_backend_section
from services.probe.drivers import DRIVERS, DriverContext, ProbeDriver, ScanChunk, SimClock

log = logging.getLogger(__name__)

_LINK_CHECK_S = 0.5  # how often the loop checks that the session still has its router

_POLL_S = 0.1  # longest wait before the loop looks at the stop flag again


@dataclass(frozen=True)
class ProbeServiceParams:
    """The ``probe:`` section (besides the driver's own sub-section, named after it)."""

    driver: str = "sim"
    """Driver name, one of drivers.DRIVERS."""
    publish: Literal["per_rotation", "per_reading"] = "per_rotation"
    """One ProbeScan per scan (rotation or sweep), or one per reading."""
    block: bool = True
    """Wait when the network is congested instead of dropping a scan (lock-step needs it)."""
    watchdog_stall_s: float = 5.0
    """The health token is withdrawn (the supervisor restarts the probe as hung) when the loop
    is stuck this long [s]; it passes at least every 0.1 s plus one publish when healthy."""
    router_silence_s: float = 3.0
    """The laser goes off when the session's router has not answered for this long [s]: a
    router that goes silent without closing its link (its host frozen, a radio out of range)
    counts as lost after this, not after the lease it announced (Zenoh's default 10 s). The
    loop asks every 0.5 s, so at least 1 s."""
    laser_arm_token_file: str | None = None
    """A file holding the secret a ProbeConfigRequest must carry (``arm_token``) to switch the
    laser on over ``srv/probe/config``; None: the laser cannot be armed over the network. Keep
    it readable by the probe's user only."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.watchdog_stall_s) and self.watchdog_stall_s > 0):
            raise ValueError(
                f"watchdog_stall_s: must be finite and > 0, got {self.watchdog_stall_s}"
            )
        if not (math.isfinite(self.router_silence_s) and self.router_silence_s >= 1.0):
            raise ValueError(f"router_silence_s: must be finite and >= 1 s (the router is "
                             f"asked every {_LINK_CHECK_S} s), got {self.router_silence_s}")
        if self.driver not in DRIVERS:
            raise ValueError(f"driver: {self.driver!r} is not one of {', '.join(DRIVERS)}")
        if self.publish not in ("per_rotation", "per_reading"):
            raise ValueError(f"publish: {self.publish!r} is not 'per_rotation' or 'per_reading'")


def parse_section(section: Mapping[str, Any] | None, where: str) -> tuple[ProbeServiceParams, Any]:
    """The service params and the chosen driver's params from the ``probe:`` mapping."""
    return parse_backend_section(section, where, ProbeServiceParams, DRIVERS, "driver")


def numbered(chunk: ScanChunk, per_reading: bool) -> Message:
    """The chunk's ProbeScan with its sequence number.

    per scan: seq = scan index; per reading: seq = scan index * R + reading index.
    """
    seq = chunk.scan_index
    if per_reading:
        seq = chunk.scan_index * chunk.readings_per_scan + chunk.first_reading
    header = chunk.scan.header
    return replace(chunk.scan, header=Header(seq=seq, stamp_ns=header.stamp_ns, frame=header.frame))


def config_handler(driver: ProbeDriver, arm_token: str | None = None):
    """The srv/probe/config handler: apply a ProbeConfigRequest, reply the settings.

    ``arm_laser`` is honoured only when ``arm_token`` is set, the request carries the same
    token, and the driver can arm its laser (the serial driver; its head refuses while the
    interlock is open). Settings are applied before the laser is switched on, and a refused
    arm leaves it off."""

    def handle(request: ProbeConfigRequest) -> Message:
        if request.arm_laser:
            refusal = arm_refusal(driver, arm_token, request.arm_token)
            if refusal is not None:
                log.warning("laser arm request refused: %s", refusal)
                return ErrorReply(code=ERR_REFUSED, message=refusal)
        try:
            settings = driver.configure(request.integration_time_s, request.laser_power_mw)
        except ValueError as err:
            return ErrorReply(code=ERR_BAD_REQUEST, message=str(err))
        except DriverError as err:  # the instrument timed out or went away
            return ErrorReply(code=ERR_UNAVAILABLE, message=str(err))
        if request.arm_laser:
            try:
                driver.arm_laser()  # type: ignore[attr-defined]  (arm_refusal checked it)
            except DriverError as err:  # interlock open, not connected, no emission
                log.warning("laser arm request refused by %s: %s", driver.probe_id, err)
                return ErrorReply(code=ERR_REFUSED, message=f"laser not armed: {err}")
        laser_on = getattr(driver, "laser_emitting", None)
        interlock = getattr(driver, "interlock", None)
        return ProbeConfigReply(
            probe_id=driver.probe_id,
            integration_time_s=settings.integration_time_s,
            laser_power_mw=settings.laser_power_mw,
            laser_on=None if laser_on is None else bool(laser_on),
            interlock_closed=None if interlock is None else bool(interlock),
        )

    return handle


def arm_refusal(driver: ProbeDriver, expected: str | None, given: str) -> str | None:
    """Why an arm request must be refused, or None when it may go to the driver."""
    if not expected:
        return (f"{driver.probe_id}: the laser cannot be armed over the network "
                "(probe.laser_arm_token_file is not set)")  # fmt: skip
    if not hmac.compare_digest(given.encode(), expected.encode()):
        return f"{driver.probe_id}: not authorised to arm the laser (wrong arm_token)"
    if not callable(getattr(driver, "arm_laser", None)):
        return f"{driver.probe_id}: this driver has no laser to arm on request"
    return None


def read_arm_token(path: str | None) -> str | None:
    """The arm token from ``path`` (stripped; None for no path). DriverError naming the file
    when it cannot be read or is empty: a probe told to accept arm requests must not start
    without its secret."""
    if path is None:
        return None
    try:
        token = Path(path).read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError) as err:
        raise DriverError(f"probe.laser_arm_token_file {path}: cannot read it ({err})") from err
    if not token:
        raise DriverError(f"probe.laser_arm_token_file {path}: the file is empty")
    return token


def main(
    params: ProbeServiceParams,
    driver_params: Any,
    bus_config: BusConfig,
    name: str,
    stop: threading.Event,
) -> int:
    """Run the probe service until ``stop`` is set; returns the exit status (0)."""
    spec = DRIVERS[params.driver]
    arm_token = read_arm_token(params.laser_arm_token_file)
    clock = SimClock()
    per_reading = params.publish == "per_reading"
    driver = spec.build(driver_params, DriverContext(clock, per_reading))
    try:
        if stop.is_set():
            return 0
        with open_session(bus_config) as bus:
            handles = _declare(bus, spec.uses_sim_clock, clock, driver, name, arm_token)
            try:
                _loop(bus, driver, params, stop, _Health(bus, name, params.watchdog_stall_s))
            finally:
                # The subscription and queryable counters (rejected payloads and requests)
                # are this service's only diagnostics: one line a test or a person can read.
                log.info("stopped; counters %s", {k: h.counters() for k, h in handles.items()})
    finally:
        clock.close()
        driver.close()
    return 0


def _declare(
    bus: Bus, uses_clock: bool, clock: SimClock, driver: ProbeDriver, name: str,
    arm_token: str | None = None,
) -> dict[str, Any]:
    handles: dict[str, Any] = {}
    if uses_clock:
        handles[keys.SIM_CLOCK] = bus.subscribe(
            keys.SIM_CLOCK, Clock, lambda msg: clock.advance(msg.sim_time_ns)
        )
    handles[keys.SRV_PROBE_CONFIG] = bus.queryable(
        keys.SRV_PROBE_CONFIG, ProbeConfigRequest, config_handler(driver, arm_token)
    )
    log.info("ready: %s publishing on %s", driver.probe_id, bus.key(keys.PROBE_SCAN))
    return handles


def _watch_link(watch: RouterWatch, driver: ProbeDriver, was_linked: bool) -> bool:
    """The laser goes off when the session loses its router or the router stops answering
    (nobody can see or stop what the probe does); it stays off when the link returns, until
    armed again."""
    linked = watch.linked()
    if was_linked and not linked:
        silent = watch.silent_s > watch.silence_s
        log.warning("%s: laser off until armed again",
                    f"the router has not answered for {watch.silent_s:.1f} s" if silent
                    else "the bus session lost its router")  # fmt: skip
        disarm = getattr(driver, "disarm_laser", None)
        if callable(disarm):
            try:
                disarm()
            except DriverError as err:
                log.error("laser off after the lost session: %s", err)
    elif linked and not was_linked:
        log.info("bus session linked again (the laser stays off until armed)")
    return linked


class _Health:
    """The service's health token, declared while the instrument is up and withdrawn while it
    is down (unplugged, stalled), so the supervisor and the localiser see the outage; also
    withdrawn while the loop that calls ``update`` is stuck (a ``LoopWatchdog``)."""

    def __init__(self, bus: Bus, name: str, stall_s: float) -> None:
        self._bus, self._name, self._stall_s = bus, name, stall_s
        self._token: LoopWatchdog | None = None

    def update(self, up: bool) -> None:
        """Call on every pass of the loop: ``up`` = the instrument is up."""
        if up and self._token is None:
            self._token = self._bus.loop_watchdog(self._name, self._stall_s)
            log.info("instrument up: health token %s declared", self._name)
        elif not up and self._token is not None:
            self._token.close()
            self._token = None
            log.warning("instrument down: health token %s withdrawn until it is back", self._name)
        if self._token is not None:
            self._token.tick()


def _loop(
    bus: Bus,
    driver: ProbeDriver,
    params: ProbeServiceParams,
    stop: threading.Event,
    health: _Health,
) -> None:
    per_reading = params.publish == "per_reading"
    said_done = False
    published = 0
    next_link_check, linked = 0.0, True
    router = bus.router_watch(params.router_silence_s)
    while not stop.is_set():
        health.update(driver.up)
        if time.monotonic() >= next_link_check:
            next_link_check = time.monotonic() + _LINK_CHECK_S
            linked = _watch_link(router, driver, linked)
        chunk = driver.read(_POLL_S)
        if chunk is None:
            if driver.finished and not said_done:
                log.info("route finished after %d messages; idle until stopped", published)
                said_done = True
            if driver.finished:
                stop.wait(_POLL_S)
            continue
        bus.publish(keys.PROBE_SCAN, numbered(chunk, per_reading), block=params.block)
        published += 1
