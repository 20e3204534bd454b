"""The USB spectrometer probe drivers (``wasatch``, ``seabreeze``) behind the ProbeDriver API.

One driver for every USB spectrometer: a backend (``spectrometer.Spectrometer``: the vendor
library, one device), a laser (``laser.LaserControl``: the instrument's own or a separate one)
and a pointing backend (``pointing``: fixed probes or a rotation stage). Only the backend differs
between ``wasatch`` and ``seabreeze``.

Threads. One acquisition thread owns the device, the laser and the stage: it connects, takes
readings (point, integrate, read), refreshes dark frames and applies the requests of other
threads (``configure``, ``arm_laser``) between readings. No other thread calls the vendor code
(neither library locks). A device call that takes longer than the integration time plus
``call_margin_s`` is hung: ``up`` turns False at once, so the service withdraws its health token
and the supervisor restarts the process (the only way out of a USB call that never returns;
the Wasatch laser watchdog, armed at connect, switches the laser off by itself when nobody
feeds it); the hung call is counted in ``hung_calls``.

Spectra. The Raman shift of each pixel is the instrument's own (Wasatch EEPROM) or computed from
its wavelength calibration and the configured laser wavelength (``laser_nm``:
1e7/laser - 1e7/wavelength); pixels are ordered by it and resampled onto the configured axis
(``axis_map``'s or ``axis``) by ``spectra.resample`` (the project's one resampler: bins beyond the
instrument's range read 0, as in the localiser). A dark frame (a reading with the laser off) is
subtracted from every lit reading; it is taken at connect and again after ``dark_every_s``, after
any change of integration time, and when the detector temperature has moved by more than
``dark_temperature_step_c`` since it was taken. Each reading says whether the laser was emitting
(``has_spectrum`` and the scan's ``laser_power_mw``), whether it is usable (``valid``: False when
saturated) and the detector's temperature (``temperature_c``).

Laser safety. Off at connect (confirmed), after every fault, before every dark frame, on
``disarm_laser`` or a power of 0 (the service disarms when its session loses the router), when
the service stops reading for ``consumer_timeout_s`` (its loop is stuck: the watchdog trip),
and at ``close`` (the service's SIGINT / SIGTERM path and its exit); on only in ``arm_laser`` (the authorised srv/probe/config request, or
once after the first connect with ``arm_laser_at_start``) and only when the interlock does not
read open. After a fault or a reconnect it stays off until armed again.
"""

from __future__ import annotations

import collections
import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from raspectloc_common.errors import DriverError
from raspectloc_common.messages import Header, ProbeScan, integer_counts
from raspectloc_common.spectra import SpectralAxis, resample
from services.probe.driver_api import (
    DriverContext,
    InstrumentAxis,
    ProbeSettings,
    ScanChunk,
    configured_axis,
)
from services.probe.laser import LaserControl, LaserParams, open_laser
from services.probe.pointing import Pointing, PointingParams, open_pointing
from services.probe.spectrometer import RawReading, Spectrometer, pixel_shifts

log = logging.getLogger(__name__)

__all__ = ["SpectrometerDriverParams", "SpectrometerProbeDriver"]

_REQUEST_S = 5.0


@dataclass(frozen=True)
class SpectrometerDriverParams:
    """What every USB spectrometer driver takes (beside its backend's ``device`` section)."""

    readings_per_scan: int = 8
    """Readings grouped into one scan (one sweep of the pointing pattern)."""
    integration_time_s: float = 0.05
    """Integration time applied at connect [s]."""
    laser_nm: float | None = None
    """Excitation wavelength [nm]; default: the instrument's own (Wasatch EEPROM); required for
    an instrument that does not know it (Ocean)."""
    laser: LaserParams = field(default_factory=LaserParams)
    """Who switches the laser, its power set point (services/probe/laser.py)."""
    pointing: PointingParams = field(default_factory=PointingParams)
    """Where each reading points (services/probe/pointing.py)."""
    arm_laser_at_start: bool = False
    """Switch the laser on once after the first connect (never after a fault)."""
    axis_map: str = ""
    """Map folder whose spectral axis the spectra are resampled onto ('' = no map)."""
    axis: tuple[float, float, int] | None = None
    """Or [start cm^-1, stop cm^-1, n]; neither = the instrument's own pixel axis."""
    dark_every_s: float = 60.0
    """Take a new dark frame at least this often [s]."""
    dark_temperature_step_c: float = 1.0
    """... and when the detector temperature moved more than this since the last one [degC]."""
    call_margin_s: float = 2.0
    """A device call taking longer than the integration time plus this is hung [s]."""
    consumer_timeout_s: float = 5.0
    """The laser goes off when the service has not asked for readings this long [s] (its loop
    is stuck: the same condition that trips its health watchdog)."""
    reconnect_s: float = 1.0
    """First wait before reconnecting after a fault [s]; doubled up to reconnect_max_s."""
    reconnect_max_s: float = 10.0
    """Longest wait between reconnect attempts [s]."""
    max_integration_time_s: float = 10.0
    """Longest integration time configure accepts [s] (also capped by the instrument)."""
    max_laser_power_mw: float = 500.0
    """Highest laser power configure accepts [mW]."""

    def __post_init__(self) -> None:
        if self.readings_per_scan < 1:
            raise ValueError(f"readings_per_scan: must be >= 1, got {self.readings_per_scan}")
        for name in ("integration_time_s", "dark_every_s", "call_margin_s", "reconnect_s",
                     "reconnect_max_s", "max_integration_time_s",
                     "consumer_timeout_s"):  # fmt: skip
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be finite and > 0, got {value}")
        if self.laser_nm is not None and not (math.isfinite(self.laser_nm) and self.laser_nm > 0):
            raise ValueError(f"laser_nm: must be a wavelength > 0 nm, got {self.laser_nm}")
        if self.axis_map and self.axis is not None:
            raise ValueError("axis: give axis_map or axis, not both")


class _Hung(DriverError):
    """A device call did not return in time."""


class SpectrometerProbeDriver:
    """See the module docstring. ``open_device`` opens the backend (called on the acquisition
    thread, again after every fault); ``laser_transport`` / ``pointing_transport``: fakes for
    tests (default: the real ports)."""

    def __init__(
        self,
        params: SpectrometerDriverParams,
        context: DriverContext,
        open_device: Callable[[], Spectrometer],
        name: str,
        *,
        laser_transport: Any = None,
        pointing_transport: Any = None,
        clock: Callable[[], int] = time.time_ns,
    ) -> None:
        self.params, self.context = params, context
        self.probe_id = name
        self.clock = clock
        self._open_device = open_device
        self._laser_transport, self._pointing_transport = laser_transport, pointing_transport
        self._settings = ProbeSettings(params.integration_time_s, params.laser.power_mw)
        self.counters: collections.Counter[str] = collections.Counter()
        self.info: Any = None
        self.last_error = ""
        self._spec: Spectrometer | None = None
        self._laser: LaserControl | None = None
        self._pointing: Pointing | None = None
        self._target = configured_axis(params.axis_map, params.axis)
        self._axis: SpectralAxis | None = None
        self._native: SpectralAxis | None = None
        self._order = np.zeros(0, dtype=np.int64)
        self._dark: np.ndarray | None = None
        self._dark_at = -math.inf
        self._dark_temperature: float | None = None
        self._armed = False
        self._arm_pending = params.arm_laser_at_start
        self._laser_on = False
        self.interlock: bool | None = None
        self._up = threading.Event()
        self._closed = threading.Event()
        self._call_lock = threading.Lock()
        self._call_deadline: float | None = None
        self._requests: queue.Queue[tuple[Callable[[], Any], queue.Queue]] = queue.Queue()
        self._out: queue.Queue[ScanChunk] = queue.Queue(maxsize=256)
        self._buffer: list[tuple] = []
        self._scan_index = 0
        self._last_read = time.monotonic()
        self._thread = threading.Thread(target=self._run, name=f"{name}-acquisition", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ ProbeDriver
    @property
    def up(self) -> bool:
        """Connected, and no device call overdue (a hung USB call makes it False at once)."""
        with self._call_lock:
            deadline = self._call_deadline
        if deadline is not None and time.monotonic() > deadline:
            return False
        return self._up.is_set()

    def wait_up(self, timeout_s: float) -> bool:
        return self._up.wait(timeout_s)

    @property
    def finished(self) -> bool:
        return False

    @property
    def laser_emitting(self) -> bool:
        return self._laser_on

    def settings(self) -> ProbeSettings:
        return self._settings

    def configure(self, integration_time_s: float | None = None,
                  laser_power_mw: float | None = None) -> ProbeSettings:  # fmt: skip
        """Apply settings from the next reading; never switches the laser on (a power of 0
        switches it off)."""
        p = self.params
        t_max = min(p.max_integration_time_s, self.info.max_integration_s if self.info else math.inf)
        t_min = self.info.min_integration_s if self.info else 0.0
        if integration_time_s is not None and not (
            isinstance(integration_time_s, int | float) and math.isfinite(integration_time_s)
            and t_min <= integration_time_s <= t_max and integration_time_s > 0
        ):  # fmt: skip
            raise ValueError(
                f"integration_time_s: {integration_time_s!r} s is outside [{t_min}, {t_max}] s"
            )
        if laser_power_mw is not None and not (
            isinstance(laser_power_mw, int | float) and math.isfinite(laser_power_mw)
            and 0 <= laser_power_mw <= p.max_laser_power_mw
        ):  # fmt: skip
            raise ValueError(
                f"laser_power_mw: {laser_power_mw!r} mW is outside [0, {p.max_laser_power_mw}] mW "
                "(0 = laser off)"
            )
        old = self._settings
        new = ProbeSettings(
            old.integration_time_s if integration_time_s is None else float(integration_time_s),
            old.laser_power_mw if laser_power_mw is None else float(laser_power_mw),
        )
        if new != old:
            self._submit(lambda: self._apply(new))
        return self._settings

    def arm_laser(self) -> bool:
        """Switch the laser on (the explicit, authorised request). DriverError when not
        connected, when nothing can switch it, or when the interlock reads open."""
        if not self.up:
            raise DriverError(f"{self.probe_id}: cannot switch the laser on: not connected")
        return self._submit(self._arm)

    def disarm_laser(self) -> None:
        self._arm_pending = False
        if self.up:
            self._submit(lambda: self._laser_off("disarm"))

    def read(self, timeout_s: float) -> ScanChunk | None:
        self._last_read = time.monotonic()
        if self._closed.is_set():
            return None
        try:
            return self._out.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def close(self) -> None:
        """Stop the acquisition thread, which switches the laser off and releases the device."""
        self._closed.set()
        self._thread.join(10.0)
        if self._thread.is_alive():
            log.error("%s: the acquisition thread is stuck in a device call: the laser state "
                      "cannot be confirmed (the instrument's laser watchdog must act)",
                      self.probe_id)  # fmt: skip

    # ------------------------------------------------------------------ requests
    def _submit(self, fn: Callable[[], Any]) -> Any:
        reply: queue.Queue = queue.Queue(maxsize=1)
        self._requests.put((fn, reply))
        try:
            ok, value = reply.get(timeout=_REQUEST_S)
        except queue.Empty:
            raise DriverError(f"{self.probe_id}: the acquisition thread did not answer") from None
        if not ok:
            raise value
        return value

    def _serve_requests(self) -> None:
        while True:
            try:
                fn, reply = self._requests.get_nowait()
            except queue.Empty:
                return
            try:
                reply.put((True, fn()))
            except Exception as err:  # handed to the caller
                reply.put((False, err))

    def _refuse_requests(self, why: str) -> None:
        while True:
            try:
                _fn, reply = self._requests.get_nowait()
            except queue.Empty:
                return
            reply.put((False, DriverError(f"{self.probe_id}: {why}")))

    # ------------------------------------------------------------------ acquisition thread
    def _call(self, what: str, fn: Callable[[], Any], budget_s: float = 0.0) -> Any:
        """A device call with its deadline (see ``up``)."""
        with self._call_lock:
            self._call_deadline = time.monotonic() + budget_s + self.params.call_margin_s
        started = time.monotonic()
        try:
            return fn()
        finally:
            with self._call_lock:
                self._call_deadline = None
            took = time.monotonic() - started
            if took > budget_s + self.params.call_margin_s:
                self.counters["hung_calls"] += 1
                log.error("%s: %s took %.1f s (hung)", self.probe_id, what, took)

    def _run(self) -> None:
        backoff = self.params.reconnect_s
        while not self._closed.is_set():
            if self._spec is None:
                try:
                    self._connect()
                    backoff = self.params.reconnect_s
                except Exception as err:  # DriverError, or a vendor error while opening
                    self._fault(f"connect: {err}")
                    self._refuse_requests("not connected")
                    self._closed.wait(backoff)
                    backoff = min(2 * backoff, self.params.reconnect_max_s)
                    continue
            try:
                self._serve_requests()
                self._check_consumer()
                if self._arm_pending:
                    self._arm_pending = False
                    self._arm()
                self._maybe_dark()
                self._reading()
            except Exception as err:  # a USB error, an unplug, a stuck stage
                self._fault(str(err))
                self._closed.wait(backoff)
        self._shutdown()

    def _connect(self) -> None:
        p = self.params
        self._spec = self._call("open", self._open_device, 5.0)
        self.info = self._spec.info
        self._laser = open_laser(p.laser, self._spec, self._laser_transport)
        self._laser_on = False
        self._pointing = open_pointing(p.pointing, self._pointing_transport)
        self._setup_axis()
        self._call("set integration time",
                   lambda: self._spec.set_integration_time(self._settings.integration_time_s))
        self._laser.set_power_mw(self._settings.laser_power_mw)
        self._dark, self._dark_at = None, -math.inf
        self.interlock = self._laser.interlock_closed()
        self.counters["connects"] += 1
        self._up.set()
        log.info("%s: %s %s connected (%d pixels, %.0f..%.0f cm^-1, laser %s)", self.probe_id,
                 self.info.model, self.info.serial, self.info.pixels, self._native.min,
                 self._native.max, self._laser.name)  # fmt: skip

    def _setup_axis(self) -> None:
        shift, _laser_nm = pixel_shifts(self._spec, self.params.laser_nm)
        if shift is None:
            raise DriverError(f"{self.probe_id}: {self.info.model} {self.info.serial} does not "
                              "know its laser wavelength: set laser_nm")  # fmt: skip
        axis = InstrumentAxis.of(shift, self._target, self.probe_id)
        self._order, self._native, self._axis = axis.order, axis.native, axis.target

    def _apply(self, new: ProbeSettings) -> ProbeSettings:
        old = self._settings
        if new.integration_time_s != old.integration_time_s:
            self._call("set integration time",
                       lambda: self._spec.set_integration_time(new.integration_time_s))
            self._dark = None  # the dark frame depends on the integration time
        if new.laser_power_mw != old.laser_power_mw:
            if new.laser_power_mw == 0:
                self._laser_off("power 0")
            else:
                self._call("set laser power", lambda: self._laser.set_power_mw(new.laser_power_mw))
        self._settings = new
        return new

    def _arm(self) -> bool:
        laser = self._laser
        if laser is None or not laser.controllable:
            raise DriverError(f"{self.probe_id}: laser kind {self.params.laser.kind}: nothing "
                              "to switch on")  # fmt: skip
        self.interlock = self._call("interlock", laser.interlock_closed)
        if self.interlock is False:
            raise DriverError(f"{self.probe_id}: the interlock is open: the laser stays off")
        if self._settings.laser_power_mw <= 0:
            raise DriverError(f"{self.probe_id}: laser power is 0 mW: set a power first")
        self._call("laser on", lambda: laser.enable(True))
        self._laser_on = self._armed = True
        self.counters["laser_arms"] += 1
        log.warning("%s: LASER ON (%.0f mW)", self.probe_id, self._settings.laser_power_mw)
        return True

    def _laser_off(self, why: str) -> None:
        """Off, confirmed by the laser control (it raises when the state reads on)."""
        self._armed = False
        if self._laser is not None and self._laser.controllable:
            self._call("laser off", lambda: self._laser.enable(False))
        self._laser_on = self._laser.is_on() if self._laser is not None else False
        if why:
            log.info("%s: laser off (%s)", self.probe_id, why)

    def _check_consumer(self) -> None:
        idle = time.monotonic() - self._last_read
        if self._armed and idle > self.params.consumer_timeout_s:
            self.counters["laser_off_consumer_stuck"] += 1
            self._laser_off(f"the service has not read for {idle:.1f} s (stuck loop)")

    def _maybe_dark(self) -> None:
        if not self._dark_due():
            return
        laser = self._laser
        if laser is not None and not laser.controllable and laser.is_on():
            if self._dark is None and not self.counters["dark_impossible"]:
                log.warning("%s: laser kind none with an assumed power: no laser-off dark frame "
                            "can be taken; spectra are not dark-subtracted", self.probe_id)  # fmt: skip
            self.counters["dark_impossible"] += 1
            self._dark_at = time.monotonic()
            return
        was_armed = self._armed
        if was_armed:
            self._call("laser off for a dark frame", lambda: laser.enable(False))
            self._laser_on = False
        raw = self._read_raw()
        self._dark = raw.counts[self._order].astype(np.float64)
        self._dark_at, self._dark_temperature = time.monotonic(), raw.temperature_c
        self.counters["dark_frames"] += 1
        if was_armed:
            self.interlock = self._call("interlock", laser.interlock_closed)
            if self.interlock is False:
                self._armed = False
                log.warning("%s: the interlock opened: the laser stays off", self.probe_id)
            else:
                self._call("laser on after the dark frame", lambda: laser.enable(True))
                self._laser_on = True

    def _dark_due(self) -> bool:
        if self._dark is None or time.monotonic() - self._dark_at >= self.params.dark_every_s:
            return True
        if self._dark_temperature is None:
            return False
        now = self._call("temperature", self._spec.temperature_c)
        return now is not None and abs(now - self._dark_temperature) > self.params.dark_temperature_step_c

    def _read_raw(self) -> RawReading:
        t = self._settings.integration_time_s
        raw = self._call("read", self._spec.read, 2 * t)
        counts = np.asarray(raw.counts, dtype=np.float64)
        if counts.shape != (self.info.pixels,):
            raise DriverError(f"{self.probe_id}: read {counts.shape} values, expected "
                              f"{self.info.pixels} pixels")  # fmt: skip
        return raw

    def _reading(self) -> None:
        bearing = self._call("pointing", self._pointing.next_bearing, 5.0)
        raw = self._read_raw()
        end_ns = self.clock()
        stamp = end_ns - round(0.5 * self._settings.integration_time_s * 1e9)  # mid-exposure
        lit = self._laser_on if raw.laser_on is None else bool(raw.laser_on)
        if self._armed and not lit:
            self._armed = False
            log.warning("%s: the laser is no longer emitting (interlock, watchdog?)", self.probe_id)
        self._laser_on = lit
        counts = raw.counts[self._order].astype(np.float64)
        if self._dark is not None:
            counts = counts - self._dark
        spectrum = resample(counts, self._native, self._axis, fill=0.0)
        self.counters["readings"] += 1
        self.counters["saturated"] += int(raw.saturated)
        temperature = np.nan if raw.temperature_c is None else float(raw.temperature_c)
        power = self._laser.power_mw() if lit else 0.0
        self._buffer.append((stamp, bearing, spectrum, lit, not raw.saturated, temperature, power))
        r = self.params.readings_per_scan
        if self.context.per_reading:
            self._emit((self.counters["readings"] - 1) % r)  # its place in the scan
        elif len(self._buffer) == r:
            self._emit(0)

    def _emit(self, first: int) -> None:
        rows, self._buffer = self._buffer, []
        stamps = np.array([row[0] for row in rows], dtype=np.int64)
        scan = ProbeScan(
            header=Header(seq=0, stamp_ns=int(stamps[-1]), frame="robot"),
            stamps_ns=stamps,
            bearings=np.array([row[1] for row in rows]),
            ranges=np.full(len(rows), np.nan),
            spectra=integer_counts(np.stack([row[2] for row in rows])),  # uint16 if lossless
            has_spectrum=np.array([row[3] for row in rows]),
            axis=self._axis,
            integration_time_s=self._settings.integration_time_s,
            laser_power_mw=max(row[6] for row in rows),
            probe_id=self.probe_id,
            valid=np.array([row[4] for row in rows]),
            temperature_c=np.array([row[5] for row in rows]),
        )
        if self._out.full():
            self._out.get_nowait()
            self.counters["dropped_chunks"] += 1
        r = self.params.readings_per_scan
        self._out.put_nowait(ScanChunk(self._scan_index, first, r, scan))
        if first + len(rows) >= r:
            self._scan_index += 1

    def _fault(self, why: str) -> None:
        """Laser off (best effort), device released, down until reconnected."""
        self.counters["faults"] += 1
        self.last_error = why
        log.error("%s: fault: %s", self.probe_id, why)
        self._up.clear()
        self._buffer = []
        self._release()

    def _release(self) -> None:
        self._armed = False
        for what, part in (("laser", self._laser), ("pointing", self._pointing),
                           ("spectrometer", self._spec)):  # fmt: skip
            if part is None:
                continue
            try:
                part.close()  # the laser's close switches it off; the spectrometer's too
            except Exception as err:  # unplugged: nothing more can be done
                log.warning("%s: closing the %s: %s", self.probe_id, what, err)
        self._laser_on = False
        self._laser = self._pointing = self._spec = None

    def _shutdown(self) -> None:
        self._refuse_requests("closed")
        self._up.clear()
        self._release()
        log.info("%s: closed (laser off); counters %s", self.probe_id, dict(self.counters))
