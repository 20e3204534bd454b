"""Named simulation presets: scan pattern, probe physics, odometry drift, clutter, filter hints.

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
from raspectloc_common.sim.odometry import SimOdometryParams
from raspectloc_common.sim.probe import ProbePhysicsParams

__all__ = ["ScanParams", "SimPreset", "load_preset", "preset_names"]

_MAX_BASE_DEPTH = 8


@dataclass(frozen=True)
class ScanParams:
    """When and where the probe reads.

    ``sweep``: ``bearings`` readings evenly from bearing_start_deg to bearing_stop_deg
    (inclusive), all stamped at the scan time, ``rate_hz`` scans per second. ``rotating``: a
    probe turning continuously at ``rotation_hz``; each rotation (one scan) has ``bearings``
    readings, 360 / bearings degrees apart from bearing_start_deg, each with its own stamp.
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

    def __post_init__(self) -> None:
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
    filter: Mapping[str, Any] = field(default_factory=_frozen_mapping)
    """Filter settings that go with this preset (update gating, alphas), a plain mapping."""

    def __post_init__(self) -> None:
        if not isinstance(self.filter, Mapping):
            raise ValueError(f"filter must be a mapping, got {type(self.filter).__name__}")
        for key, value in self.filter.items():
            if not isinstance(key, str):
                raise ValueError(f"filter: keys must be strings, got {key!r}")
            if not isinstance(value, bool | int | float | str | None):
                raise ValueError(f"filter.{key}: expected a number, string or bool, got {value!r}")
        object.__setattr__(self, "filter", MappingProxyType(dict(self.filter)))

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
            "odometry": {**to_mapping(self.odometry), "drift": self.odometry.drift()},
            "scan": to_mapping(self.scan),
            "probe": to_mapping(self.probe),
            "clutter": to_mapping(self.clutter),
            "filter": dict(self.filter),
        }


def _presets_dir():
    return resources.files("raspectloc_common.sim").joinpath("presets")


def preset_names() -> list[str]:
    """Names of the built-in presets, sorted."""
    return sorted(
        p.name[: -len(".yaml")] for p in _presets_dir().iterdir() if p.name.endswith(".yaml")
    )


def load_preset(name_or_path: str | Path) -> SimPreset:
    """A built-in preset by name, or a preset file by path.

    Raises ConfigError for an unknown name (listing the known ones), an unreadable or invalid
    file, an unknown key (naming the file and the field) or a value out of range.
    """
    path = _resolve(name_or_path, Path.cwd())
    data = _load_merged(path, depth=0)
    data.setdefault("name", path.stem)
    return from_mapping(SimPreset, data, where=f"{path}: preset")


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
    return _merge(merged, data)


def _merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out
