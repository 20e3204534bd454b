"""The ``sim`` probe driver: the simulated probe of ``raspectloc_common.sim``.

DESIGN.md "Simulated probe physics". It builds the same ``Scenario`` as the offline path from
the same map, route, preset and seed, and releases scan i (or reading j of it) once the
simulation clock (fed from ``sim/clock`` through a ``SimClock``) reaches its last reading's
(reading j's) stamp. With the default settings its readings are exactly ``Scenario.scan(i)``.

The heavy simulation modules are imported inside the driver's constructor, so importing this
module costs only numpy and the message types.
"""

from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from raspectloc_common.messages import Header, ProbeScan, integer_counts
from raspectloc_common.sim.spec import ScenarioSpec
from services.probe.driver_api import DriverContext, ProbeSettings, ScanChunk, to_ns

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SimProbeParams(ScenarioSpec):
    """The ``sim`` driver: the scenario (``ScenarioSpec``: map, route, preset, seed, with_ranges,
    the same values as the odometry sim's) and the limits of srv/probe/config."""

    max_integration_time_s: float = 10.0
    """Longest integration time srv/probe/config accepts [s]."""
    max_laser_power_mw: float = 500.0
    """Highest laser power srv/probe/config accepts [mW]."""
    probe_id: str = ""
    """Name in every scan; empty = 'sim:<preset name>'."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("max_integration_time_s", "max_laser_power_mw"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")


class SimProbeDriver:
    """The simulated probe (see the module docstring). Build it from ``SimProbeParams``."""

    def __init__(self, params: SimProbeParams, context: DriverContext) -> None:
        # params.build() imports the simulation (map and ray-casting code) only now: a real
        # probe's install does not need it (scipy is used by them only when present).
        self._base = params.build()
        preset = self._base.preset
        self._scenario = self._base
        self.params = params
        self.probe_id = params.probe_id or f"sim:{preset.name}"
        self._counts_fit_float32 = preset.probe.full_scale_counts <= 2**24
        self._clock = context.clock
        self._per_reading = context.per_reading
        self._stamps_ns = to_ns(self._base.schedule.stamps)
        self._settings = ProbeSettings(
            preset.probe.integration_time_s, preset.probe.laser_power_w * 1e3
        )
        self._lock = threading.Lock()
        self._next = (0, 0)  # (scan, reading) to release next
        self._current: tuple[int, Any, ProbeSettings] | None = None
        self._closed = False

    @property
    def scenario(self) -> Any:
        """The Scenario built with the preset's own settings (what the offline path uses)."""
        return self._base

    @property
    def scan_end_ns(self) -> np.ndarray:
        """(S,) int64 [ns]: each scan's last reading stamp, when it is released."""
        return self._stamps_ns.max(axis=1)

    @property
    def finished(self) -> bool:
        return self._next[0] >= self._stamps_ns.shape[0]

    @property
    def up(self) -> bool:
        return True  # a simulation never goes away

    def settings(self) -> ProbeSettings:
        with self._lock:
            return self._settings

    def configure(
        self, integration_time_s: float | None = None, laser_power_mw: float | None = None
    ) -> ProbeSettings:
        prm = self.params
        if integration_time_s is not None and not (
            math.isfinite(integration_time_s)
            and 0 < integration_time_s <= prm.max_integration_time_s
        ):
            raise ValueError(
                f"integration_time_s: {integration_time_s!r} s is outside "
                f"(0, {prm.max_integration_time_s}] s"
            )
        if laser_power_mw is not None and not (
            math.isfinite(laser_power_mw) and 0 <= laser_power_mw <= prm.max_laser_power_mw
        ):
            raise ValueError(
                f"laser_power_mw: {laser_power_mw!r} mW is outside [0, {prm.max_laser_power_mw}] "
                "mW (0 = laser off)"
            )
        with self._lock:
            old = self._settings
            new = ProbeSettings(
                old.integration_time_s if integration_time_s is None else float(integration_time_s),
                old.laser_power_mw if laser_power_mw is None else float(laser_power_mw),
            )
            if new != old:
                self._settings = new
                self._scenario = self._scenario_for(new)
                log.info("settings: integration %.4g s, laser %.4g mW (from the next scan)",
                         new.integration_time_s, new.laser_power_mw)  # fmt: skip
            return new

    def _scenario_for(self, settings: ProbeSettings) -> Any:
        """The base scenario with the probe physics at ``settings`` (same streams)."""
        base = self._base
        probe = base.preset.probe
        if settings.laser_power_mw > 0:
            probe = replace(probe, laser_power_w=settings.laser_power_mw * 1e-3)
        elif self._scenario is not None:  # laser off: keep the last power; spectra are dropped
            probe = replace(probe, laser_power_w=self._scenario.preset.probe.laser_power_w)
        probe = replace(probe, integration_time_s=settings.integration_time_s)
        return base.with_probe(probe)

    def read(self, timeout_s: float) -> ScanChunk | None:
        if self._closed or self.finished:
            return None
        i, j = self._next
        r = self._stamps_ns.shape[1]
        last = j if self._per_reading else r - 1
        if not self._clock.wait_until(int(self._stamps_ns[i, last]), timeout_s):
            return None
        readings, settings = self._readings(i)
        chunk = ScanChunk(i, j, r, self._message(i, readings, settings, j, last + 1))
        self._next = (i, last + 1) if last + 1 < r else (i + 1, 0)
        return chunk

    def _readings(self, i: int) -> tuple[Any, ProbeSettings]:
        """Scan i's readings (synthesised once, with the settings current at its first read)."""
        if self._current is None or self._current[0] != i:
            with self._lock:
                scenario, settings = self._scenario, self._settings
            self._current = (i, scenario.scan(i), settings)
        return self._current[1], self._current[2]

    def _message(
        self, i: int, readings: Any, settings: ProbeSettings, lo: int, hi: int
    ) -> ProbeScan:
        has = readings.has_spectrum[lo:hi]
        if settings.laser_power_mw <= 0:
            has = np.zeros_like(has)
        spectra = np.where(has[:, None], readings.spectra[lo:hi], 0.0)  # message: zeros, not NaN
        if self._counts_fit_float32:
            # ADC counts are whole numbers up to full scale: float32 holds them exactly and
            # halves the payload (and the recordings; benchmarks/reports/2026-12-14-replay.md);
            # up to 65535 they go as uint16, a third smaller again once compressed
            # (benchmarks/reports/2026-12-17-recording-size.md).
            spectra = integer_counts(spectra.astype(np.float32))
        # The probe's own clock (the preset's clock offset and drift), not the release times.
        stamps = to_ns(readings.stamps[lo:hi])
        # A saturated reading is flagged, as an instrument's driver does (None: none this scan).
        saturated = None if readings.saturated is None else readings.saturated[lo:hi] & has
        valid = None if saturated is None or not saturated.any() else ~saturated
        return ProbeScan(
            header=Header(seq=0, stamp_ns=int(stamps[-1]), frame="robot"),
            stamps_ns=stamps,
            bearings=readings.bearings[lo:hi],
            ranges=readings.ranges[lo:hi],
            spectra=spectra,
            has_spectrum=has,
            axis=readings.axis,
            integration_time_s=settings.integration_time_s,
            laser_power_mw=settings.laser_power_mw,
            probe_id=self.probe_id,
            valid=valid,
        )

    def close(self) -> None:
        self._closed = True
