"""Configuration of the localiser service: the ``localiser:`` section of its YAML file."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

from raspectloc_common.bus import BusConfig
from raspectloc_common.config import from_mapping, load_yaml
from raspectloc_common.errors import ConfigError
from raspectloc_common.mcl.estimate import ConvergenceParams
from raspectloc_common.mcl.params import FilterParams
from raspectloc_common.spectra import PreprocessingParams
from services.localiser.feeder import OdometryPolicy
from services.localiser.ros2_io import LocaliserRos2Params

# Large enough that a lock-step run (the sim waits for us) never drops a scan.
LOCKSTEP_CAPACITY = 100_000


@dataclass(frozen=True)
class InitialPoseParams:
    """How the filter starts (and restarts when the saved pose is unusable)."""

    mode: Literal["gaussian", "global", "saved", "truth_offset"] = "global"
    """gaussian: around ``pose``; global: uniform over free space; saved: the state file's
    pose (else ``fallback``); truth_offset: the first Truth message plus N(0, sigma)."""
    pose: tuple[float, float, float] | None = None
    """Mean of the gaussian start [m, m, rad] (mode gaussian only)."""
    sigma: tuple[float, float, float] = (0.5, 0.5, 0.5)
    """Spread [m, m, rad] of gaussian and truth_offset; for saved, the least spread used
    (the saved covariance is widened to at least this)."""
    seed: int | None = None
    """truth_offset: seed of the offset draw (default: the localiser's seed)."""
    fallback: InitialPoseParams | None = None
    """saved: what to do when the state file is missing or corrupt (default: global)."""

    def __post_init__(self) -> None:
        if any(not (math.isfinite(s) and s >= 0) for s in self.sigma):
            raise ValueError(f"sigma: expected 3 finite values >= 0, got {self.sigma}")
        if self.mode == "gaussian" and self.pose is None:
            raise ValueError("pose: mode gaussian needs pose: [x, y, yaw]")
        if self.pose is not None and self.mode != "gaussian":
            raise ValueError(f"pose: only used by mode gaussian, not {self.mode!r}")
        if self.pose is not None and not all(math.isfinite(v) for v in self.pose):
            raise ValueError(f"pose: expected 3 finite numbers, got {self.pose}")
        if self.fallback is not None and self.mode != "saved":
            raise ValueError(f"fallback: only used by mode saved, not {self.mode!r}")
        if self.fallback is not None and self.fallback.mode == "saved":
            raise ValueError("fallback: mode saved cannot fall back to saved")
        if self.seed is not None and (self.mode != "truth_offset" or self.seed < 0):
            raise ValueError(f"seed: only for mode truth_offset, and >= 0; got {self.seed}")


@dataclass(frozen=True)
class LocaliserParams:
    """The localiser service's settings (``filter`` overrides are kept apart, see load)."""

    map: str = ""
    """Material map folder (a relative path is taken from the working directory); not read
    with ``map_source: service``."""
    map_source: Literal["folder", "service"] = "folder"
    """Where the map comes from: ``folder`` (``map``) or ``service``: asked on srv/map/get at
    start (e.g. of ``raspectloc replay --serve-map``, which serves a recording's own map)."""
    map_timeout_s: float = 30.0
    """With ``map_source: service``: how long to keep asking srv/map/get before giving up [s]."""
    preset: str = "paper"
    """Simulation preset (name or file) whose ``filter`` section gives the filter defaults."""
    preprocessing: PreprocessingParams = field(default_factory=PreprocessingParams)
    """Spectral preprocessing pipeline."""
    seed: int = 0
    """Seed: the filter draws from SeedSequence(seed, spawn_key=(4,)) as the offline runner."""
    initial: InitialPoseParams = field(default_factory=InitialPoseParams)
    """Initial pose policy."""
    state_file: str | None = None
    """Where the last pose is saved (JSON; None: not saved)."""
    state_period_s: float = 2.0
    """Save the pose at most this often [s] (and on exit)."""
    particles_rate_hz: float = 2.0
    """Highest rate of ParticleCloud messages [Hz] (0: never)."""
    diagnostics_period_s: float = 1.0
    """Diagnostics are published after every scan and at least this often [s]."""
    scan_capacity: int = 2
    """Scans buffered before the oldest is dropped (lock-step: raised to LOCKSTEP_CAPACITY)."""
    lockstep: bool = False
    """Process every scan (no drops), feed odometry in the offline runner's exact chunks (a
    scan waits for the odometry sample after its last reading) and publish reliably, for
    offline == distributed runs. Off: a sample at the scan's last reading is enough."""
    odometry_timeout_s: float = 1.0
    """How long a scan waits for odometry past its last reading before it is dropped [s]."""
    odometry_extrapolate_s: float = 0.0
    """Off lock-step: a scan whose last reading is at most this much newer than the newest
    odometry sample is processed at once, the odometry extrapolated to that reading at the last
    two samples' velocity, instead of waiting for the next sample (half an odometry period on
    average, up to a whole one) [s]. 0: always wait. Set it to about one odometry period (0.02
    s at 50 Hz) for the lowest latency; the pose then carries the extrapolation's error (the
    acceleration over that time: 0.1 mm at 0.5 m/s^2 over 20 ms)."""
    converged_std_m: float = 0.3
    """Converged (the pose's flag, saving the pose, the status) needs the heaviest particle
    cluster's position std below this [m], and also converged_min_weight and
    converged_yaw_std_rad (see ConvergenceParams)."""
    converged_min_weight: float = 0.95
    """Converged needs the heaviest particle cluster to hold at least this share of the weight
    (a cloud split between two rooms or two headings is not converged)."""
    converged_yaw_std_rad: float = 0.35
    """Converged needs the heaviest cluster's circular heading std sqrt(-2 ln R) below this
    [rad]."""
    pose_rate_hz: float = 50.0
    """Highest rate of poses between filter updates [Hz, in odometry stamp time]: each
    odometry sample yields a pose on loc/pose (the last update's map->odom correction applied
    to it, stamped with the sample's stamp), at most this often on average; 50 Hz passes every
    sample of a 50 Hz odometry (the default). 0: poses only at filter updates."""
    no_spectra_warn_s: float = 10.0
    """When scans keep coming but none has carried a usable spectrum (laser off, or no reading
    with a spectrum) for this long [s, scan stamp time], the localiser warns once and reports
    ``no_usable_spectra`` 1 with ``no_usable_spectra_s`` in its diagnostics until one does."""
    latency_window: int = 1000
    """Latency percentiles are over the last this many updates."""
    max_future_s: float = 1.0
    """A scan ending more than this after the newest odometry (plus max_time_rate times the
    local time since it came) is rejected as from the future; odometry likewise [s]."""
    max_scan_age_s: float = 5.0
    """A scan ending more than this before the newest odometry is rejected as stale (after a
    partition or a stall) [s]; 0 or lock-step: no limit (older than the odometry buffer is)."""
    max_time_rate: float = 10.0
    """Odometry stamps may advance at most this many times faster than the local clock."""
    max_odometry_speed_m_s: float = 5.0
    """An odometry step faster than this is a jump: the reference is rebased, particles stay."""
    max_odometry_yaw_rate_rad_s: float = 6.283
    """An odometry step turning faster than this [rad/s] is a jump (as max_odometry_speed_m_s)."""
    odometry_rebase_after: int = 25
    """This many consecutive consistent odometry samples rejected for their stamps mean the
    clock stepped: start a new time line (0: never)."""
    input_gap_s: float = 2.0
    """A pause longer than this between two scans (or two odometry samples) counts as a gap."""
    watchdog_stall_s: float = 5.0
    """The health token is withdrawn (the supervisor restarts the localiser as hung) when the
    main loop is stuck this long [s]. Idle waits tick it every 20 ms; the longest single step
    is one filter update: 0.58 s median, 0.97 s p99 for 100k particles and 36 bearings
    (benchmarks/reports/2026-12-14-bench-speed.md), so 5 s leaves a 5x margin."""
    ros2: LocaliserRos2Params = field(default_factory=LocaliserRos2Params)
    """ROS 2 outputs (/amcl_pose, /tf map->odom, /particle_cloud) and /initialpose, over
    rmw_zenoh beside our own keys (services/localiser/ros2_io.py); off by default."""

    def __post_init__(self) -> None:
        if not self.map and self.map_source == "folder":
            raise ValueError("map: the material map folder is required (or map_source: service)")
        if self.seed < 0:
            raise ValueError(f"seed: must be >= 0, got {self.seed}")
        positive = ("state_period_s", "diagnostics_period_s", "odometry_timeout_s",
                    "converged_std_m", "converged_yaw_std_rad", "max_future_s", "max_time_rate",
                    "max_odometry_speed_m_s", "max_odometry_yaw_rate_rad_s", "input_gap_s",
                    "watchdog_stall_s", "no_spectra_warn_s", "map_timeout_s")  # fmt: skip
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be finite and > 0, got {value}")
        if not (math.isfinite(self.odometry_extrapolate_s) and self.odometry_extrapolate_s >= 0):
            raise ValueError(
                f"odometry_extrapolate_s: must be finite and >= 0, got {self.odometry_extrapolate_s}"
            )
        if not (math.isfinite(self.max_scan_age_s) and self.max_scan_age_s >= 0):
            raise ValueError(f"max_scan_age_s: must be >= 0, got {self.max_scan_age_s}")
        if self.odometry_rebase_after < 0:
            raise ValueError(
                f"odometry_rebase_after: must be >= 0, got {self.odometry_rebase_after}"
            )
        for name in ("particles_rate_hz", "pose_rate_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: must be finite and >= 0, got {value}")
        if not 0.0 < self.converged_min_weight <= 1.0:
            raise ValueError(
                f"converged_min_weight: must be in (0, 1], got {self.converged_min_weight}"
            )
        if self.scan_capacity < 1 or self.latency_window < 1:
            raise ValueError(
                f"scan_capacity ({self.scan_capacity}) and latency_window "
                f"({self.latency_window}): must be >= 1"
            )

    def convergence(self) -> ConvergenceParams:
        """The filter's convergence test these settings describe (clustering at its defaults,
        the same as the offline runner's)."""
        return ConvergenceParams(
            min_mode_weight=self.converged_min_weight,
            max_position_std_m=self.converged_std_m,
            max_yaw_std_rad=self.converged_yaw_std_rad,
        )

    def odometry_policy(self) -> OdometryPolicy:
        """The odometry input policy these settings describe."""
        return OdometryPolicy(
            max_speed_m_s=self.max_odometry_speed_m_s,
            max_yaw_rate_rad_s=self.max_odometry_yaw_rate_rad_s,
            max_future_s=self.max_future_s,
            max_time_rate=self.max_time_rate,
            rebase_after=self.odometry_rebase_after,
        )

    @property
    def ring_capacity(self) -> int:
        return max(self.scan_capacity, LOCKSTEP_CAPACITY) if self.lockstep else self.scan_capacity


@dataclass(frozen=True)
class LocaliserConfig:
    """A parsed config file: bus, service settings, filter parameters (preset + overrides)."""

    bus: BusConfig
    params: LocaliserParams
    filter: FilterParams
    source: Path


def load_config(
    path: str | Path,
    root: str | None = None,
    connect: str | None = None,
    section: str = "localiser",
) -> LocaliserConfig:
    """Read ``path`` (sections ``bus`` and ``localiser``); --root/--connect override the bus.

    Every unknown key is a ConfigError naming the file and the key.
    """
    from raspectloc_common.sim.presets import load_preset

    path = Path(path)
    data = load_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping with sections 'bus' and '{section}'")
    unknown = sorted(set(data) - {"bus", section})
    if unknown:
        raise ConfigError(f"{path}: unknown section {unknown[0]!r} (known: bus, {section})")
    bus = from_mapping(BusConfig, data.get("bus"), f"{path}: bus")
    bus = _override_bus(bus, root, connect, path)
    if not isinstance(data.get(section) or {}, dict):
        raise ConfigError(f"{path}: {section}: expected a mapping")
    body = dict(data.get(section) or {})
    overrides = body.pop("filter", None) or {}
    params = from_mapping(LocaliserParams, body, f"{path}: {section}")
    where = f"{path}: {section}.filter"
    filter_params = _filter_params(load_preset(params.preset), overrides, where)
    return LocaliserConfig(bus, params, filter_params, path)


def _filter_params(preset: Any, overrides: Any, where: str) -> FilterParams:
    """Preset defaults, then the strictly checked ``filter:`` overrides."""
    from raspectloc_common.experiment import filter_params_for

    if not isinstance(overrides, dict):
        raise ConfigError(f"{where}: expected a mapping of FilterParams fields")
    parsed = from_mapping(FilterParams, overrides, where)
    return filter_params_for(preset, **{k: getattr(parsed, k) for k in overrides})


def _override_bus(bus: BusConfig, root: str | None, connect: str | None, path: Path) -> BusConfig:
    changes: dict[str, Any] = {}
    if root is not None:
        changes["root"] = root
    if connect is not None:
        changes["connect"] = (connect,)
    if not changes:
        return bus
    try:
        return replace(bus, **changes)
    except ConfigError as err:
        raise ConfigError(f"{path}: bus (command line): {err}") from err
