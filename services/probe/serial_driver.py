"""The ``serial`` probe driver: a Raman head on a serial line (protocol: PROTOCOL.md).

One I/O thread owns the port. It connects (HELLO, laser off, integration time and power set
point, clock samples), then loops: ACQUIRE one reading at a time, GET_STATUS every
``heartbeat_s`` (also while waiting for a long integration: it feeds the head's watchdog and
samples the clock), and serves ``configure`` / ``arm_laser`` requests from other threads.
Readings are grouped into scans of ``readings_per_scan`` (or handed out one by one in
per-reading mode) as ``ScanChunk``s of ``ProbeScan``s, like the ``sim`` driver's.

Spectra: the head reports pixel counts and a calibration polynomial lambda(p) [nm]; the Raman
shift of pixel p is ``1e7 / excitation_nm - 1e7 / lambda(p)`` [cm^-1], and the counts are
linearly resampled onto the configured axis (the map's) when one is given, by the project's one
resampler (``spectra.resample``, bins beyond the instrument's range read 0, as in the localiser).

Time: reading stamps are host time [ns] (``clock``, default ``time.time_ns``). Each
GET_STATUS round trip (host send t0, host receive t1, device time d) gives an offset sample
``(t0 + t1) / 2 - d`` with uncertainty ``(t1 - t0) / 2``; the estimate is the sample with the
smallest round trip among the last ``clock_window`` (NTP's minimum-delay filter: queueing
only ever adds delay). A SPECTRUM's device time (end of integration) + offset is its stamp.

Laser safety: the laser is switched off after every connect and on every fault; the driver
switches it on only in ``arm_laser()`` (or once after the first connect when the local config
says ``arm_laser_at_start``), never in ``configure`` and never after a reconnect or a
watchdog trip: after those it stays off until ``arm_laser()`` is called again.

Faults: a failed open, a serial error (unplug) or ``retries`` + 1 failed attempts of a command
mark the driver down (``up`` False, so the service can withdraw its health token), close the
port and reconnect with exponential backoff. Garbage and CRC errors are dropped and counted by
the frame decoder (``counters``). An ACQUIRE with no spectrum in time is aborted (ABORT) and
retried. A NAK raises ``NakError`` (a DriverError and a ValueError) naming the code.

pyserial is imported when the port is first opened; importing this module needs only numpy.
"""

from __future__ import annotations

import collections
import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from raspectloc_common.errors import DriverError
from raspectloc_common.messages import Header, ProbeScan, integer_counts
from raspectloc_common.spectra import SpectralAxis, resample
from services.probe import serial_protocol as sp
from services.probe.driver_api import (
    DriverContext,
    InstrumentAxis,
    ProbeSettings,
    ScanChunk,
    configured_axis,
)

log = logging.getLogger(__name__)

__all__ = ["ClockAligner", "NakError", "SerialProbeDriver", "SerialProbeParams", "raman_shift"]


class NakError(DriverError, ValueError):
    """The instrument refused a command (the message names the NAK code)."""


class _Timeout(DriverError):
    """No reply in time."""


@dataclass(frozen=True)
class SerialProbeParams:
    """The ``serial`` driver's settings (the ``probe: serial:`` config section)."""

    port: str = ""
    """Serial device or pyserial URL (e.g. /dev/ttyACM0, /dev/serial/by-id/...); required."""
    baudrate: int = 921_600
    readings_per_scan: int = 8
    """Readings grouped into one scan (one rotation of the head)."""
    integration_time_s: float = 0.01
    """Integration time applied at connect [s]."""
    laser_power_mw: float = 100.0
    """Laser power set point applied at connect [mW]; the laser stays off until armed."""
    arm_laser_at_start: bool = False
    """Switch the laser on once after the first connect (never after a fault)."""
    axis_map: str = ""
    """Map folder whose spectral axis the spectra are resampled onto ('' = no map)."""
    axis: tuple[float, float, int] | None = None
    """Or [start cm^-1, stop cm^-1, n]; neither = the head's own pixel axis."""
    max_integration_time_s: float = 10.0
    """Longest integration time configure accepts [s] (also capped by the head's limit)."""
    max_laser_power_mw: float = 500.0
    """Highest laser power configure accepts [mW] (also capped by the head's limit)."""
    reply_timeout_s: float = 0.25
    """Wait for a reply to a command [s]."""
    spectrum_margin_s: float = 0.25
    """Wait for a SPECTRUM beyond the integration time [s]."""
    retries: int = 2
    """Further attempts after a command timed out or was refused, before a fault."""
    heartbeat_s: float = 0.1
    """GET_STATUS period [s]; keep well below the head's watchdog."""
    clock_window: int = 16
    """Round trips kept for the clock offset estimate."""
    backoff_initial_s: float = 0.1
    backoff_max_s: float = 5.0
    probe_id: str = ""
    """Name in every scan; '' = 'serial:<model>:<serial number>'."""

    def __post_init__(self) -> None:
        if not self.port:
            raise ValueError("port: required (a serial device path or pyserial URL)")
        for name in ("integration_time_s", "max_integration_time_s", "max_laser_power_mw",
                     "reply_timeout_s", "spectrum_margin_s", "heartbeat_s",
                     "backoff_initial_s", "backoff_max_s"):  # fmt: skip
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        if not (math.isfinite(self.laser_power_mw) and self.laser_power_mw >= 0):
            raise ValueError(f"laser_power_mw must be finite and >= 0, got {self.laser_power_mw!r}")
        for name in ("readings_per_scan", "clock_window", "baudrate"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        if self.retries < 0:
            raise ValueError(f"retries must be >= 0, got {self.retries!r}")
        if self.axis is not None and (len(self.axis) != 3 or not self.axis[0] < self.axis[1]
                                      or int(self.axis[2]) < 2):  # fmt: skip
            raise ValueError(
                f"axis must be [start, stop, n] with start < stop, n >= 2: {self.axis}"
            )


def raman_shift(coeffs: tuple[float, ...], excitation_nm: float, n: int) -> np.ndarray:
    """Raman shift (n,) [cm^-1] of pixels 0..n-1: 1e7/excitation - 1e7/lambda(p), lambda [nm]."""
    lam = np.polynomial.polynomial.polyval(np.arange(n, dtype=np.float64), coeffs)
    if not np.all(lam > 0):
        raise DriverError(f"calibration {coeffs}: gives wavelengths <= 0 nm")
    return 1e7 / excitation_nm - 1e7 / lam


class ClockAligner:
    """Host-minus-device offset from request/response round trips (minimum-delay sample)."""

    def __init__(self, window: int = 16) -> None:
        self._samples: collections.deque[tuple[int, int]] = collections.deque(maxlen=window)

    def add(self, t_send_ns: int, t_recv_ns: int, device_us: int) -> None:
        """One round trip: host send and receive times [ns], the device time in the reply [us]."""
        delay = t_recv_ns - t_send_ns
        offset = (t_send_ns + t_recv_ns) // 2 - device_us * 1000
        self._samples.append((delay, offset))

    def reset(self) -> None:
        """Forget the samples (a reconnected device may have restarted its clock)."""
        self._samples.clear()

    @property
    def ready(self) -> bool:
        return bool(self._samples)

    @property
    def offset_ns(self) -> int:
        """Host time minus device time [ns] (DriverError before the first sample)."""
        if not self._samples:
            raise DriverError("clock: no round trip yet")
        return min(self._samples)[1]

    @property
    def uncertainty_ns(self) -> int:
        """Half the smallest round trip [ns]: a bound on the offset's error (symmetric links)."""
        return min(self._samples)[0] // 2 if self._samples else 0

    def to_host_ns(self, device_us: int) -> int:
        return int(device_us) * 1000 + self.offset_ns


@dataclass
class _Request:
    run: Callable[[], Any]
    urgent: bool
    done: threading.Event
    result: Any = None
    error: BaseException | None = None


class SerialProbeDriver:
    """The ``serial`` driver (see the module docstring); satisfies ``drivers.ProbeDriver``.

    clock : host time source [ns]. open_port : url -> a pyserial-like port (tests, SDKs).
    """

    def __init__(self, params: SerialProbeParams, context: DriverContext,
                 clock: Callable[[], int] = time.time_ns,
                 open_port: Callable[[str], Any] | None = None) -> None:  # fmt: skip
        self.params = params
        self.probe_id = params.probe_id or "serial"
        self._per_reading = context.per_reading
        self._clock_ns = clock
        self._open_port = open_port or self._pyserial_open
        self._target = configured_axis(params.axis_map, params.axis)
        self._settings = ProbeSettings(params.integration_time_s, params.laser_power_mw)
        self.clock = ClockAligner(params.clock_window)
        self.decoder = sp.FrameDecoder()
        self.counters: collections.Counter[str] = collections.Counter()
        self.info: sp.Info | None = None
        self.laser_bits = 0
        self.last_error = ""
        self._port: Any = None
        self._seq = 0
        self._frames: collections.deque[sp.Frame] = collections.deque()
        self._status_sent: dict[int, int] = {}
        self._next_status = 0.0
        self._up = threading.Event()
        self._closed = threading.Event()
        self._requests: queue.Queue[_Request] = queue.Queue()
        self._out: queue.Queue[ScanChunk] = queue.Queue(maxsize=256)
        self._buffer: list[tuple] = []
        self._scan_index = 0
        self._reading_in_scan = 0
        self._arm_pending = params.arm_laser_at_start
        self._axis: SpectralAxis | None = None
        self._thread = threading.Thread(target=self._run, name="serial-probe", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ ProbeDriver
    @property
    def up(self) -> bool:
        """Connected and initialised (False while unplugged or reconnecting)."""
        return self._up.is_set()

    def wait_up(self, timeout_s: float) -> bool:
        return self._up.wait(timeout_s)

    @property
    def finished(self) -> bool:
        return False  # a real probe never runs out of readings

    @property
    def laser_emitting(self) -> bool:
        """The laser was on at the head's last report."""
        return bool(self.laser_bits & sp.LaserBits.EMITTING)

    def settings(self) -> ProbeSettings:
        return self._settings

    def configure(self, integration_time_s: float | None = None,
                  laser_power_mw: float | None = None) -> ProbeSettings:  # fmt: skip
        """Apply settings (from the next scan); never switches the laser on (see the module)."""
        t_max, p_max = self._limits()
        if integration_time_s is not None and not (
            isinstance(integration_time_s, int | float) and math.isfinite(integration_time_s)
            and 0 < integration_time_s <= t_max
        ):  # fmt: skip
            raise ValueError(
                f"integration_time_s: {integration_time_s!r} s is outside (0, {t_max}] s"
            )
        if laser_power_mw is not None and not (
            isinstance(laser_power_mw, int | float) and math.isfinite(laser_power_mw)
            and 0 <= laser_power_mw <= p_max
        ):  # fmt: skip
            raise ValueError(
                f"laser_power_mw: {laser_power_mw!r} mW is outside [0, {p_max}] mW (0 = laser off)"
            )
        old = self._settings
        new = ProbeSettings(
            old.integration_time_s if integration_time_s is None else float(integration_time_s),
            old.laser_power_mw if laser_power_mw is None else float(laser_power_mw),
        )
        if new == old:
            return old
        if not self.up:
            self._settings = new  # applied at the next connect
            return new
        urgent = new.laser_power_mw == 0  # switching off waits for nothing
        self._submit(lambda: self._apply(new), urgent, self._request_timeout())
        return self._settings

    def arm_laser(self, timeout_s: float = 2.0) -> int:
        """Switch the laser on (the explicit request); returns the LaserBits reported.

        DriverError if not connected, NakError (e.g. INTERLOCK_OPEN) if the head refuses.
        """
        if not self.up:
            raise DriverError(f"{self.probe_id}: cannot switch the laser on: not connected")
        return self._submit(self._arm, True, timeout_s)

    def disarm_laser(self, timeout_s: float = 2.0) -> None:
        """Switch the laser off now (also: configure(laser_power_mw=0))."""
        self._arm_pending = False
        if self.up:
            self._submit(lambda: self._laser(False), True, timeout_s)

    def read(self, timeout_s: float) -> ScanChunk | None:
        if self._closed.is_set():
            return None
        try:
            return self._out.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def close(self) -> None:
        self._closed.set()
        self._thread.join(5.0)

    # ------------------------------------------------------------------ requests
    def _limits(self) -> tuple[float, float]:
        t_max, p_max = self.params.max_integration_time_s, self.params.max_laser_power_mw
        if self.info is not None:
            t_max = min(t_max, self.info.max_integration_us * 1e-6)
            p_max = min(p_max, self.info.max_laser_power_mw)
        return t_max, p_max

    def _request_timeout(self) -> float:
        s = self._settings.integration_time_s + self.params.spectrum_margin_s
        return (self.params.readings_per_scan + 2) * s + 2 * self.params.reply_timeout_s

    def _submit(self, run: Callable[[], Any], urgent: bool, timeout_s: float) -> Any:
        req = _Request(run, urgent, threading.Event())
        self._requests.put(req)
        if not req.done.wait(timeout_s):
            raise DriverError(
                f"{self.probe_id}: the instrument did not answer in {timeout_s:.2f} s"
            )
        if req.error is not None:
            raise req.error
        return req.result

    def _serve(self, at_boundary: bool) -> None:
        """Run queued requests (non-urgent ones only between scans: one setting per scan)."""
        keep = []
        while True:
            try:
                req = self._requests.get_nowait()
            except queue.Empty:
                break
            if not (req.urgent or at_boundary):
                keep.append(req)
                continue
            try:
                req.result = req.run()
            except NakError as err:
                req.error = err  # the instrument said no: the caller's error, not a fault
            except BaseException as err:
                req.error = err
                req.done.set()
                raise  # a timeout or serial error: the I/O thread handles the fault
            req.done.set()
        for req in keep:
            self._requests.put(req)

    def _apply(self, new: ProbeSettings) -> ProbeSettings:
        if new.laser_power_mw == 0:
            self._laser(False)
        ack = self._command(sp.SetIntegration(int(round(new.integration_time_s * 1e6))))
        t = ack.arg * 1e-6
        ack = self._command(sp.SetLaserPower(new.laser_power_mw))
        self._settings = ProbeSettings(t, ack.arg * 1e-3)
        log.info(
            "settings: integration %.4g s, laser power %.4g mW", *vars(self._settings).values()
        )
        return self._settings

    def _arm(self) -> int:
        bits = self._laser(True)
        if not bits & sp.LaserBits.EMITTING:
            raise NakError(f"{self.probe_id}: laser did not switch on (state 0x{bits:02X})")
        log.warning("laser ON (%.4g mW) on request", self._settings.laser_power_mw)
        return bits

    def _laser(self, on: bool) -> int:
        self.laser_bits = self._command(sp.LaserEnable(on)).arg
        return self.laser_bits

    # ------------------------------------------------------------------ I/O thread
    def _run(self) -> None:
        backoff = self.params.backoff_initial_s
        while not self._closed.is_set():
            try:
                self._connect()
                backoff = self.params.backoff_initial_s
                while not self._closed.is_set():
                    self._step()
            except (DriverError, OSError) as err:
                self._fault(err)
                self._closed.wait(backoff)
                backoff = min(2 * backoff, self.params.backoff_max_s)
        self._shutdown()

    def _fault(self, err: BaseException) -> None:
        was_up = self._up.is_set()
        self._up.clear()
        self.counters["faults"] += 1
        self.last_error = str(err)
        (log.error if was_up else log.debug)("%s: down: %s", self.probe_id, err)
        # A partial scan is not published; in per-reading mode its readings already were, so
        # the next reading starts a new scan.
        if self._per_reading and self._reading_in_scan:
            self._scan_index += 1
        self._buffer.clear()
        self._reading_in_scan = 0
        self._laser_off_best_effort()
        self._close_port()
        for req in self._drain_requests():
            req.error = DriverError(f"{self.probe_id}: instrument fault: {err}")
            req.done.set()

    def _drain_requests(self) -> list[_Request]:
        out = []
        while not self._requests.empty():
            out.append(self._requests.get_nowait())
        return out

    def _shutdown(self) -> None:
        self._up.clear()
        self._laser_off_best_effort()
        self._close_port()
        for req in self._drain_requests():
            req.error = DriverError(f"{self.probe_id}: driver closed")
            req.done.set()

    def _laser_off_best_effort(self) -> None:
        if self._port is None:
            return
        try:
            self._command(sp.LaserEnable(False), attempts=1)
        except (DriverError, OSError):
            pass  # the head's watchdog switches it off when we go quiet
        self.laser_bits &= ~int(sp.LaserBits.EMITTING)

    def _close_port(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except OSError:
                pass

    def _pyserial_open(self, url: str) -> Any:
        import serial  # pyserial: the probe extra

        return serial.serial_for_url(
            url, baudrate=self.params.baudrate, timeout=0.01, write_timeout=0.5
        )

    def _connect(self) -> None:
        self._port = self._open_port(self.params.port)
        self.decoder.reset()
        self._frames.clear()
        self._status_sent.clear()
        self.clock.reset()
        self._next_status = time.monotonic() + self.params.heartbeat_s
        self._laser(False)  # first of all: whatever an earlier session left on goes off
        if self.laser_emitting:
            raise DriverError(f"{self.probe_id}: laser still on after LASER_ENABLE(0)")
        info = self._command(sp.Hello(), expect=sp.MsgType.INFO)
        self.info = info
        self._setup_axis(info)
        self.probe_id = self.params.probe_id or f"serial:{info.model}:{info.serial_number}"
        t_max, p_max = self._limits()
        wanted = self._settings
        self._apply(ProbeSettings(min(wanted.integration_time_s, t_max),
                                  min(wanted.laser_power_mw, p_max)))  # fmt: skip
        for _ in range(4):
            self._status()
        self.counters["connects"] += 1
        self._up.set()
        log.info("%s: connected on %s (%d pixels, %.1f nm, clock offset %+.6f s +- %.0f us)",
                 self.probe_id, self.params.port, info.pixel_count, info.excitation_nm,
                 self.clock.offset_ns * 1e-9, self.clock.uncertainty_ns * 1e-3)  # fmt: skip
        if self._arm_pending:
            self._arm_pending = False  # the start-up request is spent even if refused
            try:
                self._arm()
            except NakError as err:
                log.error("%s: arm_laser_at_start refused: %s", self.probe_id, err)

    def _step(self) -> None:
        self._serve(at_boundary=self._reading_in_scan == 0)
        self._buffer.append(self._acquire())
        first = self._reading_in_scan
        self._reading_in_scan += 1
        complete = self._reading_in_scan == self.params.readings_per_scan
        if self._per_reading:
            self._emit(first)
        elif complete:
            self._emit(0)
        if complete:
            self._scan_index += 1
            self._reading_in_scan = 0

    # ------------------------------------------------------------------ framing
    def _send(self, msg: Any) -> int:
        self._seq = (self._seq + 1) & 0xFFFF
        self._port.write(sp.encode(msg, self._seq))
        return self._seq

    def _pump(self) -> None:
        """Read what is there (waits up to the port timeout) into the frame queue."""
        port = self._port
        data = port.read(max(1, port.in_waiting))
        if data:
            before = vars(self.decoder.counters).copy()
            self._frames.extend(self.decoder.feed(data))
            for key, value in vars(self.decoder.counters).items():
                if value != before[key] and key != "frames":
                    log.debug("dropped input: %s +%d", key, value - before[key])

    def _wait(self, seq: int, expect: tuple[sp.MsgType, ...], timeout_s: float) -> Any:
        """The first reply to ``seq`` of a type in ``expect``; heartbeats go on meanwhile."""
        deadline = time.monotonic() + timeout_s
        while True:
            while self._frames:
                frame = self._frames.popleft()
                if frame.type is sp.MsgType.STATUS and frame.seq in self._status_sent:
                    self._on_status(frame)
                    if frame.seq == seq:
                        return None
                    continue
                if frame.seq != seq or not (frame.type in expect or frame.type is sp.MsgType.NAK):
                    self.counters["stale_frames"] += 1  # e.g. a late reply to an aborted command
                    continue
                try:
                    msg = sp.decode(frame)
                except sp.ProtocolError as err:  # CRC fine, layout wrong: drop it like noise
                    self.counters["bad_payloads"] += 1
                    log.warning("%s: dropped a frame: %s", self.probe_id, err)
                    continue
                if isinstance(msg, sp.Nak):
                    self.counters["naks"] += 1
                    raise NakError(f"{self.probe_id}: {msg.describe()}")
                return msg
            if time.monotonic() > deadline:
                names = "/".join(t.name for t in expect)
                raise _Timeout(f"{self.probe_id}: no {names} reply in {timeout_s:.3f} s")
            if time.monotonic() >= self._next_status and seq not in self._status_sent:
                self._send_status()
            self._pump()

    def _command(self, msg: Any, expect: sp.MsgType = sp.MsgType.ACK, attempts: int = 0) -> Any:
        """Send ``msg`` and wait for its reply, retrying on a timeout; NakError on a NAK."""
        attempts = attempts or self.params.retries + 1
        for attempt in range(attempts):
            try:
                return self._wait(self._send(msg), (expect,), self.params.reply_timeout_s)
            except _Timeout as err:
                self.counters["timeouts"] += 1
                if attempt + 1 == attempts:
                    raise _Timeout(f"{err} ({attempts} attempts)") from err
        raise AssertionError("unreachable")

    def _send_status(self) -> int:
        t0 = self._clock_ns()
        seq = self._send(sp.GetStatus())
        self._status_sent[seq] = t0
        self._next_status = time.monotonic() + self.params.heartbeat_s
        if len(self._status_sent) > 64:  # unanswered ones (lost frames) are forgotten
            self._status_sent.pop(next(iter(self._status_sent)))
        return seq

    def _status(self) -> None:
        self._wait(self._send_status(), (sp.MsgType.STATUS,), self.params.reply_timeout_s)

    def _on_status(self, frame: sp.Frame) -> None:
        t1 = self._clock_ns()
        t0 = self._status_sent.pop(frame.seq)
        try:
            status = sp.decode(frame)
        except sp.ProtocolError:
            self.counters["bad_payloads"] += 1
            return
        self.clock.add(t0, t1, status.device_time_us)
        was_on = self.laser_emitting
        self.laser_bits = status.laser
        if was_on and not self.laser_emitting:
            why = "watchdog" if status.laser & sp.LaserBits.WATCHDOG_TRIPPED else "interlock"
            log.warning(
                "%s: laser went off (%s); it stays off until arm_laser()", self.probe_id, why
            )

    # ------------------------------------------------------------------ readings
    def _acquire(self) -> tuple:
        wait = self._settings.integration_time_s + self.params.spectrum_margin_s
        last: BaseException | None = None
        for _ in range(self.params.retries + 1):
            try:
                seq = self._send(sp.Acquire())
                # A lost ACK must not cost the spectrum that follows it (same seq).
                first = self._wait(seq, (sp.MsgType.ACK, sp.MsgType.SPECTRUM),
                                   self.params.reply_timeout_s)  # fmt: skip
                if isinstance(first, sp.Spectrum):
                    return self._reading(first)
                spectrum = self._wait(seq, (sp.MsgType.SPECTRUM,), wait)
                if spectrum.acquisition_id != first.arg:
                    raise _Timeout(f"SPECTRUM {spectrum.acquisition_id} for ACQUIRE {first.arg}")
                return self._reading(spectrum)
            except (_Timeout, NakError) as err:
                last = err
                self.counters["acquire_retries"] += 1
                log.warning("%s: acquire: %s; ABORT and retry", self.probe_id, err)
                self._abort()
        raise DriverError(
            f"{self.probe_id}: acquire failed {self.params.retries + 1} times: {last}"
        )

    def _abort(self) -> None:
        try:
            self._command(sp.Abort(), attempts=1)
        except _Timeout:
            pass
        except NakError as err:
            log.warning("%s: ABORT: %s", self.probe_id, err)

    def _setup_axis(self, info: sp.Info) -> None:
        shift = raman_shift(info.coeffs, info.excitation_nm, info.pixel_count)
        axis = InstrumentAxis.of(shift, self._target, self.probe_id)
        self._order, self._native_axis, self._axis = axis.order, axis.native, axis.target

    def _reading(self, s: sp.Spectrum) -> tuple:
        assert self._axis is not None
        counts = s.pixels.astype(np.float64)[self._order]
        spectrum = resample(counts, self._native_axis, self._axis, fill=0.0)
        lit = bool(s.laser & sp.LaserBits.EMITTING) and s.laser_power_mw > 0
        self.counters["readings"] += 1
        return (self.clock.to_host_ns(s.device_time_us), float(s.bearing_rad), spectrum, lit,
                s.integration_us * 1e-6, float(s.laser_power_mw))  # fmt: skip

    def _emit(self, first: int) -> None:
        rows, self._buffer = self._buffer, []
        r = self.params.readings_per_scan
        stamps = np.array([row[0] for row in rows], dtype=np.int64)
        scan = ProbeScan(
            header=Header(seq=0, stamp_ns=int(stamps[-1]), frame="robot"),
            stamps_ns=stamps,
            bearings=np.array([row[1] for row in rows]),
            ranges=np.full(len(rows), np.nan),
            spectra=integer_counts(np.stack([row[2] for row in rows])),  # uint16 if lossless
            has_spectrum=np.array([row[3] for row in rows]),
            axis=self._axis,
            integration_time_s=rows[0][4],
            laser_power_mw=rows[0][5],
            probe_id=self.probe_id,
        )
        if self._out.full():
            self._out.get_nowait()
            self.counters["dropped_chunks"] += 1
        self._out.put_nowait(ScanChunk(self._scan_index, first, r, scan))
