"""An emulated serial Raman instrument on a pseudo-terminal (protocol: PROTOCOL.md).

``ProbeEmulator`` opens a pty pair (``os.openpty``), keeps the slave end raw and serves the
protocol on the master end from one thread; the host opens ``slave_path`` (or the stable
symlink ``link``) with pyserial like a real USB-CDC port. Spectra come from a scene:

- ``MapScene``: the simulated probe physics (``raspectloc_common.sim.probe.ProbeSimulator``)
  on a material map, the robot at a fixed pose or following a trajectory by device time;
- ``SyntheticScene``: without a map, a fixed sequence of made-up materials (Lorentzian
  peaks), one per head position.

The head turns in ``bearings`` steps per rotation: acquisition k is taken at bearing
``-pi + 2 pi (k mod bearings) / bearings`` [rad]. The device clock counts microseconds from the
emulator's start, running ``clock_drift_ppm`` fast. The wavelength calibration is a cubic
fitted so that pixel i sees the scene axis's i-th Raman shift at ``excitation_nm``.

Safety as on a real head: the laser is off at power-up, switches on only on LASER_ENABLE(1)
with the interlock closed and a power set point > 0, and the watchdog switches it off when no
valid frame was processed for ``watchdog_ms``.

Faults for tests (thread safe): ``inject_crc_errors(n)``, ``inject_garbage(n)``,
``stall(seconds)``, ``disconnect(down_s)`` (close the pty, reopen a new pair after ``down_s``
and repoint ``link``), ``inject_nak(command, code)``, ``set_interlock(closed)`` and
``force_laser_on()`` (a head left emitting by an earlier session).
"""

from __future__ import annotations

import errno
import logging
import math
import os
import select
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from services.probe import serial_protocol as sp

log = logging.getLogger(__name__)

__all__ = ["EmulatorParams", "MapScene", "ProbeEmulator", "Scene", "SyntheticScene", "calibrate"]


@dataclass(frozen=True)
class EmulatorParams:
    """The emulated head: identity, detector, limits and safety timings."""

    model: str = "RSL-EMU-1"
    serial_number: str = "EMU0001"
    firmware: str = "1.0.0"
    excitation_nm: float = 785.0
    """Laser wavelength [nm]."""
    bearings: int = 8
    """Head positions per rotation."""
    min_integration_us: int = 1_000
    max_integration_us: int = 10_000_000
    max_laser_power_mw: float = 500.0
    watchdog_ms: float = 500.0
    """Laser off after this long without a valid frame from the host [ms]."""
    detector_temp_c: float = -10.0
    clock_drift_ppm: float = 0.0
    """Device clock rate error [ppm] (the host's offset estimate must track it)."""
    pixel_bytes: int = 2
    """Pixel size on the wire: 2 (uint16) or 4 (uint32)."""
    seed: int = 0

    def __post_init__(self) -> None:
        if self.bearings < 1:
            raise ValueError(f"bearings must be >= 1, got {self.bearings}")
        if not (0 < self.min_integration_us <= self.max_integration_us):
            raise ValueError("min_integration_us must be in (0, max_integration_us]")
        for name in ("excitation_nm", "max_laser_power_mw", "watchdog_ms"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"{name} must be finite and > 0, got {getattr(self, name)!r}")
        if self.pixel_bytes not in (2, 4):
            raise ValueError(f"pixel_bytes must be 2 or 4, got {self.pixel_bytes}")


class Scene(Protocol):
    """Where the emulated head looks. wavenumbers: (n,) [cm^-1], one per pixel."""

    wavenumbers: np.ndarray

    def counts(
        self, t_s: float, bearing: float, integration_s: float, power_mw: float,
        rng: np.random.Generator,
    ) -> np.ndarray:  # fmt: skip
        """Raw counts (n,) >= 0 for one acquisition; power_mw 0 = laser off (dark frame)."""
        ...


def _dark(n: int, integration_s: float, rng: np.random.Generator) -> np.ndarray:
    return rng.poisson(1000.0 * integration_s, n) + np.abs(rng.normal(0, 10.0, n))


class SyntheticScene:
    """A fixed sequence of synthetic materials, one per head position (no map needed)."""

    def __init__(self, n: int = 512, lo_cm1: float = 200.0, hi_cm1: float = 2000.0,
                 materials: int = 4, seed: int = 0) -> None:  # fmt: skip
        self.wavenumbers = np.linspace(lo_cm1, hi_cm1, n)
        rng = np.random.default_rng(seed)
        self.library = np.zeros((materials, n))
        for k in range(materials):
            for centre in rng.uniform(lo_cm1, hi_cm1, 3):
                self.library[k] += 1.0 / (1.0 + ((self.wavenumbers - centre) / 12.0) ** 2)
        self.library /= self.library.max(axis=1, keepdims=True)

    def counts(self, t_s, bearing, integration_s, power_mw, rng):
        n = self.wavenumbers.size
        step = int(round((bearing + math.pi) / (2 * math.pi) * 64))  # stable per bearing
        exposure = (power_mw / 100.0) * (integration_s / 0.01)
        signal = 10_000.0 * exposure * self.library[step % len(self.library)]
        return rng.poisson(signal) + _dark(n, integration_s, rng)


class MapScene:
    """ProbeSimulator on ``world_map``; pose_at(t_s) -> (3,) [m, m, rad] gives the robot pose."""

    def __init__(self, world_map: Any, pose_at: Callable[[float], np.ndarray],
                 physics: Any = None) -> None:  # fmt: skip
        from raspectloc_common.sim.probe import ProbePhysicsParams, ProbeSimulator

        self._sim_cls = ProbeSimulator
        self.map = world_map
        self.physics = physics or ProbePhysicsParams()
        self.pose_at = pose_at
        self.wavenumbers = np.asarray(world_map.axis.wavenumbers)
        self._sims: dict[tuple[float, float], Any] = {}

    def counts(self, t_s, bearing, integration_s, power_mw, rng):
        if power_mw <= 0:
            return _dark(self.wavenumbers.size, integration_s, rng)
        from dataclasses import replace

        key = (integration_s, power_mw)
        if key not in self._sims:
            prm = replace(self.physics, integration_time_s=integration_s,
                          laser_power_w=power_mw * 1e-3)  # fmt: skip
            self._sims = {key: self._sim_cls(self.map, prm)}  # one setting at a time
        pose = np.asarray(self.pose_at(t_s), dtype=np.float64)[None, :]
        row = self._sims[key].read(pose, np.array([bearing]), rng).spectra[0]
        return _dark(row.size, integration_s, rng) if np.isnan(row).any() else row


def calibrate(wavenumbers: np.ndarray, excitation_nm: float, degree: int = 3) -> tuple[float, ...]:
    """Coefficients c (ascending) of lambda(p) = sum c_k p^k [nm] fitting pixel p's shift."""
    lam = 1e7 / (1e7 / excitation_nm - np.asarray(wavenumbers, dtype=np.float64))
    p = np.arange(lam.size, dtype=np.float64)
    return tuple(float(c) for c in np.polynomial.polynomial.polyfit(p, lam, degree))


class ProbeEmulator:
    """The emulated instrument (see the module docstring). ``start()`` then ``slave_path``."""

    def __init__(self, params: EmulatorParams | None = None, scene: Scene | None = None,
                 link: str | os.PathLike[str] | None = None) -> None:  # fmt: skip
        self.params = params or EmulatorParams()
        self.scene = scene or SyntheticScene(seed=self.params.seed)
        self.link = Path(link) if link else None
        self._rng = np.random.default_rng(self.params.seed)
        self._coeffs = calibrate(self.scene.wavenumbers, self.params.excitation_nm)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._fds: tuple[int, int] | None = None
        self._slave_path = ""
        self._decoder = sp.FrameDecoder()
        self._t0 = time.monotonic()
        # Device state (loop thread; faults set under the lock).
        self.integration_us = 10_000
        self.power_mw = 0.0
        self.laser_on = False
        self.interlock_closed = True
        self.watchdog_tripped = False
        self.watchdog_trips = 0
        self.acquisitions = 0
        self.commands: list[tuple[sp.MsgType, Any]] = []
        """Every command processed, (type, message), in order (for tests)."""
        self._pending: tuple[int, int, float, bool] | None = None  # (seq, acq id, due, laser)
        self._last_rx = time.monotonic()
        self._crc_faults = 0
        self._garbage = 0
        self._stall_until = 0.0
        self._disconnect_s: float | None = None
        self._naks: dict[int, list[int]] = {}

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> ProbeEmulator:
        self._open_pty()
        self._thread = threading.Thread(target=self._run, name="probe-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self._close_pty()
        if self.link is not None and self.link.is_symlink():
            self.link.unlink(missing_ok=True)

    def __enter__(self) -> ProbeEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def slave_path(self) -> str:
        """The current pty slave device (changes on each ``disconnect``)."""
        with self._lock:
            return self._slave_path

    @property
    def port(self) -> str:
        """What a host should open: ``link`` if given, else ``slave_path``."""
        return str(self.link) if self.link else self.slave_path

    def device_time_us(self) -> int:
        elapsed = time.monotonic() - self._t0
        return int(elapsed * 1e6 * (1.0 + self.params.clock_drift_ppm * 1e-6))

    # ------------------------------------------------------------------ faults
    def inject_crc_errors(self, n: int = 1) -> None:
        """Corrupt the CRC of the next ``n`` frames sent."""
        with self._lock:
            self._crc_faults += n

    def inject_garbage(self, n: int = 64) -> None:
        """Send ``n`` random bytes (with stray sync bytes) before the next frame."""
        with self._lock:
            self._garbage += n

    def stall(self, seconds: float) -> None:
        """Ignore the host (read and drop, answer nothing) for ``seconds``."""
        with self._lock:
            self._stall_until = time.monotonic() + seconds

    def disconnect(self, down_s: float = 0.3) -> None:
        """Unplug: close the pty, and open a new pair after ``down_s``."""
        with self._lock:
            self._disconnect_s = down_s

    def inject_nak(self, command: int, code: int = sp.ErrorCode.INTERNAL, count: int = 1) -> None:
        """Refuse the next ``count`` commands of type ``command`` with ``code``."""
        with self._lock:
            self._naks.setdefault(int(command), []).extend([int(code)] * count)

    def set_interlock(self, closed: bool) -> None:
        """Open (False) forces the laser off at once."""
        with self._lock:
            self.interlock_closed = closed
            if not closed:
                self.laser_on = False

    def force_laser_on(self) -> None:
        with self._lock:
            self.power_mw = self.power_mw or 100.0
            self.laser_on = True
            self._last_rx = time.monotonic()

    # ------------------------------------------------------------------ pty
    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo or line discipline before the host configures the port
        os.set_blocking(master, False)
        path = os.ttyname(slave)
        with self._lock:
            self._fds, self._slave_path = (master, slave), path
        self._decoder.reset()
        if self.link is not None:
            tmp = self.link.with_name(self.link.name + ".tmp")
            tmp.unlink(missing_ok=True)
            tmp.symlink_to(path)
            tmp.replace(self.link)  # atomic: a host never sees the link missing
        log.info("emulator on %s", path)

    def _close_pty(self) -> None:
        with self._lock:
            fds, self._fds = self._fds, None
        for fd in fds or ():
            os.close(fd)

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                if self._disconnect_s is not None:
                    self._unplug()
                    continue
                self._step()
        except Exception:  # the emulator thread must say why it died
            log.exception("emulator loop failed")

    def _unplug(self) -> None:
        with self._lock:
            down, self._disconnect_s = self._disconnect_s, None
            self._pending = None
        self._close_pty()
        log.info("emulator: unplugged for %.2f s", down)
        self._stop.wait(down or 0.0)
        if not self._stop.is_set():
            self._open_pty()

    def _step(self) -> None:
        master = self._fds[0] if self._fds else None
        if master is None:
            self._stop.wait(0.01)
            return
        ready, _, _ = select.select([master], [], [], 0.002)
        data = b""
        if ready:
            try:
                data = os.read(master, 65536)
            except OSError as err:  # EIO: no host has the slave open
                if err.errno not in (errno.EIO, errno.EAGAIN):
                    raise
        now = time.monotonic()
        if now < self._stall_until:
            self._check_watchdog(now)
            return
        for frame in self._decoder.feed(data):
            self._last_rx = now
            self._handle(frame)
        self._finish_acquisition(now)
        self._check_watchdog(now)

    def _check_watchdog(self, now: float) -> None:
        if self.laser_on and (now - self._last_rx) * 1e3 > self.params.watchdog_ms:
            with self._lock:
                self.laser_on = False
            self.watchdog_tripped = True
            self.watchdog_trips += 1
            log.warning("emulator: watchdog: no frame for %.0f ms, laser off",
                        self.params.watchdog_ms)  # fmt: skip

    def _send(self, msg: Any, seq: int) -> None:
        frame = bytearray(sp.encode(msg, seq))
        with self._lock:
            garbage, self._garbage = self._garbage, 0
            corrupt = self._crc_faults > 0
            self._crc_faults -= int(corrupt)
            fds = self._fds
        if corrupt:
            frame[-1] ^= 0x5A
        if garbage:
            noise = self._rng.integers(0, 256, garbage, dtype=np.uint8).tobytes()
            frame[:0] = noise[: garbage // 2] + b"\xaa\x55\x01" + noise[garbage // 2 :]
        try:
            if fds:
                os.write(fds[0], bytes(frame))
        except OSError as err:  # host gone or not reading: a real UART drops too
            log.debug("emulator: write dropped (%s)", err)

    # ------------------------------------------------------------------ commands
    def _handle(self, frame: sp.Frame) -> None:
        try:
            msg = sp.decode(frame)
        except sp.ProtocolError as err:
            self._send(sp.Nak(frame.type, sp.ErrorCode.BAD_PAYLOAD, str(err)[:60]), frame.seq)
            return
        if frame.type >= sp.MsgType.ACK:
            self._send(sp.Nak(frame.type, sp.ErrorCode.UNKNOWN_COMMAND), frame.seq)
            return
        self.commands.append((frame.type, msg))
        with self._lock:
            queue = self._naks.get(int(frame.type))
            code = queue.pop(0) if queue else None
        if code is not None:
            self._send(sp.Nak(frame.type, code, "injected"), frame.seq)
            return
        reply = self._reply(frame.type, msg, frame.seq)
        if reply is not None:
            self._send(reply, frame.seq)

    def _bits(self) -> int:
        bits = sp.LaserBits(0)
        if self.laser_on:
            bits |= sp.LaserBits.EMITTING
        if self.interlock_closed:
            bits |= sp.LaserBits.INTERLOCK_CLOSED
        if self.watchdog_tripped:
            bits |= sp.LaserBits.WATCHDOG_TRIPPED
        return int(bits)

    def _reply(self, t: sp.MsgType, msg: Any, seq: int) -> Any:
        p = self.params
        nak = sp.Nak
        if t is sp.MsgType.HELLO:
            return sp.Info(p.model, p.serial_number, p.firmware, self.scene.wavenumbers.size,
                           p.pixel_bytes, p.excitation_nm, self._coeffs, p.min_integration_us,
                           p.max_integration_us, p.max_laser_power_mw)  # fmt: skip
        if t is sp.MsgType.GET_STATUS:
            return self._status()
        if t is sp.MsgType.ABORT:
            self._pending = None
            return sp.Ack(t)
        if t is sp.MsgType.LASER_ENABLE:
            return self._laser_enable(msg.enable)
        if self._pending is not None:
            return nak(t, sp.ErrorCode.BUSY, "acquisition in progress")
        if t is sp.MsgType.SET_INTEGRATION:
            if not p.min_integration_us <= msg.integration_us <= p.max_integration_us:
                return nak(t, sp.ErrorCode.OUT_OF_RANGE, f"{msg.integration_us} us")
            self.integration_us = msg.integration_us
            return sp.Ack(t, self.integration_us)
        if t is sp.MsgType.SET_LASER_POWER:
            if not (math.isfinite(msg.power_mw) and 0 <= msg.power_mw <= p.max_laser_power_mw):
                return nak(t, sp.ErrorCode.OUT_OF_RANGE, f"{msg.power_mw} mW")
            with self._lock:
                self.power_mw = float(msg.power_mw)
                self.laser_on = self.laser_on and self.power_mw > 0
            return sp.Ack(t, int(round(self.power_mw * 1e3)))
        # ACQUIRE
        self.acquisitions += 1
        due = time.monotonic() + self.integration_us * 1e-6
        self._pending = (seq, self.acquisitions, due, self.laser_on)
        return sp.Ack(t, self.acquisitions)

    def _laser_enable(self, enable: bool) -> Any:
        t = sp.MsgType.LASER_ENABLE
        with self._lock:
            if not enable:
                self.laser_on = False
            elif not self.interlock_closed:
                return sp.Nak(t, sp.ErrorCode.INTERLOCK_OPEN, "interlock open")
            elif self.power_mw <= 0:
                return sp.Nak(t, sp.ErrorCode.NOT_READY, "laser power set point is 0")
            else:
                self.laser_on = True
                self.watchdog_tripped = False
        return sp.Ack(t, self._bits())

    def _status(self) -> sp.Status:
        return sp.Status(self._pending is not None, self._bits(), 0, self.device_time_us(),
                         self.params.detector_temp_c, self.integration_us, self.power_mw,
                         self.acquisitions, self.watchdog_trips,
                         self._decoder.counters.crc_errors)  # fmt: skip

    def _finish_acquisition(self, now: float) -> None:
        if self._pending is None or now < self._pending[2]:
            return
        seq, acq, _, laser_at_start = self._pending
        self._pending = None
        lit = laser_at_start and self.laser_on  # emitting for the whole integration
        k = (acq - 1) % self.params.bearings
        bearing = -math.pi + 2 * math.pi * k / self.params.bearings
        t_s = self.device_time_us() * 1e-6
        counts = self.scene.counts(t_s, bearing, self.integration_us * 1e-6,
                                   self.power_mw if lit else 0.0, self._rng)  # fmt: skip
        full = 65535 if self.params.pixel_bytes == 2 else 2**32 - 1
        counts = np.clip(np.rint(counts), 0, full)
        bits = self._bits() & ~int(sp.LaserBits.EMITTING)
        bits |= int(sp.LaserBits.EMITTING) if lit else 0
        bits |= int(sp.LaserBits.SATURATED) if counts.max() >= full else 0
        dtype = np.uint16 if self.params.pixel_bytes == 2 else np.uint32
        self._send(sp.Spectrum(acq, self.device_time_us(), self.integration_us,
                               self.power_mw if lit else 0.0, self.params.detector_temp_c,
                               bearing, bits, counts.astype(dtype)), seq)  # fmt: skip
