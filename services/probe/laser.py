"""Laser control for spectrometers that have none of their own, and the integrated kind.

One interface (``LaserControl``) whatever switches the laser, so the spectrometer driver applies
the same safety rules to every set-up: off at start, off on every error and exit path, off
confirmed by reading the state back (never by writing 0 % power), on only through the driver's
``arm_laser`` with the interlock closed.

Kinds (the ``laser:`` section, ``LaserParams.kind``):

- ``integrated``: the spectrometer's own laser (Wasatch), through the backend's
  ``set_laser_*`` calls (``IntegratedLaser``).
- ``none``: nothing to switch (a laser outside our control, or none). Readings are reported as
  taken with ``assumed_power_mw`` (0 by default: the localiser then takes no material evidence
  from them, which is what an unknown laser state deserves).
- ``serial``: a laser driver with a serial (or TTL-through-USB-serial) enable: text commands
  configured in ``SerialLaserParams`` (``SerialLaser``).
- ``gpio``: an enable line (and optionally an interlock input) on a board's GPIO through
  libgpiod's Python binding ``gpiod`` (v2 API: ``request_lines``; ``GpioLaser``).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

from raspectloc_common.errors import DriverError

log = logging.getLogger(__name__)

__all__ = [
    "GpioLaser",
    "GpioLaserParams",
    "IntegratedLaser",
    "LaserControl",
    "LaserParams",
    "NoLaser",
    "SerialLaser",
    "SerialLaserParams",
    "open_laser",
]


class LaserControl(Protocol):
    """What switches the laser. Calls come from the driver's acquisition thread only."""

    name: str
    controllable: bool
    """False for ``none``: nothing can be switched (and arming is refused)."""

    def set_power_mw(self, power_mw: float) -> None:
        """The power set point [mW] (does not switch the laser on)."""
        ...

    def enable(self, on: bool) -> None:
        """Switch; switching off is confirmed by reading the state back (DriverError if the
        laser still reads on)."""
        ...

    def is_on(self) -> bool:
        """The laser's state as the hardware reports it (False when it cannot say and was
        never switched on)."""
        ...

    def interlock_closed(self) -> bool | None:
        """Whether the laser may fire; None when there is no interlock signal."""
        ...

    def power_mw(self) -> float:
        """The power the readings are taken with while on [mW]."""
        ...

    def close(self) -> None:
        """Off (confirmed where possible), then release. Idempotent; logs instead of raising."""
        ...


@dataclass(frozen=True)
class SerialLaserParams:
    """A laser driver commanded by text lines on a serial port."""

    port: str = ""
    """Serial device or pyserial URL (required)."""
    baudrate: int = 9600
    """Line speed [Bd]."""
    on_command: str = "EN 1"
    """Switches the laser on (a line, eol appended)."""
    off_command: str = "EN 0"
    """Switches the laser off."""
    query_command: str = "EN?"
    """Asks for the state; the reply is compared with on_reply / off_reply."""
    on_reply: str = "1"
    """The query's reply while the laser is on."""
    off_reply: str = "0"
    """The query's reply while the laser is off."""
    power_command: str = ""
    """Sets the power, '{mw}' replaced by the value (e.g. 'P {mw:.1f}'); empty: not supported."""
    interlock_command: str = ""
    """Asks for the interlock; the reply 'interlock_closed_reply' means closed; empty: none."""
    interlock_closed_reply: str = "1"
    """The interlock query's reply while the interlock is closed."""
    eol: str = "\n"
    """Line ending sent after each command."""
    timeout_s: float = 0.5
    """Wait for a reply [s]."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.timeout_s) and self.timeout_s > 0):
            raise ValueError(f"timeout_s: must be finite and > 0, got {self.timeout_s}")
        for name in ("on_command", "off_command", "query_command", "on_reply", "off_reply"):
            if not getattr(self, name):
                raise ValueError(f"{name}: must not be empty (the laser state must be checked)")


@dataclass(frozen=True)
class GpioLaserParams:
    """An enable line (and an optional interlock input) on a GPIO chip."""

    chip: str = "/dev/gpiochip0"
    """The GPIO chip device."""
    enable_line: int = -1
    """Line offset of the laser enable output (required)."""
    active_low: bool = False
    """The enable is active low."""
    interlock_line: int | None = None
    """Line offset of an interlock input (high = closed, unless interlock_active_low)."""
    interlock_active_low: bool = False
    """The interlock input reads low when closed."""

    def __post_init__(self) -> None:
        if self.enable_line < 0:
            raise ValueError(f"enable_line: required (a line offset >= 0), got {self.enable_line}")
        if self.interlock_line is not None and self.interlock_line < 0:
            raise ValueError(f"interlock_line: must be >= 0, got {self.interlock_line}")


@dataclass(frozen=True)
class LaserParams:
    """The ``laser:`` section of a spectrometer driver."""

    kind: Literal["integrated", "none", "serial", "gpio"] = "none"
    """Who switches the laser (module docstring)."""
    power_mw: float = 100.0
    """Power set point [mW] (integrated, serial with power_command)."""
    assumed_power_mw: float = 0.0
    """kind none: the power readings are reported with [mW]; 0 = not emitting."""
    serial: SerialLaserParams = field(default_factory=SerialLaserParams)
    """kind serial: the laser driver's port and commands."""
    gpio: GpioLaserParams | None = None
    """kind gpio: the chip and lines."""

    def __post_init__(self) -> None:
        if self.kind not in ("integrated", "none", "serial", "gpio"):
            raise ValueError(f"kind: {self.kind!r} is not integrated, none, serial or gpio")
        for name in ("power_mw", "assumed_power_mw"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: must be finite and >= 0, got {value}")
        if self.kind == "serial" and not self.serial.port:
            raise ValueError("serial.port: required for kind serial")
        if self.kind == "gpio" and self.gpio is None:
            raise ValueError("gpio: required for kind gpio (chip, enable_line)")


class NoLaser:
    """kind none: nothing to switch."""

    name = "none"
    controllable = False

    def __init__(self, assumed_power_mw: float = 0.0) -> None:
        self._assumed = assumed_power_mw

    def set_power_mw(self, power_mw: float) -> None:
        pass

    def enable(self, on: bool) -> None:
        if on:
            raise DriverError("laser kind none: nothing to switch on (configure a laser section)")

    def is_on(self) -> bool:
        return self._assumed > 0

    def interlock_closed(self) -> bool | None:
        return None

    def power_mw(self) -> float:
        return self._assumed

    def close(self) -> None:
        pass


class IntegratedLaser:
    """The spectrometer's own laser (a ``spectrometer.Spectrometer`` with has_laser)."""

    name = "integrated"
    controllable = True

    def __init__(self, spectrometer: Any, power_mw: float) -> None:
        if not spectrometer.info.has_laser:
            raise DriverError(
                f"{spectrometer.info.model} {spectrometer.info.serial}: laser kind integrated, "
                "but the instrument has no laser of its own (configure kind serial, gpio or none)"
            )
        self._spec, self._power = spectrometer, power_mw

    def set_power_mw(self, power_mw: float) -> None:
        self._spec.set_laser_power_mw(power_mw)
        self._power = power_mw

    def enable(self, on: bool) -> None:
        self._spec.set_laser_enabled(on)

    def is_on(self) -> bool:
        return bool(self._spec.laser_enabled())

    def interlock_closed(self) -> bool | None:
        return self._spec.interlock_closed()

    def power_mw(self) -> float:
        return self._power

    def close(self) -> None:
        try:
            self._spec.set_laser_enabled(False)
        except Exception as err:  # unplugged: the spectrometer's close tries again
            log.warning("laser off at close: %s", err)


class SerialLaser:
    """A laser driver on a serial line (``SerialLaserParams``). ``transport``: an object with
    pyserial's ``write``, ``readline``, ``reset_input_buffer`` and ``close`` (tests pass a fake;
    default: ``serial.serial_for_url``)."""

    name = "serial"
    controllable = True

    def __init__(self, params: SerialLaserParams, power_mw: float, transport: Any = None) -> None:
        self.params, self._power = params, power_mw
        if transport is None:
            import serial

            try:
                transport = serial.serial_for_url(
                    params.port, baudrate=params.baudrate, timeout=params.timeout_s
                )
            except serial.SerialException as err:
                raise DriverError(f"laser {params.port}: cannot open: {err}") from err
        self._port = transport
        self._lock = threading.Lock()
        self._closed = False

    def _ask(self, command: str, reply: bool) -> str:
        p = self.params
        with self._lock:
            try:
                self._port.reset_input_buffer()
                self._port.write((command + p.eol).encode())
                if not reply:
                    return ""
                deadline = time.monotonic() + p.timeout_s
                line = b""
                while not line and time.monotonic() < deadline:
                    line = self._port.readline()
            except Exception as err:  # SerialException, OSError on unplug
                raise DriverError(f"laser {p.port}: {command!r} failed: {err}") from err
        if not line:
            raise DriverError(f"laser {p.port}: no reply to {command!r} in {p.timeout_s} s")
        return line.decode(errors="replace").strip()

    def set_power_mw(self, power_mw: float) -> None:
        if self.params.power_command:
            self._ask(self.params.power_command.format(mw=power_mw), reply=False)
        self._power = power_mw

    def enable(self, on: bool) -> None:
        p = self.params
        self._ask(p.on_command if on else p.off_command, reply=False)
        state = self._ask(p.query_command, reply=True)
        if not on and state != p.off_reply:
            raise DriverError(f"laser {p.port}: still on after {p.off_command!r} (reads {state!r})")
        if on and state != p.on_reply:
            raise DriverError(f"laser {p.port}: did not switch on (reads {state!r})")

    def is_on(self) -> bool:
        return self._ask(self.params.query_command, reply=True) == self.params.on_reply

    def interlock_closed(self) -> bool | None:
        p = self.params
        if not p.interlock_command:
            return None
        return self._ask(p.interlock_command, reply=True) == p.interlock_closed_reply

    def power_mw(self) -> float:
        return self._power

    def close(self) -> None:
        _off_then_release(self, self._port.close)


class GpioLaser:
    """An enable line on a GPIO chip through libgpiod's ``gpiod`` v2 binding
    (``request_lines``); the output is read back after every change."""

    name = "gpio"
    controllable = True

    def __init__(self, params: GpioLaserParams, power_mw: float) -> None:
        try:
            import gpiod
            from gpiod.line import Direction, Value
        except ImportError as err:
            raise DriverError("laser kind gpio needs libgpiod's Python binding: pip install gpiod") from err
        self.params, self._power = params, power_mw
        self._value = Value
        config = {
            params.enable_line: gpiod.LineSettings(
                direction=Direction.OUTPUT, output_value=self._level(False),
                active_low=params.active_low,
            )
        }  # fmt: skip
        if params.interlock_line is not None:
            config[params.interlock_line] = gpiod.LineSettings(
                direction=Direction.INPUT, active_low=params.interlock_active_low
            )
        try:
            self._request = gpiod.request_lines(params.chip, consumer="raspectloc-laser",
                                                config=config)  # fmt: skip
        except OSError as err:
            raise DriverError(f"laser {params.chip}: cannot request lines: {err}") from err
        self._closed = False

    def _level(self, on: bool) -> Any:
        return self._value.ACTIVE if on else self._value.INACTIVE

    def set_power_mw(self, power_mw: float) -> None:
        self._power = power_mw  # an enable line has no power control

    def enable(self, on: bool) -> None:
        line = self.params.enable_line
        try:
            self._request.set_value(line, self._level(on))
            state = self._request.get_value(line)
        except OSError as err:
            raise DriverError(f"laser {self.params.chip} line {line}: {err}") from err
        if state != self._level(on):
            raise DriverError(f"laser {self.params.chip} line {line}: reads {state} after set")

    def is_on(self) -> bool:
        return self._request.get_value(self.params.enable_line) == self._value.ACTIVE

    def interlock_closed(self) -> bool | None:
        if self.params.interlock_line is None:
            return None
        return self._request.get_value(self.params.interlock_line) == self._value.ACTIVE

    def power_mw(self) -> float:
        return self._power

    def close(self) -> None:
        _off_then_release(self, self._request.release)


def _off_then_release(laser: Any, release: Any) -> None:
    """A laser control's close: off (confirmed; logged if not), then its port released; once."""
    if laser._closed:
        return
    laser._closed = True
    try:
        laser.enable(False)
    except DriverError as err:
        log.error("laser off at close: %s", err)
    try:
        release()
    except Exception as err:  # an unplugged port
        log.debug("%s laser release: %s", laser.name, err)


def open_laser(params: LaserParams, spectrometer: Any = None, transport: Any = None) -> LaserControl:
    """The laser control ``params`` describe, switched OFF (confirmed) before it is returned."""
    if params.kind == "none":
        return NoLaser(params.assumed_power_mw)
    if params.kind == "integrated":
        laser: LaserControl = IntegratedLaser(spectrometer, params.power_mw)
    elif params.kind == "serial":
        laser = SerialLaser(params.serial, params.power_mw, transport)
    else:
        laser = GpioLaser(params.gpio, params.power_mw)
    laser.enable(False)
    laser.set_power_mw(params.power_mw)
    return laser
