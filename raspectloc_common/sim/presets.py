"""Named simulation presets: scan pattern, probe physics, odometry drift, clutter, filter hints.

Besides the scan pattern and probe physics, a preset says where observed spectra come from
(``spectra``: ``library``, the map's own library, the paper's idealisation; or ``instrument``,
raw reference spectra through a simulated instrument, ``instrument``), how readings are timed
(``scan.timing``: ``idealised`` as the paper's 5 Hz sweeps, or ``physical``: every reading takes
its integration plus dead time), the probe's clock (``clock``: offset and drift from the
odometry's), the probe's mounting on the robot (``mount``: the true pose the simulator uses
and the nominal one the filter is given), the odometry model and a simulated lidar (``lidar``).
The world the readings are cast in is not part of a preset: it is a run input (``--world``).

A preset is a YAML file mapped strictly onto ``SimPreset`` (``config.from_mapping``: an unknown
key is a ``ConfigError`` naming the file and the dotted field). The built-in presets live in
``presets/*.yaml`` next to this module (``preset_names()``); ``load_preset`` also takes a path.
A file may start from another preset with ``base: <name or relative path>``: the base's
mapping is merged under the file's, section by section (nested mappings merge, other values
replace). The ``filter`` section is kept as a plain mapping for the localiser to map onto its
own parameters (nav2_amcl names such as update_min_d, alpha1).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Any, Literal

from raspectloc_common.config import from_mapping, load_yaml, to_mapping
from raspectloc_common.errors import ConfigError
from raspectloc_common.sim.clutter import ClutterParams
from raspectloc_common.sim.instrument import InstrumentParams
from raspectloc_common.sim.lidar import LidarParams
from raspectloc_common.sim.odometry import SimOdometryParams
from raspectloc_common.sim.probe import ProbePhysicsParams

__all__ = [
    "MountParams",
    "ProbeClockParams",
    "ScanParams",
    "SimPreset",
    "load_preset",
    "preset_names",
]

_MAX_BASE_DEPTH = 8


@dataclass(frozen=True)
class ScanParams:
    """When and where the probe reads.

    ``sweep``: ``bearings`` readings evenly from bearing_start_deg to bearing_stop_deg
    (inclusive), ``rate_hz`` scans per second. ``rotating``: a probe turning continuously at
    ``rotation_hz``; each rotation (one scan) has ``bearings`` readings, 360 / bearings degrees
    apart from bearing_start_deg, each with its own stamp.

    ``timing``: ``idealised`` (the paper's): a sweep's readings all carry the scan's stamp, and
    nothing checks that an instrument could read that fast. ``physical``: one reading at a
    time, each taking the probe's integration time plus ``dead_time_s``, stamped at the middle
    of its integration; a preset whose scan rate needs faster readings is rejected.
    """

    mode: Literal["sweep", "rotating"] = "sweep"
    """Scan pattern: sweep (all readings at once) or rotating (one reading at a time)."""
    bearings: int = 361
    """Readings per scan (per rotation for rotating)."""
    bearing_start_deg: float = -180.0
    """First bearing, robot frame [deg]."""
    bearing_stop_deg: float = 180.0
    """Last bearing of a sweep, inclusive [deg] (ignored when rotating)."""
    rate_hz: float = 5.0
    """Sweeps per second [Hz] (ignored when rotating)."""
    rotation_hz: float = 1.0
    """Rotations per second of a rotating probe [Hz] (ignored for a sweep)."""
    timing: Literal["idealised", "physical"] = "idealised"
    """Reading timing: idealised (all of a sweep at once, the paper's; the default, so presets
    written before timing existed keep their meaning) or physical (the field preset's)."""
    dead_time_s: float = 0.0
    """Time between two readings besides the integration (readout, motor step) [s]."""

    def __post_init__(self) -> None:
        if self.timing not in ("idealised", "physical"):
            raise ValueError(f"timing must be 'idealised' or 'physical', got {self.timing!r}")
        if not (math.isfinite(self.dead_time_s) and self.dead_time_s >= 0):
            raise ValueError(f"dead_time_s must be finite and >= 0, got {self.dead_time_s!r}")
        if self.mode not in ("sweep", "rotating"):
            raise ValueError(f"mode must be 'sweep' or 'rotating', got {self.mode!r}")
        if self.bearings < 1:
            raise ValueError(f"bearings must be >= 1, got {self.bearings}")
        for name in ("rate_hz", "rotation_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        if not (self.bearing_start_deg <= self.bearing_stop_deg):
            raise ValueError(
                f"bearing_stop_deg ({self.bearing_stop_deg}) must be >= bearing_start_deg "
                f"({self.bearing_start_deg})"
            )


def _pose3(name: str, value: tuple[float, float, float]) -> None:
    if len(value) != 3 or not all(math.isfinite(v) for v in value):
        raise ValueError(f"{name} must be 3 finite numbers [x m, y m, yaw rad], got {value!r}")


@dataclass(frozen=True)
class ProbeClockParams:
    """The probe's clock against the odometry's: readings are stamped in the probe's clock,
    ``t_probe = t + offset_s + drift_ppm * 1e-6 * (t - t_start)`` (t the true time)."""

    offset_s: float = 0.0
    """Constant offset of the probe's stamps from the odometry's clock [s]."""
    drift_ppm: float = 0.0
    """Rate error of the probe's clock [parts per million]."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.offset_s) and abs(self.offset_s) <= 10.0):
            raise ValueError(f"offset_s must be finite with |offset_s| <= 10 s, got {self.offset_s!r}")
        if not (math.isfinite(self.drift_ppm) and abs(self.drift_ppm) <= 1e4):
            raise ValueError(f"drift_ppm must be finite with |drift_ppm| <= 1e4, got {self.drift_ppm!r}")


@dataclass(frozen=True)
class MountParams:
    """Where the Raman probe sits on the robot: the actual pose, which the simulator casts from,
    and the nominal one, which is what the filter is given (a robot's URDF is never exact).

    Bearings in scans are the probe's motor angles plus the nominal mount's yaw (robot frame);
    ``experiment.filter_params_for`` gives the filter the nominal mount (``probe_mount``).
    """

    actual: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """True probe pose in the robot's base frame [m, m, rad] (what the simulator casts from)."""
    nominal: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Nominal probe pose in the base frame, as the filter is told [m, m, rad]."""

    def __post_init__(self) -> None:
        _pose3("mount.actual", self.actual)
        _pose3("mount.nominal", self.nominal)


def _frozen_mapping() -> Mapping[str, Any]:
    return MappingProxyType({})


@dataclass(frozen=True)
class SimPreset:
    """A complete simulation setting (see the module docstring)."""

    name: str = ""
    """Preset name (the file's stem when loaded)."""
    description: str = ""
    """One line on what the preset models."""
    scan: ScanParams = field(default_factory=ScanParams)
    """Scan pattern."""
    probe: ProbePhysicsParams = field(default_factory=ProbePhysicsParams)
    """Probe physics, noise and range."""
    odometry: SimOdometryParams = field(default_factory=SimOdometryParams)
    """Odometry noise, bias and rate."""
    clutter: ClutterParams = field(default_factory=ClutterParams)
    """Unmapped obstacles."""
    spectra: Literal["library", "instrument"] = "library"
    """Where observed spectra come from: the world's library (idealised) or the instrument model."""
    instrument: InstrumentParams = field(default_factory=InstrumentParams)
    """The simulated instrument (used when spectra is instrument)."""
    clock: ProbeClockParams = field(default_factory=ProbeClockParams)
    """The probe's clock against the odometry's."""
    mount: MountParams = field(default_factory=MountParams)
    """The probe's true and nominal mounting on the robot."""
    lidar: LidarParams = field(default_factory=LidarParams)
    """A simulated 2-D lidar in the world (off unless enabled)."""
    filter: Mapping[str, Any] = field(default_factory=_frozen_mapping)
    """Filter settings that go with this preset (update gating, alphas), a plain mapping."""

    def __post_init__(self) -> None:
        if self.spectra not in ("library", "instrument"):
            raise ValueError(f"spectra must be 'library' or 'instrument', got {self.spectra!r}")
        self._check_timing()
        if not isinstance(self.filter, Mapping):
            raise ValueError(f"filter must be a mapping, got {type(self.filter).__name__}")
        for key, value in self.filter.items():
            if not isinstance(key, str):
                raise ValueError(f"filter: keys must be strings, got {key!r}")
            if not isinstance(value, bool | int | float | str | None):
                raise ValueError(f"filter.{key}: expected a number, string or bool, got {value!r}")
        object.__setattr__(self, "filter", MappingProxyType(dict(self.filter)))

    @property
    def reading_period_s(self) -> float:
        """The shortest time one reading takes: integration plus dead time [s]."""
        return self.probe.integration_time_s + self.scan.dead_time_s

    def _check_timing(self) -> None:
        """With physical timing, the scan pattern must leave each reading its own time."""
        scan = self.scan
        if scan.timing != "physical":
            return
        per = self.reading_period_s
        if scan.mode == "sweep":
            need = scan.bearings * per
            if need > 1.0 / scan.rate_hz + 1e-12:
                raise ValueError(
                    f"scan.rate_hz {scan.rate_hz:g} Hz: a sweep of {scan.bearings} readings of "
                    f"{per:g} s (probe.integration_time_s + scan.dead_time_s) takes {need:g} s, "
                    f"so at most {1.0 / need:.4g} Hz (or set scan.timing: idealised)"
                )
        else:
            slot = 1.0 / (scan.bearings * scan.rotation_hz)
            if per > slot + 1e-12:
                raise ValueError(
                    f"scan.rotation_hz {scan.rotation_hz:g} Hz: {scan.bearings} readings per "
                    f"rotation leave {slot:g} s each, less than the {per:g} s one reading takes "
                    "(probe.integration_time_s + scan.dead_time_s)"
                )

    def report(self) -> dict[str, Any]:
        """Plain-data (JSON-ready) description: the headline figures, then every section."""
        return {
            "name": self.name,
            "description": self.description,
            "bearings": self.scan.bearings,
            "scan_mode": self.scan.mode,
            "max_range_m": self.probe.max_range_m,
            "range_noise_sigma_m": self.probe.range_noise_sigma_m,
            "peak_signal_e_at_1m": self.probe.peak_signal_e_at_1m,
            "read_noise_e": self.probe.read_noise_e,
            "fluorescence": to_mapping(self.probe.fluorescence),
            "clutter_obstacles": self.clutter.count,
            "spectra": self.spectra,
            "timing": self.scan.timing,
            "readings_per_s": self.readings_per_s(),
            "odometry": {**to_mapping(self.odometry), "drift": self.odometry.drift()},
            "scan": to_mapping(self.scan),
            "probe": to_mapping(self.probe),
            "clutter": to_mapping(self.clutter),
            "instrument": to_mapping(self.instrument),
            "clock": to_mapping(self.clock),
            "mount": to_mapping(self.mount),
            "lidar": to_mapping(self.lidar),
            "filter": dict(self.filter),
        }

    def readings_per_s(self) -> float:
        """Readings per second the scan pattern asks for."""
        if self.scan.mode == "sweep":
            return self.scan.bearings * self.scan.rate_hz
        return self.scan.bearings * self.scan.rotation_hz


def _presets_dir():
    return resources.files("raspectloc_common.sim").joinpath("presets")


def preset_names() -> list[str]:
    """Names of the built-in presets, sorted."""
    return sorted(
        p.name[: -len(".yaml")] for p in _presets_dir().iterdir() if p.name.endswith(".yaml")
    )


def load_preset(
    name_or_path: str | Path, overrides: Mapping[str, Any] | None = None
) -> SimPreset:
    """A built-in preset by name, or a preset file by path, with ``overrides`` merged over it
    as a preset file that names it as its ``base`` would be (nested sections merge key by key).

    Raises ConfigError for an unknown name (listing the known ones), an unreadable or invalid
    file, an unknown key (naming the file and the field) or a value out of range.
    """
    path = _resolve(name_or_path, Path.cwd())
    data = _load_merged(path, depth=0)
    data.setdefault("name", path.stem)
    where = f"{path}: preset"
    if overrides:
        data = merge_sections(data, overrides)
        where = f"{path} with overrides {sorted(overrides)}: preset"
    return from_mapping(SimPreset, data, where=where)


def _resolve(name_or_path: str | Path, here: Path) -> Path:
    text = str(name_or_path)
    if isinstance(name_or_path, Path) or text.endswith((".yaml", ".yml")) or "/" in text:
        path = Path(name_or_path)
        return path if path.is_absolute() else here / path
    if text not in preset_names():
        raise ConfigError(f"unknown preset {text!r} (known: {', '.join(preset_names())})")
    return Path(str(_presets_dir().joinpath(f"{text}.yaml")))


def _load_merged(path: Path, depth: int) -> dict[str, Any]:
    data = load_yaml(path)
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    data = dict(data)
    base = data.pop("base", None)
    if base is None:
        return data
    if not isinstance(base, str):
        raise ConfigError(f"{path}: base: expected a preset name or path, got {base!r}")
    if depth >= _MAX_BASE_DEPTH:
        raise ConfigError(f"{path}: base: more than {_MAX_BASE_DEPTH} levels (a cycle?)")
    base_path = _resolve(base, path.parent)
    merged = _load_merged(base_path, depth + 1)
    merged.pop("name", None)
    return merge_sections(merged, data)


def merge_sections(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """``over`` merged into ``base`` as a preset over its base: nested sections key by key."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge_sections(out[key], value)
        else:
            out[key] = value
    return out
