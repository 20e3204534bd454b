"""Laser controls (none, serial, gpio) and pointing (fixed, serial stage, Dynamixel) against fakes
of the hardware they talk to: a serial port that answers like a laser driver or a stepper, a
gpiod v2 module, a dynamixel_sdk module."""

from __future__ import annotations

import math
import sys
import types

import pytest

from raspectloc_common.errors import DriverError
from services.probe.laser import (
    GpioLaserParams,
    LaserParams,
    NoLaser,
    SerialLaserParams,
    open_laser,
)
from services.probe.pointing import PointingParams, StageParams, open_pointing, sweep


class FakeLaserPort:
    """A laser driver on a serial line: EN 1 / EN 0 / EN? / P <mW> / IL?."""

    def __init__(self, stuck_on: bool = False) -> None:
        self.on, self.interlock, self.stuck_on = False, True, stuck_on
        self.written: list[str] = []
        self._reply = b""
        self.closed = False

    def reset_input_buffer(self) -> None:
        self._reply = b""

    def write(self, data: bytes) -> None:
        line = data.decode().strip()
        self.written.append(line)
        if line == "EN 1":
            self.on = True
        elif line == "EN 0" and not self.stuck_on:
            self.on = False
        elif line == "EN?":
            self._reply = b"1\n" if self.on else b"0\n"
        elif line == "IL?":
            self._reply = b"1\n" if self.interlock else b"0\n"

    def readline(self) -> bytes:
        reply, self._reply = self._reply, b""
        return reply

    def close(self) -> None:
        self.closed = True


def _serial_params(**kw):
    return LaserParams(kind="serial", power_mw=50.0, serial=SerialLaserParams(
        port="loop://", power_command="P {mw:.1f}", interlock_command="IL?", **kw))  # fmt: skip


def test_serial_laser_is_off_when_opened_and_confirms_every_switch():
    port = FakeLaserPort()
    port.on = True  # left on by someone else
    laser = open_laser(_serial_params(), transport=port)
    assert not port.on and port.written[:2] == ["EN 0", "EN?"] and "P 50.0" in port.written
    laser.enable(True)
    assert port.on and laser.is_on() and laser.interlock_closed() is True
    port.interlock = False
    assert laser.interlock_closed() is False
    laser.close()
    assert not port.on and port.closed and port.written[-2:] == ["EN 0", "EN?"]


def test_a_laser_that_stays_on_is_an_error_not_silence():
    port = FakeLaserPort(stuck_on=True)
    port.on = True
    with pytest.raises(DriverError, match="still on after 'EN 0'"):
        open_laser(_serial_params(), transport=port)


def test_serial_laser_without_reply_times_out():
    class Mute(FakeLaserPort):
        def readline(self) -> bytes:
            return b""

    with pytest.raises(DriverError, match="no reply to 'EN\\?'"):
        open_laser(LaserParams(kind="serial", serial=SerialLaserParams(port="x", timeout_s=0.05)),
                   transport=Mute())  # fmt: skip


def test_no_laser_cannot_be_switched_on():
    laser = open_laser(LaserParams(kind="none"))
    assert isinstance(laser, NoLaser) and not laser.controllable and not laser.is_on()
    with pytest.raises(DriverError, match="nothing to switch on"):
        laser.enable(True)
    assert open_laser(LaserParams(kind="none", assumed_power_mw=30.0)).power_mw() == 30.0


def _fake_gpiod(monkeypatch):
    """A gpiod v2 stand-in: request_lines -> a request with set_value / get_value / release."""
    line = types.ModuleType("gpiod.line")

    class Direction:
        INPUT, OUTPUT = "input", "output"

    class Value:
        INACTIVE, ACTIVE = 0, 1

    line.Direction, line.Value = Direction, Value
    gpiod = types.ModuleType("gpiod")
    gpiod.line = line
    state = {"values": {}, "released": False, "config": None}

    class LineSettings:
        def __init__(self, direction=None, output_value=None, active_low=False):
            self.direction, self.output_value, self.active_low = direction, output_value, active_low

    class Request:
        def set_value(self, offset, value):
            state["values"][offset] = value

        def get_value(self, offset):
            return state["values"].get(offset, Value.INACTIVE)

        def release(self):
            state["released"] = True

    def request_lines(path, consumer, config):
        state["config"] = (path, consumer, config)
        for offset, s in config.items():
            if s.direction == Direction.OUTPUT:
                state["values"][offset] = s.output_value
        return Request()

    gpiod.LineSettings, gpiod.request_lines = LineSettings, request_lines
    monkeypatch.setitem(sys.modules, "gpiod", gpiod)
    monkeypatch.setitem(sys.modules, "gpiod.line", line)
    return state


def test_gpio_laser_requests_its_line_off_and_reads_it_back(monkeypatch):
    state = _fake_gpiod(monkeypatch)
    params = LaserParams(kind="gpio", gpio=GpioLaserParams(chip="/dev/gpiochip3", enable_line=17,
                                                            interlock_line=27))  # fmt: skip
    laser = open_laser(params)
    path, consumer, config = state["config"]
    assert path == "/dev/gpiochip3" and config[17].output_value == 0  # requested inactive
    assert state["values"][17] == 0 and laser.interlock_closed() is False  # input low = open
    state["values"][27] = 1
    assert laser.interlock_closed() is True
    laser.enable(True)
    assert state["values"][17] == 1 and laser.is_on()
    laser.close()
    assert state["values"][17] == 0 and state["released"]


def test_laser_section_errors_name_the_field():
    with pytest.raises(ValueError, match="serial.port"):
        LaserParams(kind="serial")
    with pytest.raises(ValueError, match="gpio: required"):
        LaserParams(kind="gpio")
    with pytest.raises(ValueError, match="enable_line"):
        GpioLaserParams()
    with pytest.raises(ValueError, match="kind"):
        LaserParams(kind="laser")


# ---------------------------------------------------------------- pointing


class FakeStagePort:
    """A stepper on a serial line: MOVE <deg> -> OK, POS? -> POS <deg> (arrives at once)."""

    def __init__(self, lag: float = 0.0) -> None:
        self.angle, self.lag, self.speed = 0.0, lag, None
        self._reply = b""
        self.written: list[str] = []

    def write(self, data: bytes) -> None:
        line = data.decode().strip()
        self.written.append(line)
        if line.startswith("SPEED "):
            self.speed = float(line.split()[1])
            self._reply = b"OK\n"
        elif line.startswith("MOVE "):
            self.angle = float(line.split()[1]) + self.lag
            self._reply = b"OK\n"
        elif line == "POS?":
            self._reply = f"POS {self.angle:.3f}\n".encode()

    def readline(self) -> bytes:
        reply, self._reply = self._reply, b""
        return reply

    def close(self) -> None:
        pass


def test_sweep_patterns():
    p = StageParams(port="x", min_rad=0.0, max_rad=math.radians(30), step_rad=math.radians(10))
    assert [round(math.degrees(b)) for b in sweep(p)] == [0, 10, 20, 30, 20, 10]
    saw = StageParams(port="x", min_rad=0.0, max_rad=math.radians(30), step_rad=math.radians(10),
                      pattern="sawtooth")  # fmt: skip
    assert [round(math.degrees(b)) for b in sweep(saw)] == [0, 10, 20, 30]


def test_fixed_probes_take_turns():
    pointing = open_pointing(PointingParams(bearings=(0.0, math.pi / 2)))
    assert [pointing.next_bearing() for _ in range(3)] == [0.0, math.pi / 2, 0.0]


def test_serial_stage_reports_the_measured_bearing_and_a_stall():
    port = FakeStagePort()
    stage = StageParams(port="x", min_rad=-0.2, max_rad=0.2, step_rad=0.2, offset_rad=0.1,
                        speed_rad_s=math.radians(90.0))  # fmt: skip
    pointing = open_pointing(PointingParams(kind="stage", stage=stage), transport=port)
    assert port.written[0] == "SPEED 90.000" and port.speed == 90.0
    got = [pointing.next_bearing() for _ in range(4)]
    assert got == pytest.approx([-0.2, 0.0, 0.2, 0.0], abs=1e-4)
    assert port.written[1] == f"MOVE {math.degrees(-0.2 + 0.1):.3f}"  # offset applied
    stuck = open_pointing(PointingParams(kind="stage", stage=StageParams(
        port="x", settle_timeout_s=0.05)), transport=FakeStagePort(lag=5.0))  # fmt: skip
    with pytest.raises(DriverError, match="not -90.0 deg after 0.05 s"):
        stuck.next_bearing()


def test_dynamixel_stage_speaks_protocol_2_registers():
    calls = []

    class Port:
        def __init__(self, name):
            calls.append(("port", name))

        def openPort(self):  # noqa: N802 (dynamixel_sdk's names)
            return True

        def setBaudRate(self, baud):  # noqa: N802
            calls.append(("baud", baud))
            return True

        def closePort(self):  # noqa: N802
            calls.append(("close",))

    class Packet:
        position = 2048

        def __init__(self, version):
            calls.append(("protocol", version))

        def write1ByteTxRx(self, port, dxl_id, address, value):  # noqa: N802
            calls.append(("w1", dxl_id, address, value))
            return 0, 0

        def write4ByteTxRx(self, port, dxl_id, address, value):  # noqa: N802
            calls.append(("w4", dxl_id, address, value))
            if address == 116:  # goal position: the fake servo arrives at once
                Packet.position = value
            return 0, 0

        def read4ByteTxRx(self, port, dxl_id, address):  # noqa: N802
            return Packet.position, 0, 0

    sdk = types.SimpleNamespace(PortHandler=Port, PacketHandler=Packet, COMM_SUCCESS=0)
    stage = StageParams(device="dynamixel", port="/dev/ttyUSB1", dynamixel_id=3, min_rad=0.0,
                        max_rad=math.pi / 2, step_rad=math.pi / 2,
                        speed_rad_s=2 * math.pi * 0.229 * 10 / 60)  # 10 units  # fmt: skip
    pointing = open_pointing(PointingParams(kind="stage", stage=stage), transport=sdk)
    assert pointing.next_bearing() == pytest.approx(0.0)
    assert pointing.next_bearing() == pytest.approx(math.pi / 2, abs=2e-3)
    assert ("protocol", 2.0) in calls and ("w1", 3, 64, 1) in calls  # torque on
    assert ("w4", 3, 112, 10) in calls  # profile velocity, before the first goal
    assert ("w4", 3, 116, 2048 + 1024) in calls  # a quarter turn from the centre
    pointing.close()
    assert ("w1", 3, 64, 0) in calls and ("close",) in calls
