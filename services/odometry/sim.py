"""The ``sim`` odometry source: drive a route, publish noisy odometry, the truth and the clock.

It builds the same ``Scenario`` as the offline path (map, route, preset, seed) and plays it
out in simulation time. The clock ticks at every odometry stamp and at every scan's last
reading stamp (so the probe sim can release a scan exactly when it is complete) and at the end
of the route. Before the tick for time T it publishes the truth samples up to T and the
odometry samples up to T plus the next one (the offline path feeds the filter the same way:
odometry up to a scan's end plus one sample), so odometry always reaches the localiser before
a scan that needs it.

Lidar: when the preset's lidar is enabled, the scenario's lidar scan i (stamp ``lidar_stamps[i]``,
cast in the world from the true pose) is published as a ``LidarScan`` on ``lidar/scan`` before
the first tick T >= its stamp, like the truth: ticks are not added for the lidar, so a scan goes
out at most one odometry period after its stamp (several at one tick if the lidar is faster
than the odometry). Header: stamp = the scan's acquisition time, frame = the lidar's frame;
mount = the preset's lidar mount, sensor_id ``"sim-lidar"``, range limits from the preset.

Pacing: tick T is published at wall time ``start + (T - T0) / speed``. In lock-step mode the
clock moreover only advances past scan i's last stamp once the localiser's Diagnostics on
``loc/diagnostics`` report ``scans_processed >= i`` (service_contract.md); while it waits it
republishes the current clock every ``_REPUBLISH_S`` so a late subscriber catches up, and the
pacing restarts from the wait's end. At the end of the route (lock-step: once all S scans are
reported processed) it holds ``end_hold_s`` and returns, so the service exits 0. Every wait
is sliced (``wait_ticking``) so the service's loop watchdog is ticked at least every
``TICK_EVERY_S``: a long pause is not taken for a stuck loop.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from raspectloc_common import keys
from raspectloc_common.bus import Bus
from raspectloc_common.errors import DriverError
from raspectloc_common.messages import (
    Clock,
    Diagnostics,
    Header,
    LidarScan,
    Odometry,
    Pose2D,
    Truth,
)
from raspectloc_common.sim.spec import ScenarioSpec

log = logging.getLogger(__name__)

__all__ = ["LIDAR_SENSOR_ID", "Progress", "SimPlan", "SimSource", "SimSourceParams", "plan", "to_ns"]

_REPUBLISH_S = 0.5
LIDAR_SENSOR_ID = "sim-lidar"
"""``sensor_id`` of the simulated lidar's scans."""
PROCESSED_COUNTER = "scans_processed"
TICK_EVERY_S = 0.5
"""Longest wait between two ticks of the service's loop watchdog [s] (well under its stall_s)."""


def no_tick() -> None:
    """The default ``watchdog_tick`` of a source's run: no watchdog."""


def wait_ticking(stop: threading.Event, seconds: float, watchdog_tick: Callable[[], None]) -> bool:
    """``stop.wait(seconds)`` in slices of at most ``TICK_EVERY_S``, calling ``watchdog_tick`` before
    each (a long pause is not a stuck loop); True if ``stop`` was set."""
    end = time.monotonic() + max(0.0, seconds)
    while True:
        watchdog_tick()
        left = end - time.monotonic()
        if left <= 0:
            return stop.is_set()
        if stop.wait(min(left, TICK_EVERY_S)):
            return True


def to_ns(seconds: Any) -> np.ndarray:
    """Stamps [s] -> int64 [ns] by rounding to nearest (the bus's time unit)."""
    return np.rint(np.asarray(seconds, dtype=np.float64) * 1e9).astype(np.int64)


@dataclass(frozen=True)
class SimSourceParams(ScenarioSpec):
    """The ``sim`` source: the scenario (``ScenarioSpec``: map, route, preset, seed, with_ranges,
    the same values as the probe sim's; with_ranges does not change the odometry), pacing,
    lock-step."""

    speed: float = 1.0
    """Simulation time per wall time (4.0 = four times real time)."""
    lockstep: bool = False
    """Hold the clock after each scan until the localiser reports it processed."""
    lockstep_timeout_s: float = 60.0
    """In lock-step, fail (exit 1) after this long without progress [s]."""
    lockstep_service: str = ""
    """Only count Diagnostics from this service name (empty = any on loc/diagnostics)."""
    start_delay_s: float = 0.0
    """Wall time between ready and the first tick [s] (lets subscribers connect)."""
    wait_for: tuple[str, ...] = ()
    """Services whose health tokens must be up before the first tick."""
    wait_for_timeout_s: float = 30.0
    """How long to wait for each of ``wait_for`` [s]."""
    end_hold_s: float = 0.5
    """Wall time to stay up after the final clock [s] (the last messages drain)."""
    time_base: str = "sim"
    """"sim": stamps in simulation time (from the route's start); "wall": shifted to host time
    (Unix ns) at the first tick, for probes that stamp in host time (the serial driver).
    "wall" needs speed 1 and no lock-step."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("speed", "lockstep_timeout_s", "wait_for_timeout_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        for name in ("start_delay_s", "end_hold_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        for i, service in enumerate(self.wait_for):
            keys.validate_chunk(service, f"wait_for[{i}]")
        if self.time_base not in ("sim", "wall"):
            raise ValueError(f"time_base: {self.time_base!r} is not 'sim' or 'wall'")
        if self.time_base == "wall" and (self.speed != 1.0 or self.lockstep):
            raise ValueError(
                "time_base 'wall' needs speed 1.0 and lockstep false (host time runs at 1)"
            )


@dataclass(frozen=True, eq=False)
class SimPlan:
    """What to publish at each clock tick k (all stamps int64 [ns]).

    ticks (K,); odom_upto (K,): odometry samples [0, odom_upto[k]) are out before tick k;
    truth_upto (K,) likewise; need_processed (K,): lock-step requires scans_processed >= this
    before tick k (-1 = nothing); odom_ns (N,), truth_ns (M,), scan_end_ns (S,);
    lidar_upto (K,): lidar scans [0, lidar_upto[k]) are out before tick k; lidar_ns (L,).
    """

    ticks: np.ndarray
    odom_upto: np.ndarray
    truth_upto: np.ndarray
    need_processed: np.ndarray
    odom_ns: np.ndarray
    truth_ns: np.ndarray
    scan_end_ns: np.ndarray
    lidar_upto: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    lidar_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))


def plan(odom_stamps: Any, truth_stamps: Any, scan_ends: Any, lidar_stamps: Any = ()) -> SimPlan:
    """The tick plan for odometry (N,), truth (M,), scan-end (S,) and lidar (L,) stamps [s]."""
    odom_ns, truth_ns, end_ns = to_ns(odom_stamps), to_ns(truth_stamps), to_ns(scan_ends)
    lidar_ns = to_ns(lidar_stamps).reshape(-1)
    t0, t1 = truth_ns[0], truth_ns[-1]
    ticks = np.unique(np.concatenate([odom_ns, end_ns, truth_ns[-1:]]))
    ticks = ticks[(ticks >= t0) & (ticks <= t1)]
    odom_upto = np.minimum(np.searchsorted(odom_ns, ticks, side="right") + 1, odom_ns.size)
    truth_upto = np.searchsorted(truth_ns, ticks, side="right")
    need = np.searchsorted(end_ns, ticks, side="left") - 1
    lidar_upto = np.searchsorted(lidar_ns, ticks, side="right")
    return SimPlan(
        ticks, odom_upto, truth_upto, need, odom_ns, truth_ns, end_ns, lidar_upto, lidar_ns
    )


class Progress:
    """The localiser's ``scans_processed`` as reported in Diagnostics (thread safe, monotone)."""

    def __init__(self, service: str = "") -> None:
        self._service = service
        self._cond = threading.Condition()
        self.processed = 0
        self.changed_at = time.monotonic()

    def on_diagnostics(self, msg: Diagnostics) -> None:
        if self._service and msg.service != self._service:
            return
        value = msg.counters.get(PROCESSED_COUNTER)
        if value is None or not math.isfinite(value):
            return
        with self._cond:
            if int(value) > self.processed:
                self.processed = int(value)
                self.changed_at = time.monotonic()
                self._cond.notify_all()

    def wait(self, count: int, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for ``processed >= count``; True if reached."""
        with self._cond:
            return self._cond.wait_for(lambda: self.processed >= count, timeout_s)


class SimSource:
    """Plays a simulated scenario out on the bus (see the module docstring)."""

    def __init__(self, params: SimSourceParams) -> None:
        self.scenario = params.build()
        self.params = params
        sc = self.scenario
        self.plan = plan(
            sc.odometry.stamps, sc.truth.stamps, sc.schedule.stamps.max(axis=1), sc.lidar_stamps
        )
        self.progress = Progress(params.lockstep_service)
        self._clock_seq = 0
        self._offset_ns = 0  # added to every published stamp (time_base "wall")

    def declare(self, bus: Bus) -> None:
        if self.params.lockstep:
            bus.subscribe(keys.LOC_DIAGNOSTICS, Diagnostics, self.progress.on_diagnostics)

    def run(
        self,
        bus: Bus,
        stop: threading.Event,
        block: bool,
        watchdog_tick: Callable[[], None] = no_tick,
    ) -> None:
        prm, p = self.params, self.plan
        if wait_ticking(stop, prm.start_delay_s, watchdog_tick):
            return
        for service in prm.wait_for:
            self._wait_for(bus, service, watchdog_tick)
        log.info("driving %d ticks, %d scans, %.1f s of sim time at speed %g%s",
                 p.ticks.size, p.scan_end_ns.size, (p.ticks[-1] - p.ticks[0]) * 1e-9,
                 prm.speed, " (lock-step)" if prm.lockstep else "")  # fmt: skip
        anchor = (time.monotonic(), int(p.ticks[0]))
        if prm.time_base == "wall":
            self._offset_ns = time.time_ns() - int(p.ticks[0])
        sent_odom = sent_truth = sent_lidar = 0
        for k, tick_ns in enumerate(p.ticks.tolist()):
            if prm.lockstep and p.need_processed[k] > self.progress.processed:
                if not self._hold(bus, int(p.need_processed[k]), stop, block, watchdog_tick):
                    return
                anchor = (time.monotonic(), tick_ns)
            due = anchor[0] + (tick_ns - anchor[1]) * 1e-9 / prm.speed
            if wait_ticking(stop, due - time.monotonic(), watchdog_tick):
                return
            sent_truth = self._truth(bus, sent_truth, int(p.truth_upto[k]), block)
            sent_odom = self._odometry(bus, sent_odom, int(p.odom_upto[k]), block)
            if p.lidar_ns.size:
                sent_lidar = self._lidar(bus, sent_lidar, int(p.lidar_upto[k]), block)
            self._clock(bus, tick_ns, block)
        log.info("route finished at sim time %.3f s", p.ticks[-1] * 1e-9)
        if prm.lockstep and not self._hold(
            bus, int(p.scan_end_ns.size), stop, block, watchdog_tick
        ):
            return
        wait_ticking(stop, prm.end_hold_s, watchdog_tick)

    def _wait_for(self, bus: Bus, service: str, watchdog_tick: Callable[[], None]) -> None:
        """Wait for ``service``'s health token (ticking); DriverError after the timeout."""
        timeout = self.params.wait_for_timeout_s
        end = time.monotonic() + timeout
        while True:
            watchdog_tick()
            left = end - time.monotonic()
            if left <= 0:
                raise DriverError(f"wait_for: {service!r} not alive after {timeout} s")
            if bus.wait_alive(service, min(left, TICK_EVERY_S)):
                return

    def _hold(
        self,
        bus: Bus,
        count: int,
        stop: threading.Event,
        block: bool,
        watchdog_tick: Callable[[], None],
    ) -> bool:
        """Wait for scans_processed >= count (ticking); False if stopped. DriverError on
        timeout."""
        prm = self.params
        now_tick = int(self.plan.ticks[max(0, self._clock_seq - 1)])
        while not self.progress.wait(count, _REPUBLISH_S):
            watchdog_tick()
            if stop.is_set():
                return False
            idle = time.monotonic() - self.progress.changed_at
            if idle > prm.lockstep_timeout_s:
                raise DriverError(
                    f"lock-step: waited {idle:.0f} s for {PROCESSED_COUNTER} >= {count} on "
                    f"{bus.key(keys.LOC_DIAGNOSTICS)} (last {self.progress.processed}); is the "
                    "localiser running in lock-step?"
                )
            if self._clock_seq:
                self._clock(bus, now_tick, block, repeat=True)
        return not stop.is_set()

    def _truth(self, bus: Bus, lo: int, hi: int, block: bool) -> int:
        poses, stamps = self.scenario.truth.poses, self.plan.truth_ns
        for j in range(lo, hi):
            header = Header(seq=j, stamp_ns=int(stamps[j]) + self._offset_ns, frame="map")
            bus.publish(keys.SIM_TRUTH, Truth(header=header, pose=Pose2D(*poses[j])), block=block)
        return max(lo, hi)

    def _odometry(self, bus: Bus, lo: int, hi: int, block: bool) -> int:
        poses, stamps = self.scenario.odometry.poses, self.plan.odom_ns
        for j in range(lo, hi):
            header = Header(seq=j, stamp_ns=int(stamps[j]) + self._offset_ns, frame="odom")
            bus.publish(keys.ODOM, Odometry(header=header, pose=Pose2D(*poses[j])), block=block)
        return max(lo, hi)

    def _lidar(self, bus: Bus, lo: int, hi: int, block: bool) -> int:
        """Synthesise and publish lidar scans [lo, hi); the next index to send."""
        prm = self.scenario.preset.lidar
        mount = Pose2D(*prm.mount)
        for i in range(lo, hi):
            scan = self.scenario.lidar_scan(i)
            header = Header(
                seq=i, stamp_ns=int(self.plan.lidar_ns[i]) + self._offset_ns, frame=prm.frame
            )
            msg = LidarScan(
                header=header, angles=scan.angles, ranges=scan.ranges, range_min=prm.range_min_m,
                range_max=prm.max_range_m, mount=mount, sensor_id=LIDAR_SENSOR_ID,
            )  # fmt: skip
            bus.publish(keys.LIDAR_SCAN, msg, block=block)
        return max(lo, hi)

    def _clock(self, bus: Bus, tick: int, block: bool, repeat: bool = False) -> None:
        seq = self._clock_seq - 1 if repeat else self._clock_seq
        tick += self._offset_ns
        header = Header(seq=seq, stamp_ns=tick, frame="")
        bus.publish(keys.SIM_CLOCK, Clock(header=header, sim_time_ns=tick), block=block)
        if not repeat:
            self._clock_seq += 1
