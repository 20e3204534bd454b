"""``raspectloc probe list`` and ``raspectloc probe check``: find and try USB spectrometers.

``list`` asks every installed backend for the instruments it sees on USB (a backend whose
vendor library is not installed says so and is skipped). ``check`` opens one instrument,
switches its laser off (confirmed), takes one dark reading and, only with ``--lit`` and when
its laser can be switched and the interlock does not read open, one lit reading, switches the
laser off again and reports identity, axis, integration time, temperature and the readings'
range and saturation (``--json``: one object).
"""

from __future__ import annotations

import dataclasses
import json
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np

from raspectloc_common.config import from_mapping
from raspectloc_common.errors import ConfigError, DriverError
from services.probe.laser import IntegratedLaser
from services.probe.spectrometer import DeviceEntry, Spectrometer, pixel_shifts

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Backend:
    """A USB spectrometer backend: its module and the names in it."""

    module: str
    params: str
    open: str
    list: str
    extra: str

    def load(self) -> tuple[type, Callable[[Any], Spectrometer], Callable[[], list[DeviceEntry]]]:
        import importlib

        mod = importlib.import_module(self.module)
        return getattr(mod, self.params), getattr(mod, self.open), getattr(mod, self.list)


BACKENDS: Mapping[str, Backend] = MappingProxyType({
    "wasatch": Backend("services.probe.wasatch_backend", "WasatchParams", "open_wasatch",
                       "list_devices", "wasatch"),
    "seabreeze": Backend("services.probe.seabreeze_backend", "SeabreezeParams",
                         "open_seabreeze", "list_devices", "seabreeze"),
})  # fmt: skip
"""Backend name -> where it lives (imported only when used)."""


def device_params(name: str, values: Mapping[str, Any]) -> Any:
    """The backend's device parameters from ``values`` (keys it does not take are dropped)."""
    params_cls, _open, _list = BACKENDS[name].load()
    known = {f.name for f in dataclasses.fields(params_cls)}
    return from_mapping(params_cls, {k: v for k, v in values.items() if k in known and v is not None},
                        f"--driver {name}")  # fmt: skip


def list_instruments() -> tuple[list[DeviceEntry], dict[str, str]]:
    """(every instrument found, backend -> why it was skipped)."""
    found: list[DeviceEntry] = []
    skipped: dict[str, str] = {}
    for name, backend in BACKENDS.items():
        try:
            _params, _open, list_devices = backend.load()
        except ImportError as err:
            skipped[name] = f"not installed ({err.name}): pip install raspectloc[{backend.extra}]"
            continue
        try:
            found.extend(list_devices())
        except Exception as err:  # no libusb, no permission (udev rule missing)
            skipped[name] = f"{type(err).__name__}: {err}"
    return found, skipped


def check_instrument(
    name: str, serial: str = "", laser_nm: float | None = None, lit: bool = False,
    integration_time_s: float = 0.1,
) -> dict[str, Any]:  # fmt: skip
    """Open, read dark (and lit if asked and permitted), close; the report as a dict."""
    _cls, open_device, _list = BACKENDS[name].load()
    params = device_params(name, {"serial": serial, "laser_nm": laser_nm})
    spec = open_device(params)
    report: dict[str, Any] = {"driver": name}
    try:
        info = spec.info
        shift, nm = pixel_shifts(spec, laser_nm)
        if shift is None:
            raise ConfigError(f"{info.model} {info.serial} does not know its laser: give --laser-nm")
        laser = IntegratedLaser(spec, 0.0) if info.has_laser else None
        if laser is not None:
            laser.enable(False)
        spec.set_integration_time(integration_time_s)
        dark = spec.read()
        report.update(
            model=info.model, serial=info.serial, pixels=info.pixels, laser_nm=nm,
            axis_cm1=[float(shift.min()), float(shift.max())],
            integration_time_s=integration_time_s, temperature_c=spec.temperature_c(),
            reading=_summary(dark), interlock_closed=spec.interlock_closed(),
        )  # fmt: skip
        if lit:
            report["lit_reading"] = _lit(spec, laser)
    finally:
        spec.close()
    return report


def _lit(spec: Spectrometer, laser: IntegratedLaser | None) -> dict[str, Any] | str:
    if laser is None:
        return "not taken: the instrument has no laser of its own"
    if spec.interlock_closed() is False:
        return "not taken: the interlock is open"
    try:
        laser.enable(True)
        return _summary(spec.read())
    finally:
        laser.enable(False)  # confirmed by the backend (DriverError if it still reads on)


def _summary(reading: Any) -> dict[str, Any]:
    counts = np.asarray(reading.counts, dtype=float)
    return {"min": float(counts.min()), "max": float(counts.max()),
            "saturated": bool(reading.saturated)}  # fmt: skip


def print_list(as_json: bool) -> int:
    found, skipped = list_instruments()
    if as_json:
        print(json.dumps({"instruments": [dataclasses.asdict(d) for d in found],
                          "skipped": skipped}, indent=2))  # fmt: skip
        return 0
    for d in found:
        print(f"{d.driver:10s} {d.model:16s} serial {d.serial or '?':12s} {d.address}")
    for name, why in skipped.items():
        print(f"{name:10s} skipped: {why}")
    if not found:
        print("no instruments found (USB permissions: see docs/instruments.md, udev rules)")
    return 0


def print_check(name: str, serial: str, laser_nm: float | None, lit: bool, as_json: bool,
                integration_time_s: float) -> int:  # fmt: skip
    if name not in BACKENDS:
        raise ConfigError(f"--driver: {name!r} is not one of {', '.join(BACKENDS)}")
    try:
        report = check_instrument(name, serial, laser_nm, lit, integration_time_s)
    except DriverError as err:
        if as_json:
            print(json.dumps({"driver": name, "error": str(err)}))
        raise
    if as_json:
        print(json.dumps(report, indent=2))
        return 0
    r = report["reading"]
    print(f"{report['driver']}: {report['model']} serial {report['serial']}, {report['pixels']} "
          f"pixels, laser {report['laser_nm']} nm")  # fmt: skip
    print(f"  axis {report['axis_cm1'][0]:.1f} .. {report['axis_cm1'][1]:.1f} cm^-1, integration "
          f"{report['integration_time_s']} s, detector {report['temperature_c']} degC, "
          f"interlock {report['interlock_closed']}")  # fmt: skip
    print(f"  dark reading: min {r['min']:.0f}, max {r['max']:.0f}, saturated {r['saturated']}")
    if "lit_reading" in report:
        print(f"  lit reading: {report['lit_reading']}")
    return 0
