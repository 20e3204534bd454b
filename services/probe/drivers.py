"""Probe drivers, chosen by name from ``DRIVERS``.

- ``sim``: the simulated probe (``sim_driver``), paced by ``sim/clock``.
- ``serial``: a real Raman instrument over a serial line (``serial_driver``; protocol in
  ``PROTOCOL.md``).
- ``wasatch``, ``seabreeze``: USB spectrometers (Wasatch Photonics, Ocean Insight) through their
  vendors' libraries (``usb_drivers``: ``spectrometer_driver`` over ``wasatch_backend`` /
  ``seabreeze_backend``; docs/instruments.md).

Every driver satisfies ``driver_api.ProbeDriver``. The names below are re-exported so the
service and tests need only this module.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

from services.probe.driver_api import (
    DriverContext,
    DriverSpec,
    ProbeDriver,
    ProbeSettings,
    ScanChunk,
    SimClock,
    to_ns,
)
from services.probe.serial_driver import SerialProbeDriver, SerialProbeParams
from services.probe.sim_driver import SimProbeDriver, SimProbeParams
from services.probe.usb_drivers import (
    SeabreezeDriverParams,
    WasatchDriverParams,
    build_seabreeze,
    build_wasatch,
)

__all__ = [
    "DRIVERS",
    "DriverContext",
    "DriverSpec",
    "ProbeDriver",
    "ProbeSettings",
    "ScanChunk",
    "SerialProbeDriver",
    "SerialProbeParams",
    "SimClock",
    "SimProbeDriver",
    "SimProbeParams",
    "to_ns",
]


DRIVERS: Mapping[str, DriverSpec] = MappingProxyType(
    {
        "sim": DriverSpec(
            SimProbeParams,
            SimProbeDriver,
            "simulated Raman probe on a material map, paced by sim/clock",
            uses_sim_clock=True,
        ),
        "serial": DriverSpec(
            SerialProbeParams,
            SerialProbeDriver,
            "serial Raman instrument (services/probe/PROTOCOL.md) over pyserial",
        ),
        "wasatch": DriverSpec(
            WasatchDriverParams,
            build_wasatch,
            "Wasatch Photonics Raman spectrometer over USB (wasatch), its own laser",
        ),
        "seabreeze": DriverSpec(
            SeabreezeDriverParams,
            build_seabreeze,
            "Ocean Insight spectrometer over USB (pyseabreeze), a separate laser",
        ),
    }
)
"""Driver name -> spec. A new driver (e.g. ``serial``) adds one entry here."""
