"""Where each reading points: a fixed probe, or a probe on a rotation stage.

The spectrometer driver asks ``next_bearing()`` before each reading: the bearing [rad, robot
frame] the probe faces during it (for a stage: measured after the move settled, not commanded).

- ``fixed`` (``FixedPointing``): one or more probes at fixed bearings (``bearings``, from the
  mount configuration), taken in turn.
- ``stage`` (``StagePointing``): a rotation stage swept over ``[min_rad, max_rad]`` in
  ``step_rad`` steps, as a sawtooth (back to the start after the end) or a triangle (back and
  forth); ``offset_rad`` is the stage angle that faces bearing 0. Two stages:
  - ``dynamixel``: a Dynamixel X-series servo (protocol 2.0) through ``dynamixel-sdk``:
    torque enable (64), profile velocity (112), goal position (116), present position (132);
    4096 steps per turn (calls as in dynamixel-sdk 4.1.0: ``PortHandler``, ``PacketHandler(2.0)``,
    ``write1ByteTxRx`` / ``write4ByteTxRx`` -> (result, error), ``read4ByteTxRx`` -> (value,
    result, error)).
  - ``serial``: a stepper controller on a serial line speaking ``MOVE <deg>`` -> ``OK``,
    ``POS?`` -> ``POS <deg>`` and ``SPEED <deg/s>`` -> ``OK`` (one line each, '\\n').
  A move that does not reach the goal within ``tolerance_rad`` in ``settle_timeout_s`` is a
  DriverError (the driver marks itself down and retries later).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

from raspectloc_common.errors import DriverError

__all__ = ["FixedPointing", "Pointing", "PointingParams", "StageParams", "StagePointing",
           "open_pointing", "sweep"]  # fmt: skip

_DXL_TORQUE, _DXL_VELOCITY, _DXL_GOAL, _DXL_PRESENT, _DXL_STEPS = 64, 112, 116, 132, 4096


class Pointing(Protocol):
    def next_bearing(self) -> float:
        """Point at the next bearing of the pattern; the bearing actually faced [rad]."""
        ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class StageParams:
    """A rotation stage and its sweep."""

    device: Literal["dynamixel", "serial"] = "serial"
    """dynamixel (protocol 2.0 servo) or serial (MOVE/POS? stepper controller)."""
    port: str = ""
    """Serial device of the stage (required)."""
    baudrate: int = 57_600
    """Line speed of the stage [Bd]."""
    dynamixel_id: int = 1
    """The servo's id on its bus (dynamixel)."""
    min_rad: float = -math.pi / 2
    """First bearing of the sweep [rad, robot frame]."""
    max_rad: float = math.pi / 2
    """Last bearing of the sweep [rad]."""
    step_rad: float = math.radians(10.0)
    """Bearing step between readings [rad]."""
    pattern: Literal["sawtooth", "triangle"] = "triangle"
    """sawtooth: min..max then back to min; triangle: min..max..min."""
    offset_rad: float = 0.0
    """Stage angle that faces bearing 0 (robot x axis) [rad]."""
    tolerance_rad: float = math.radians(1.0)
    """A move has arrived when the measured angle is this close [rad]."""
    settle_timeout_s: float = 2.0
    """Longest wait for a move to arrive [s] (else a DriverError)."""
    speed_rad_s: float | None = None
    """Turning speed [rad/s]; None: the stage's own setting (dynamixel: profile velocity;
    serial: ``SPEED <deg/s>`` -> ``OK`` at open)."""

    def __post_init__(self) -> None:
        if self.device not in ("dynamixel", "serial"):
            raise ValueError(f"device: {self.device!r} is not dynamixel or serial")
        if not self.port:
            raise ValueError("port: required (the stage's serial device)")
        if not (self.min_rad < self.max_rad and self.step_rad > 0):
            raise ValueError("min_rad < max_rad and step_rad > 0 required")
        if self.pattern not in ("sawtooth", "triangle"):
            raise ValueError(f"pattern: {self.pattern!r} is not sawtooth or triangle")
        if not (self.settle_timeout_s > 0 and self.tolerance_rad > 0):
            raise ValueError("settle_timeout_s and tolerance_rad must be > 0")
        if self.speed_rad_s is not None and not (
            math.isfinite(self.speed_rad_s) and self.speed_rad_s > 0
        ):
            raise ValueError(f"speed_rad_s: must be finite and > 0, got {self.speed_rad_s}")


@dataclass(frozen=True)
class PointingParams:
    """The ``pointing:`` section of a spectrometer driver."""

    kind: Literal["fixed", "stage"] = "fixed"
    """fixed probes or a rotation stage."""
    bearings: tuple[float, ...] = (0.0,)
    """fixed: the probes' bearings [rad, robot frame], one reading each in turn."""
    stage: StageParams | None = None
    """kind stage: the stage and its sweep."""

    def __post_init__(self) -> None:
        if self.kind not in ("fixed", "stage"):
            raise ValueError(f"kind: {self.kind!r} is not fixed or stage")
        if self.kind == "fixed" and (
            not self.bearings or not all(math.isfinite(b) for b in self.bearings)
        ):
            raise ValueError(f"bearings: expected finite numbers, got {self.bearings!r}")
        if self.kind == "stage" and self.stage is None:
            raise ValueError("stage: required for kind stage (device, port, sweep)")


def sweep(params: StageParams) -> list[float]:
    """One period of the sweep's bearings [rad]."""
    n = int(math.floor((params.max_rad - params.min_rad) / params.step_rad + 1e-9)) + 1
    forward = [params.min_rad + i * params.step_rad for i in range(n)]
    if params.pattern == "sawtooth" or n < 3:
        return forward
    return forward + forward[-2:0:-1]


class FixedPointing:
    def __init__(self, bearings: tuple[float, ...]) -> None:
        self._bearings, self._i = tuple(bearings), 0

    def next_bearing(self) -> float:
        b = self._bearings[self._i % len(self._bearings)]
        self._i += 1
        return b

    def close(self) -> None:
        pass


class _SerialStage:
    """MOVE/POS? text protocol; ``transport`` as pyserial (write, readline, close)."""

    def __init__(self, params: StageParams, transport: Any = None) -> None:
        if transport is None:
            import serial

            try:
                transport = serial.serial_for_url(params.port, baudrate=params.baudrate,
                                                  timeout=0.2)  # fmt: skip
            except serial.SerialException as err:
                raise DriverError(f"stage {params.port}: cannot open: {err}") from err
        self._port, self._where = transport, params.port
        if params.speed_rad_s is not None:
            reply = self._line(f"SPEED {math.degrees(params.speed_rad_s):.3f}")
            if reply != "OK":
                raise DriverError(f"stage {self._where}: SPEED refused: {reply!r}")

    def _line(self, command: str) -> str:
        try:
            self._port.write((command + "\n").encode())
            reply = self._port.readline().decode(errors="replace").strip()
        except Exception as err:
            raise DriverError(f"stage {self._where}: {command!r} failed: {err}") from err
        if not reply:
            raise DriverError(f"stage {self._where}: no reply to {command!r}")
        return reply

    def move(self, angle: float) -> None:
        reply = self._line(f"MOVE {math.degrees(angle):.3f}")
        if reply != "OK":
            raise DriverError(f"stage {self._where}: MOVE refused: {reply!r}")

    def position(self) -> float:
        reply = self._line("POS?")
        parts = reply.split()
        if len(parts) != 2 or parts[0] != "POS":
            raise DriverError(f"stage {self._where}: bad POS reply {reply!r}")
        return math.radians(float(parts[1]))

    def close(self) -> None:
        try:
            self._port.close()
        except Exception:
            pass


class _DynamixelStage:
    """A Dynamixel X-series servo, protocol 2.0. ``sdk``: the ``dynamixel_sdk`` module (tests
    pass a fake with the same PortHandler / PacketHandler API)."""

    def __init__(self, params: StageParams, sdk: Any = None) -> None:
        if sdk is None:
            try:
                import dynamixel_sdk as sdk
            except ImportError as err:
                raise DriverError("stage device dynamixel needs: pip install dynamixel-sdk") from err
        self._sdk, self._id, self._where = sdk, params.dynamixel_id, params.port
        self._port = sdk.PortHandler(params.port)
        self._packet = sdk.PacketHandler(2.0)
        if not self._port.openPort() or not self._port.setBaudRate(params.baudrate):
            raise DriverError(f"stage {params.port}: cannot open at {params.baudrate} Bd")
        if params.speed_rad_s is not None:  # profile velocity, in units of 0.229 rev/min
            units = max(1, round(params.speed_rad_s * 60.0 / (2 * math.pi) / 0.229))
            self._check(self._packet.write4ByteTxRx(self._port, self._id, _DXL_VELOCITY, units),
                        "profile velocity")  # fmt: skip
        self._check(self._packet.write1ByteTxRx(self._port, self._id, _DXL_TORQUE, 1), "torque")

    def _check(self, result: tuple, what: str) -> Any:
        *value, comm, error = result
        if comm != self._sdk.COMM_SUCCESS or error != 0:
            raise DriverError(f"stage {self._where} id {self._id}: {what}: comm {comm}, error {error}")
        return value[0] if value else None

    def move(self, angle: float) -> None:
        goal = round(angle / (2 * math.pi) * _DXL_STEPS + _DXL_STEPS // 2)
        self._check(self._packet.write4ByteTxRx(self._port, self._id, _DXL_GOAL, goal), "goal")

    def position(self) -> float:
        raw = self._check(self._packet.read4ByteTxRx(self._port, self._id, _DXL_PRESENT), "position")
        return (raw - _DXL_STEPS // 2) * 2 * math.pi / _DXL_STEPS

    def close(self) -> None:
        try:
            self._packet.write1ByteTxRx(self._port, self._id, _DXL_TORQUE, 0)
            self._port.closePort()
        except Exception:
            pass


@dataclass
class StagePointing:
    """Sweeps a stage (module docstring); ``stage`` is a ``_SerialStage`` or ``_DynamixelStage``."""

    params: StageParams
    stage: Any
    _pattern: list[float] = field(default_factory=list)
    _i: int = 0

    def __post_init__(self) -> None:
        self._pattern = sweep(self.params)

    def next_bearing(self) -> float:
        p = self.params
        target = self._pattern[self._i % len(self._pattern)]
        self._i += 1
        self.stage.move(target + p.offset_rad)
        deadline = time.monotonic() + p.settle_timeout_s
        while True:
            at = self.stage.position() - p.offset_rad
            if abs(at - target) <= p.tolerance_rad:
                return at
            if time.monotonic() >= deadline:
                raise DriverError(
                    f"stage {p.port}: at {math.degrees(at):.1f} deg, not {math.degrees(target):.1f}"
                    f" deg after {p.settle_timeout_s} s"
                )
            time.sleep(0.01)

    def close(self) -> None:
        self.stage.close()


def open_pointing(params: PointingParams, transport: Any = None) -> Pointing:
    """The pointing ``params`` describe (``transport``: a fake port or sdk for tests)."""
    if params.kind == "fixed":
        return FixedPointing(params.bearings)
    stage_params = params.stage
    if stage_params.device == "serial":
        stage = _SerialStage(stage_params, transport)
    else:
        stage = _DynamixelStage(stage_params, transport)
    return StagePointing(stage_params, stage)
