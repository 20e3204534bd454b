"""The USB spectrometer drivers end to end through the vendors' own code behind USB fakes:
``raspectloc probe check --json`` and a localiser run fed by each backend converging.

The spectra are synthesised from the map at the true pose (``emulator.MapScene``: the simulated
probe physics) and handed to the fake instrument at its USB boundary, on its own pixel grid
(the Raman shift of each pixel from the fake's wavelength calibration and the laser).
"""

from __future__ import annotations

import importlib.util
import json
import math
import time

import numpy as np
import pytest

from raspectloc_common import keys
from raspectloc_common.codec import encode
from raspectloc_common.experiment import InitialPose, filter_params_for, run_recording
from raspectloc_common.material_map import MaterialMap
from raspectloc_common.messages import Header, Odometry, Pose2D, Truth
from raspectloc_common.recording import RecordingWriter, WriterParams
from raspectloc_common.sim.presets import load_preset
from raspectloc_common.spectra import PreprocessingParams
from services.probe.driver_api import DriverContext, SimClock
from services.probe.emulator import MapScene
from services.probe.laser import LaserParams, SerialLaserParams
from services.probe.pointing import PointingParams, StageParams
from services.probe.spectrometer import raman_shift_cm1
from services.probe.spectrometer_driver import SpectrometerDriverParams, SpectrometerProbeDriver
from tests.services.probe.harness import HOTEL
from tests.services.probe.test_laser_pointing import FakeLaserPort, FakeStagePort

LASER_NM = 785.0
SPEED = 4.0  # sim time per wall time
TOUR_S = 14.0  # sim seconds: x from 2 m to 9 m along the corridor at y = 7.5 m


def truth_at(t: float) -> np.ndarray:
    return np.array([2.0 + 0.5 * min(max(t, 0.0), TOUR_S), 7.5, 0.0])


class SimTime:
    """Sim time [s] and a driver clock [ns] running SPEED times faster than the wall."""

    def __init__(self) -> None:
        self.t0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self.t0) * SPEED

    def clock_ns(self) -> int:
        return round(self.now() * 1e9)


def pixel_counts(scene: MapScene, shifts: np.ndarray, sim: SimTime, stage: FakeStagePort,
                 lit: bool, integration_s: float, rng) -> np.ndarray:  # fmt: skip
    """What the instrument's pixels see now: the scene's spectrum at the true pose and the
    stage's bearing (dark when the laser is off), from the map's axis onto the pixels' Raman
    shifts."""
    bearing = math.radians(stage.angle)
    on_axis = scene.counts(sim.now(), bearing, integration_s, 100.0 if lit else 0.0, rng)
    return np.interp(shifts, scene.wavenumbers, on_axis, left=on_axis[0], right=on_axis[-1])


def run_and_localise(tmp_path, open_device, shifts_of, hook, laser_kind="serial"):
    """Drive the tour with the stage sweeping, record scans + odometry, localise offline.

    ``hook(device, spectrum)`` installs ``spectrum(integration_s, lit)`` as the fake's source of
    counts; with laser kind serial the fake laser port says whether it is lit."""
    grid = MaterialMap.load(HOTEL)
    sim = SimTime()
    scene = MapScene(grid, truth_at)
    stage, laser = FakeStagePort(), FakeLaserPort()
    rng = np.random.default_rng(0)
    params = SpectrometerDriverParams(
        readings_per_scan=9, integration_time_s=0.01, arm_laser_at_start=True,
        axis_map=str(HOTEL), call_margin_s=1.0,
        laser=LaserParams(kind=laser_kind, power_mw=100.0,
                          serial=SerialLaserParams(port="fake")),
        pointing=PointingParams(kind="stage", stage=StageParams(
            port="fake", min_rad=-math.pi / 2, max_rad=math.pi / 2, step_rad=math.pi / 8,
            pattern="triangle")),
    )  # fmt: skip
    opened = []

    def open_and_hook():
        device = open_device()
        opened.append(device)
        shifts = shifts_of(device)
        hook(device, lambda integration_s, lit: pixel_counts(
            scene, shifts, sim, stage, laser.on if laser_kind == "serial" else lit,
            integration_s, rng))  # fmt: skip
        return device

    driver = SpectrometerProbeDriver(
        params, DriverContext(SimClock()), open_and_hook, "usb-probe", clock=sim.clock_ns,
        laser_transport=None if laser_kind != "serial" else laser, pointing_transport=stage,
    )  # fmt: skip
    scans = []
    try:
        assert driver.wait_up(10.0), driver.last_error
        while sim.now() < TOUR_S:
            chunk = driver.read(0.2)
            if chunk is not None:
                scans.append(chunk.scan)
    finally:
        driver.close()
    assert not laser.on or laser_kind != "serial"
    lit = [s for s in scans if s.has_spectrum.any()]
    assert len(lit) >= 10, (len(scans), driver.counters, driver.last_error)
    # A recording of what a deployment would have recorded, then the offline localiser.
    path = tmp_path / "usb.mcap"
    with RecordingWriter(path, WriterParams()) as writer:
        messages = [(int(s.header.stamp_ns), keys.PROBE_SCAN, s) for s in lit]
        # Odometry (the truth, 50 Hz) from just before the first scan: the offline runner
        # starts the filter at start_pose at the first odometry sample.
        t_start = math.floor(lit[0].stamps_ns.min() / 2e7) * 0.02
        for k, t in enumerate(np.arange(t_start, TOUR_S + 1.0, 0.02)):
            p = truth_at(float(t))
            stamp = round(float(t) * 1e9)
            messages.append((stamp, keys.ODOM, Odometry(
                header=Header(seq=k, stamp_ns=stamp, frame="odom"), pose=Pose2D(*p))))  # fmt: skip
            if k == 0:
                messages.append((stamp, keys.SIM_TRUTH, Truth(
                    header=Header(stamp_ns=stamp, frame="map"), pose=Pose2D(*p))))  # fmt: skip
        for stamp, topic, msg in sorted(messages, key=lambda m: (m[0], m[1] != keys.ODOM)):
            writer.write(topic, msg.ENCODING, encode(msg), stamp, stamp)
    preset = load_preset("paper")
    filt = filter_params_for(preset, particles=300, eps_range=0.0, eps_material=1.0)
    # Started 0.4 m off along the corridor: only the spectra can bring it back.
    start = truth_at(t_start) + np.array([0.4, 0.0, 0.0])
    result = run_recording(path, grid, filt, PreprocessingParams(), InitialPose((0.5, 0.3, 0.2)),
                           seed=0, start_pose=start)  # fmt: skip
    est = result.estimate
    errors = [np.hypot(*(p[:2] - truth_at(float(t))[:2]))
              for t, p in zip(est.stamps, est.poses, strict=True)]
    print("errors along the tour [m]:", np.round(errors, 2).tolist())
    return errors[-1], driver, opened, scans


# ---------------------------------------------------------------- seabreeze (Ocean USB2000+)

needs_seabreeze = pytest.mark.skipif(
    importlib.util.find_spec("seabreeze") is None or importlib.util.find_spec("usb") is None,
    reason="seabreeze / pyusb not installed (pip install raspectloc[seabreeze])",
)
needs_wasatch = pytest.mark.skipif(
    importlib.util.find_spec("wasatch") is None or importlib.util.find_spec("usb") is None,
    reason="wasatch / pyusb not installed (pip install raspectloc[wasatch])",
)


@pytest.fixture
def ocean(monkeypatch):
    from tests.services.probe.usb_fakes.ocean import FakeUSB2000Plus, FakeUSBBus

    bus = FakeUSBBus().install(monkeypatch)
    # pace: a spectrum is ready after the integration time, as on the instrument (readings
    # faster than that would put the same evidence into the filter many times over).
    return bus.plug(FakeUSB2000Plus("USB2+F01234", pace=True))


@needs_seabreeze
def test_probe_check_seabreeze_json_against_a_faked_usb2000plus(ocean, capsys):
    from services.cli import main

    ocean.set_counts(np.linspace(100.0, 900.0, 2048))
    assert main(["probe", "check", "--driver", "seabreeze", "--laser-nm", "785", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["driver"] == "seabreeze" and report["serial"] == "USB2+F01234"
    assert report["model"] == "USB2000PLUS" and report["pixels"] == 2048
    shift = raman_shift_cm1(ocean.wavelengths_nm(), 785.0)  # the EEPROM's calibration
    assert report["axis_cm1"] == pytest.approx([shift.min(), shift.max()])
    assert report["laser_nm"] == 785.0 and report["integration_time_s"] == 0.1
    assert report["reading"] == {"min": 100.0, "max": 900.0, "saturated": False}


@needs_seabreeze
def test_probe_check_needs_the_laser_wavelength_for_an_ocean(ocean, capsys):
    from services.cli import main

    assert main(["probe", "check", "--driver", "seabreeze", "--json"]) == 2
    assert "laser_nm" in capsys.readouterr().err


@needs_seabreeze
@pytest.mark.slow
def test_a_localiser_fed_by_the_seabreeze_driver_converges(ocean, tmp_path):
    from services.probe.seabreeze_backend import SeabreezeParams, open_seabreeze

    def hook(device, spectrum):
        ocean.spectrum = lambda us: np.clip(spectrum(us * 1e-6, False), 0, 65535)

    final, driver, opened, scans = run_and_localise(
        tmp_path, lambda: open_seabreeze(SeabreezeParams(laser_nm=LASER_NM), 0.01),
        lambda device: raman_shift_cm1(device.info.wavelengths_nm, LASER_NM), hook,
    )  # fmt: skip
    print(f"seabreeze: {len(scans)} scans, final error {final:.3f} m, {dict(driver.counters)}")
    assert final < 0.2
    assert driver.counters["dark_frames"] >= 1 and driver.counters["faults"] == 0


# ---------------------------------------------------------------- wasatch (WP-785)


@pytest.fixture
def wp785(monkeypatch):
    from tests.services.probe.usb_fakes.wasatch import FakeWasatch, FakeWasatchBus

    device = FakeWasatch()
    device.realtime = True  # a read takes the integration time, as on the device
    FakeWasatchBus(device).install(monkeypatch)
    return device


@needs_wasatch
def test_probe_check_wasatch_json_against_a_usb_level_fake(wp785, capsys):
    from services.cli import main

    wp785.spectrum_fn = lambda ms, firing: np.full(1024, 2500.0 if firing else 400.0)
    assert main(["probe", "check", "--driver", "wasatch", "--json", "--lit"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert (report["driver"], report["model"], report["serial"]) == ("wasatch", "WP-785", "WP-00123")
    assert report["pixels"] == 1024 and report["laser_nm"] == pytest.approx(785.0)
    assert report["axis_cm1"][0] < 150.0 < 1700.0 < report["axis_cm1"][1]  # from the EEPROM
    assert report["reading"]["max"] == pytest.approx(400.0)  # dark: the laser was off
    assert report["lit_reading"]["max"] == pytest.approx(2500.0)
    assert not wp785.laser_latch and not wp785.laser_firing  # off again after the lit read


@needs_wasatch
@pytest.mark.slow
def test_a_localiser_fed_by_the_wasatch_driver_converges(wp785, tmp_path):
    from services.probe.wasatch_backend import WasatchParams, open_wasatch

    def hook(device, spectrum):
        wp785.spectrum_fn = lambda ms, firing: np.clip(spectrum(ms * 1e-3, firing), 0, 65534)

    final, driver, opened, scans = run_and_localise(
        tmp_path, lambda: open_wasatch(WasatchParams(laser_power_mw=100.0)),
        lambda device: np.asarray(device.info.wavenumbers_cm1), hook, laser_kind="integrated",
    )  # fmt: skip
    print(f"wasatch: {len(scans)} scans, final error {final:.3f} m, {dict(driver.counters)}")
    assert final < 0.2
    assert driver.counters["dark_frames"] >= 1 and driver.counters["faults"] == 0
    assert not wp785.laser_latch and not wp785.laser_firing  # off after close
