"""The serial driver against the emulated head through a real pty (faults, safety, time)."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from raspectloc_common.errors import DriverError
from raspectloc_common.messages import ErrorReply, ProbeConfigReply, ProbeConfigRequest
from services.probe import serial_protocol as sp
from services.probe.drivers import DriverContext, ProbeDriver, SimClock
from services.probe.emulator import EmulatorParams, ProbeEmulator, calibrate
from services.probe.serial_driver import (
    ClockAligner,
    NakError,
    SerialProbeDriver,
    SerialProbeParams,
    raman_shift,
)
from services.probe.service import config_handler

FAST = dict(
    readings_per_scan=4, integration_time_s=0.005, reply_timeout_s=0.2,
    spectrum_margin_s=0.15, heartbeat_s=0.05, backoff_initial_s=0.05, backoff_max_s=0.4,
)  # fmt: skip


def wait_for(pred, timeout=5.0, what="condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def emulator(tmp_path):
    emu = ProbeEmulator(EmulatorParams(watchdog_ms=300.0), link=tmp_path / "probe").start()
    yield emu
    emu.stop()


@pytest.fixture
def make_driver(emulator):
    made = []

    def make(per_reading=False, **overrides):
        params = SerialProbeParams(port=emulator.port, **(FAST | overrides))
        drv = SerialProbeDriver(params, DriverContext(SimClock(), per_reading))
        made.append(drv)
        assert drv.wait_up(5.0), drv.last_error
        return drv

    yield make
    for drv in made:
        drv.close()


def enables(emulator):
    """The LASER_ENABLE values the emulator received, in order."""
    return [m.enable for t, m in emulator.commands if t is sp.MsgType.LASER_ENABLE]


def read_chunks(drv, n, timeout=5.0):
    out = []
    deadline = time.monotonic() + timeout
    while len(out) < n and time.monotonic() < deadline:
        chunk = drv.read(0.1)
        if chunk is not None:
            out.append(chunk)
    assert len(out) == n, f"got {len(out)} of {n} chunks"
    return out


# ----------------------------------------------------------------------------- pure parts
def test_raman_shift_against_per_pixel_formula():
    coeffs = (790.0, 0.12, -2e-6, 1e-10)
    out = raman_shift(coeffs, 785.0, 50)
    for p in range(50):
        lam = sum(c * p**k for k, c in enumerate(coeffs))
        assert out[p] == pytest.approx(1e7 / 785.0 - 1e7 / lam, rel=1e-12)


def test_emulator_calibration_reproduces_its_axis():
    wn = np.linspace(200.0, 2000.0, 512)
    shift = raman_shift(calibrate(wn, 785.0), 785.0, wn.size)
    assert np.max(np.abs(shift - wn)) < 0.5  # cubic fit residual [cm^-1]


def test_clock_aligner_takes_minimum_delay_sample():
    clock = ClockAligner(window=4)
    true_offset = 5_000_000_000
    # (send, receive) host times [ns] around a device reading d [us]; the 2nd has a short,
    # symmetric round trip, the others were delayed on the way back.
    for t0, delay, d in [
        (0, 9_000_000, 0),
        (10_000_000, 200_000, 10_100),
        (20_000_000, 4e6, 20_000),
    ]:
        clock.add(true_offset + t0, int(true_offset + t0 + delay), d)
    assert abs(clock.offset_ns - true_offset) <= 1_000
    assert clock.uncertainty_ns == 100_000
    assert clock.to_host_ns(1) == 1000 + clock.offset_ns
    clock.reset()
    with pytest.raises(DriverError, match="no round trip"):
        _ = clock.offset_ns


def test_params_checks():
    with pytest.raises(ValueError, match="port: required"):
        SerialProbeParams()
    with pytest.raises(ValueError, match="heartbeat_s"):
        SerialProbeParams(port="x", heartbeat_s=0)
    with pytest.raises(ValueError, match="axis"):
        SerialProbeParams(port="x", axis=(100.0, 50.0, 10))


def test_import_path_has_no_scipy_rerun_or_pyserial():
    code = (
        "import sys, importlib.abc\n"
        "class Block(importlib.abc.MetaPathFinder):\n"
        "    def find_spec(self, name, path, target=None):\n"
        "        if name.split('.')[0] in ('scipy', 'numba', 'pybaselines', 'rerun'):\n"
        "            raise ImportError('blocked ' + name)\n"
        "sys.meta_path.insert(0, Block())\n"
        "import services.probe.serial_driver, services.probe.serial_protocol\n"
        "bad = {m.split('.')[0] for m in sys.modules} & {'scipy', 'rerun', 'serial', 'numba'}\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=30)


# ----------------------------------------------------------------------------- against the pty
def test_scans_time_axis_and_protocol(emulator, make_driver):
    drv: ProbeDriver = make_driver(axis=(300.0, 1900.0, 256))
    chunks = read_chunks(drv, 3)
    assert [c.scan_index for c in chunks] == [0, 1, 2]
    scan = chunks[0].scan
    assert scan.spectra.shape == (4, 256) and scan.axis.min == 300.0
    assert chunks[0].completes_scan and drv.probe_id == "serial:RSL-EMU-1:EMU0001"
    assert np.allclose(scan.bearings, -np.pi + np.arange(4) * np.pi / 4, atol=1e-6)
    assert not scan.has_spectrum.any()  # never armed: dark frames only
    assert np.all(np.diff(scan.stamps_ns) > 0)
    # Stamps are host time: within the last second, and the offset matches the emulator's clock.
    now = time.time_ns()
    assert 0 < now - chunks[-1].scan.stamps_ns[-1] < 1e9
    true_offset = time.time_ns() - emulator.device_time_us() * 1000
    assert abs(drv.clock.offset_ns - true_offset) < 3_000_000  # [ns], loaded 2-core machine


def test_per_reading_chunks(make_driver):
    drv = make_driver(per_reading=True)
    chunks = read_chunks(drv, 6)
    assert [(c.scan_index, c.first_reading) for c in chunks[:6]] == [
        (0, 0), (0, 1), (0, 2), (0, 3), (1, 0), (1, 1),
    ]  # fmt: skip
    assert chunks[3].completes_scan and not chunks[4].completes_scan


def test_laser_off_at_connect(emulator, make_driver):
    emulator.force_laser_on()  # left on by an earlier session
    drv = make_driver()
    assert not emulator.laser_on and not drv.laser_emitting
    types = [t for t, _ in emulator.commands]
    assert types[:2] == [sp.MsgType.LASER_ENABLE, sp.MsgType.HELLO] and enables(emulator) == [False]


def test_configure_never_enables_the_laser(emulator, make_driver):
    drv = make_driver()
    handle = config_handler(drv)
    reply = handle(ProbeConfigRequest(laser_power_mw=300.0, integration_time_s=0.006))
    assert isinstance(reply, ProbeConfigReply) and reply.laser_power_mw == pytest.approx(300.0)
    assert isinstance(handle(ProbeConfigRequest(laser_power_mw=1e9)), ErrorReply)
    for bad in (float("nan"), -1.0, float("inf"), "100", True and 1e12):
        with pytest.raises(ValueError, match="laser_power_mw"):
            drv.configure(laser_power_mw=bad)
    read_chunks(drv, 2)
    assert not emulator.laser_on and True not in enables(emulator)
    assert emulator.power_mw == pytest.approx(300.0) and emulator.integration_us == 6000


def test_arm_on_request_then_spectra_and_power_zero_switches_off(emulator, make_driver):
    drv = make_driver()
    bits = drv.arm_laser()
    assert bits & sp.LaserBits.EMITTING and bits & sp.LaserBits.INTERLOCK_CLOSED
    wait_for(lambda: drv.read(0.1) is not None and emulator.laser_on, what="lit scan")
    lit = read_chunks(drv, 1)[0].scan
    assert lit.has_spectrum.all() and lit.laser_power_mw == pytest.approx(100.0)
    assert lit.spectra.max() > 1000  # Raman peaks well above the dark level
    drv.configure(laser_power_mw=0.0)
    assert not emulator.laser_on


def test_interlock_open_nak(emulator, make_driver):
    drv = make_driver()
    emulator.set_interlock(False)
    with pytest.raises(NakError, match="NAK 0x05 INTERLOCK_OPEN to LASER_ENABLE"):
        drv.arm_laser()
    assert not emulator.laser_on


def test_nak_on_configure_is_a_clear_error(emulator, make_driver):
    drv = make_driver()
    emulator.inject_nak(sp.MsgType.SET_INTEGRATION, sp.ErrorCode.OUT_OF_RANGE)
    reply = config_handler(drv)(ProbeConfigRequest(integration_time_s=0.02))
    assert isinstance(reply, ErrorReply)
    assert "NAK 0x03 OUT_OF_RANGE to SET_INTEGRATION" in reply.message
    assert drv.settings().integration_time_s == pytest.approx(0.005)  # unchanged
    assert drv.up


def test_nak_on_acquire_is_retried(emulator, make_driver):
    drv = make_driver()
    read_chunks(drv, 1)
    emulator.inject_nak(sp.MsgType.ACQUIRE, sp.ErrorCode.BUSY)
    read_chunks(drv, 2)
    assert drv.counters["naks"] == 1 and drv.counters["acquire_retries"] >= 1 and drv.up
    types = [t for t, _ in emulator.commands]
    i = types.index(sp.MsgType.ABORT)  # the refused ACQUIRE was followed by ABORT, then a retry
    assert types[i - 1] is sp.MsgType.ACQUIRE and sp.MsgType.ACQUIRE in types[i + 1 :]


def test_crc_errors_and_garbage_are_dropped_counted_and_resynchronised(emulator, make_driver):
    drv = make_driver()
    read_chunks(drv, 1)
    for _ in range(3):
        emulator.inject_garbage(300)
        emulator.inject_crc_errors(1)
        read_chunks(drv, 1)
    counters = drv.decoder.counters
    assert counters.crc_errors >= 3 and counters.garbage_bytes >= 900
    assert drv.up and drv.counters["faults"] == 0
    first = read_chunks(drv, 1)[0].scan_index
    assert [c.scan_index for c in read_chunks(drv, 2)] == [first + 1, first + 2]


def test_stalled_device_watchdog_abort_retry_then_down_and_no_rearm(emulator, make_driver, caplog):
    caplog.set_level("WARNING", logger="services.probe.serial_driver")
    drv = make_driver()
    drv.arm_laser()
    assert emulator.laser_on
    emulator.stall(1.6)  # > 3 attempts x (ACK + ABORT timeouts) = 1.2 s
    wait_for(lambda: not drv.up, 3.0, "driver down")
    wait_for(lambda: not emulator.laser_on, 1.0, "watchdog")
    assert emulator.watchdog_trips == 1
    assert drv.counters["timeouts"] >= 3
    assert any("acquire failed 3 times" in r.getMessage() for r in caplog.records)
    assert any("ABORT and retry" in r.getMessage() for r in caplog.records)
    assert drv.wait_up(5.0)
    chunk = read_chunks(drv, 2)[-1]
    assert not chunk.scan.has_spectrum.any() and not emulator.laser_on
    assert enables(emulator).count(True) == 1  # only the explicit request
    drv.arm_laser()  # re-armed only on request
    assert emulator.laser_on


def test_laser_off_on_fault(emulator, make_driver):
    drv = make_driver(retries=1)
    drv.arm_laser()
    emulator.inject_nak(sp.MsgType.ACQUIRE, sp.ErrorCode.LASER_FAULT, count=2)
    wait_for(lambda: drv.counters["faults"] >= 1, 3.0, "fault")
    assert not emulator.laser_on and emulator.watchdog_trips == 0  # the driver, not the watchdog
    assert "LASER_FAULT" in drv.last_error
    assert drv.wait_up(5.0) and not emulator.laser_on


def test_unplug_replug_reconnects_with_laser_off(emulator, make_driver):
    drv = make_driver()
    drv.arm_laser()
    before = read_chunks(drv, 1)[0].scan_index
    emulator.disconnect(0.4)
    wait_for(lambda: not drv.up, 2.0, "driver down")
    assert not drv.up
    assert drv.wait_up(5.0)
    assert drv.counters["connects"] >= 2 and not emulator.laser_on
    after = read_chunks(drv, 1)[0]
    assert after.scan_index > before and not after.scan.has_spectrum.any()
    emulator.disconnect(0.5)
    wait_for(lambda: not drv.up, 2.0, "driver down")
    with pytest.raises(DriverError, match="not connected"):
        drv.arm_laser()


def test_watchdog_with_a_silent_host(emulator):
    import serial

    port = serial.serial_for_url(emulator.port, timeout=0.2)
    try:
        for seq, msg in enumerate([sp.SetLaserPower(50.0), sp.LaserEnable(True)]):
            port.write(sp.encode(msg, seq))
        wait_for(lambda: emulator.laser_on, 2.0, "laser on")
        t_on = time.monotonic()
        wait_for(lambda: not emulator.laser_on, 2.0, "watchdog")
        assert 0.25 < time.monotonic() - t_on < 1.0  # watchdog_ms = 300
        frames = sp.FrameDecoder().feed(port.read(4096))
        acks = [sp.decode(f) for f in frames]
        assert acks[-1].arg & sp.LaserBits.EMITTING
    finally:
        port.close()


def test_clock_alignment_tracks_a_drifting_device_clock(tmp_path):
    # 2,000 ppm: the device clock gains 2 ms per second (far more than a real oscillator), so
    # after 3 s an offset estimated at connect time would be 6 ms off; the sliding window of
    # round trips must keep it within 3 ms throughout.
    emu = ProbeEmulator(
        EmulatorParams(watchdog_ms=1000.0, clock_drift_ppm=2000.0), link=tmp_path / "drift"
    ).start()
    drv = SerialProbeDriver(
        SerialProbeParams(port=emu.port, **FAST), DriverContext(SimClock(), False)
    )
    try:
        assert drv.wait_up(5.0), drv.last_error
        errors = []
        for _ in range(3):
            time.sleep(1.0)
            true_offset = time.time_ns() - emu.device_time_us() * 1000
            errors.append(abs(drv.clock.offset_ns - true_offset))
        assert max(errors) < 3_000_000, errors  # [ns]
    finally:
        drv.close()
        emu.stop()


class TestArmOverSrvProbeConfig:
    """``srv/probe/config`` arms the laser only when authorised and the interlock is closed."""

    def test_armed_with_the_token_and_the_interlock_closed(self, emulator, make_driver):
        drv = make_driver()
        reply = config_handler(drv, "s3cret")(ProbeConfigRequest(arm_laser=True, arm_token="s3cret"))
        assert isinstance(reply, ProbeConfigReply) and reply.laser_on is True
        assert emulator.laser_on

    @pytest.mark.parametrize(
        ("configured", "given", "why"),
        [(None, "s3cret", "cannot be armed over the network"),
         ("s3cret", "", "not authorised"), ("s3cret", "s3cre", "not authorised")],
    )  # fmt: skip
    def test_refused_without_authorisation(self, emulator, make_driver, configured, given, why):
        drv = make_driver()
        reply = config_handler(drv, configured)(
            ProbeConfigRequest(arm_laser=True, arm_token=given, laser_power_mw=200.0)
        )
        assert isinstance(reply, ErrorReply) and reply.code == "refused" and why in reply.message
        # Nothing of a refused request is applied, and the laser never saw an enable.
        assert emulator.power_mw == pytest.approx(100.0)
        assert not emulator.laser_on and True not in enables(emulator)

    def test_refused_with_the_interlock_open(self, emulator, make_driver):
        drv = make_driver()
        emulator.set_interlock(False)
        reply = config_handler(drv, "s3cret")(ProbeConfigRequest(arm_laser=True, arm_token="s3cret"))
        assert isinstance(reply, ErrorReply) and reply.code == "refused"
        assert "INTERLOCK_OPEN" in reply.message
        assert not emulator.laser_on
        # Closing the interlock is not enough: the laser waits for the next authorised request.
        emulator.set_interlock(True)
        read_chunks(drv, 1)
        assert not emulator.laser_on
        reply = config_handler(drv, "s3cret")(ProbeConfigRequest(arm_laser=True, arm_token="s3cret"))
        assert isinstance(reply, ProbeConfigReply) and reply.laser_on and emulator.laser_on


def test_arm_token_file_is_read_strictly(tmp_path):
    from services.probe.service import read_arm_token

    assert read_arm_token(None) is None
    path = tmp_path / "token"
    path.write_text("  abc\n")
    assert read_arm_token(str(path)) == "abc"
    path.write_text("\n")
    with pytest.raises(DriverError, match=f"{path}: the file is empty"):
        read_arm_token(str(path))
    with pytest.raises(DriverError, match="cannot read it"):
        read_arm_token(str(tmp_path / "missing"))
