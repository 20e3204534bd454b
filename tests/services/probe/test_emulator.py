"""The emulated head: its safety rules at the protocol level, the map physics and the CLI."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import serial

from raspectloc_common.material_map import MaterialMap
from services.probe import serial_protocol as sp
from services.probe.drivers import DriverContext, SimClock
from services.probe.emulator import EmulatorParams, MapScene, ProbeEmulator
from services.probe.serial_driver import SerialProbeDriver, SerialProbeParams

ROOT = Path(__file__).resolve().parents[3]
HOTEL = ROOT / "maps" / "hotel"


class Host:
    """A bare pyserial host speaking frames to the emulator."""

    def __init__(self, port: str) -> None:
        self.port = serial.serial_for_url(port, timeout=0.05)
        self.decoder = sp.FrameDecoder()
        self.seq = 0

    def ask(self, msg, raw: bytes | None = None, timeout: float = 1.0):
        self.seq += 1
        self.port.write(raw if raw is not None else sp.encode(msg, self.seq))
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for frame in self.decoder.feed(self.port.read(4096)):
                return sp.decode(frame)
        raise AssertionError(f"no reply to {msg}")

    def close(self) -> None:
        self.port.close()


@pytest.fixture
def host():
    emu = ProbeEmulator(EmulatorParams(watchdog_ms=2000.0)).start()
    h = Host(emu.slave_path)
    yield emu, h
    h.close()
    emu.stop()


def test_malformed_enable_is_refused_and_laser_stays_off(host):
    emu, h = host
    assert isinstance(h.ask(sp.SetLaserPower(100.0)), sp.Ack)
    body = bytes([sp.VERSION, sp.MsgType.LASER_ENABLE, 9, 0, 1, 0, 0xFF])  # value 255, not 1
    raw = sp.SYNC + body + sp.CRC.pack(sp.crc16_ccitt_false(body))
    nak = h.ask(None, raw=raw)
    assert isinstance(nak, sp.Nak) and nak.code == sp.ErrorCode.BAD_PAYLOAD
    bad_crc = bytearray(sp.encode(sp.LaserEnable(True), 10))
    bad_crc[-1] ^= 1
    h.port.write(bytes(bad_crc))  # a corrupt enable is not even seen
    assert isinstance(h.ask(sp.GetStatus()), sp.Status)
    assert not emu.laser_on


def test_enable_needs_power_and_closed_interlock(host):
    emu, h = host
    nak = h.ask(sp.LaserEnable(True))
    assert isinstance(nak, sp.Nak) and nak.code == sp.ErrorCode.NOT_READY
    h.ask(sp.SetLaserPower(50.0))
    emu.set_interlock(False)
    assert h.ask(sp.LaserEnable(True)).code == sp.ErrorCode.INTERLOCK_OPEN
    emu.set_interlock(True)
    ack = h.ask(sp.LaserEnable(True))
    assert ack.arg & sp.LaserBits.EMITTING and emu.laser_on
    emu.set_interlock(False)  # opening the interlock cuts the laser at once
    assert not emu.laser_on


def test_limits_and_busy(host):
    emu, h = host
    assert h.ask(sp.SetIntegration(10)).code == sp.ErrorCode.OUT_OF_RANGE
    assert h.ask(sp.SetLaserPower(float("nan"))).code == sp.ErrorCode.OUT_OF_RANGE
    assert h.ask(sp.SetIntegration(500_000)).arg == 500_000
    assert isinstance(h.ask(sp.Acquire()), sp.Ack)
    assert h.ask(sp.SetIntegration(10_000)).code == sp.ErrorCode.BUSY
    assert h.ask(sp.Abort()) == sp.Ack(sp.MsgType.ABORT)
    assert not h.ask(sp.GetStatus()).busy


def test_uint32_pixels(tmp_path):
    with ProbeEmulator(EmulatorParams(pixel_bytes=4)) as emu:
        params = SerialProbeParams(port=emu.slave_path, readings_per_scan=2,
                                   integration_time_s=0.005)  # fmt: skip
        drv = SerialProbeDriver(params, DriverContext(SimClock()))
        try:
            assert drv.wait_up(5.0)
            chunk = None
            while chunk is None:
                chunk = drv.read(1.0)
            assert chunk.scan.spectra.shape == (2, 512)
        finally:
            drv.close()


@pytest.mark.skipif(not HOTEL.is_dir(), reason="maps/hotel not in this checkout")
def test_map_scene_spectra_match_the_material_hit():
    world = MaterialMap.load(HOTEL)
    pose = np.array([2.0, 7.5, 0.0])
    scene = MapScene(world, lambda _t: pose)
    with ProbeEmulator(EmulatorParams(bearings=8), scene) as emu:
        params = SerialProbeParams(port=emu.slave_path, readings_per_scan=8,
                                   integration_time_s=0.01, axis_map=str(HOTEL))  # fmt: skip
        drv = SerialProbeDriver(params, DriverContext(SimClock()))
        try:
            assert drv.wait_up(5.0)
            drv.arm_laser()
            scan, deadline = None, time.monotonic() + 5.0
            while scan is None or not scan.has_spectrum.all():  # first scan after arming
                assert time.monotonic() < deadline, "no lit scan"
                chunk = drv.read(0.5)
                scan = chunk.scan if chunk is not None else scan
        finally:
            drv.close()
    assert scan.axis.same_as(world.axis)
    hits = world.cast_rays(np.tile(pose[:2], (8, 1)), pose[2] + scan.bearings, 12.0)
    lib = np.asarray(world.spectra)
    matched = 0
    for row, material in zip(scan.spectra, hits.material, strict=True):
        if material < 0 or not np.isfinite(lib[material]).all():
            continue
        corr = [np.corrcoef(np.diff(row), np.diff(spec))[0, 1] for spec in lib]
        matched += int(np.argmax(corr) == material)
    assert matched >= 5, matched
    assert (hits.material >= 0).sum() >= 6  # the pose sees materials in most directions


def test_cli_prints_the_pty_path_and_stops_on_sigint(tmp_path):
    link = tmp_path / "probe"
    env = os.environ | {"PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "probe-emulator", "--pty", "--link", str(link)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env,
    )  # fmt: skip
    try:
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/pts/") and os.path.realpath(link) == path
        h = Host(str(link))
        try:
            info = h.ask(sp.Hello(), timeout=5.0)
        finally:
            h.close()
        assert isinstance(info, sp.Info) and info.pixel_count == 512
        proc.send_signal(signal.SIGINT)
        assert proc.wait(10) == 0
        assert not link.is_symlink()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
