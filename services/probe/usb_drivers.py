"""The ``wasatch`` and ``seabreeze`` probe drivers: a backend + the spectrometer driver.

Each is ``SpectrometerProbeDriver`` (``spectrometer_driver``) over its vendor backend
(``wasatch_backend``, ``seabreeze_backend``), with its own parameter class: the common
acquisition settings plus the backend's ``device:`` section. The vendor libraries are imported
only when a device is opened, so the parameter classes load without them (the probe's board
installs only the extra it uses).

    probe:
      driver: wasatch            # or seabreeze
      wasatch:
        device: {serial: WP-00123}
        readings_per_scan: 8
        integration_time_s: 0.05
        laser: {kind: integrated, power_mw: 100}     # seabreeze: none, serial or gpio
        pointing: {kind: fixed, bearings: [0.0]}     # or kind stage (see pointing.py)
        axis_map: maps/hotel
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from services.probe.driver_api import DriverContext
from services.probe.laser import LaserParams
from services.probe.seabreeze_backend import SeabreezeParams, open_seabreeze
from services.probe.spectrometer_driver import SpectrometerDriverParams, SpectrometerProbeDriver
from services.probe.wasatch_backend import WasatchParams, open_wasatch

__all__ = ["SeabreezeDriverParams", "WasatchDriverParams", "build_seabreeze", "build_wasatch"]


@dataclass(frozen=True)
class WasatchDriverParams(SpectrometerDriverParams):
    """The ``wasatch`` driver: a Wasatch Photonics Raman spectrometer and its own laser."""

    device: WasatchParams = field(default_factory=WasatchParams)
    """Which instrument (serial) and its laser watchdog (services/probe/wasatch_backend.py)."""
    laser: LaserParams = field(default_factory=lambda: LaserParams(kind="integrated"))
    """The instrument's own laser by default (kind integrated)."""


@dataclass(frozen=True)
class SeabreezeDriverParams(SpectrometerDriverParams):
    """The ``seabreeze`` driver: an Ocean Insight spectrometer with a separate laser."""

    device: SeabreezeParams = field(default_factory=SeabreezeParams)
    """Which instrument (serial) and the excitation wavelength laser_nm (required)."""


def build_wasatch(params: WasatchDriverParams, context: DriverContext) -> SpectrometerProbeDriver:
    # One power set point: the laser section's (the device opens with it, the laser stays off).
    device = replace(params.device, laser_power_mw=params.laser.power_mw)
    return SpectrometerProbeDriver(
        params, context, lambda: open_wasatch(device), params.device.serial or "wasatch"
    )


def build_seabreeze(
    params: SeabreezeDriverParams, context: DriverContext
) -> SpectrometerProbeDriver:
    return SpectrometerProbeDriver(
        params, context,
        lambda: open_seabreeze(params.device, params.integration_time_s),
        params.device.serial or "seabreeze",
    )  # fmt: skip
