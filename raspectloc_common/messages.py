"""Typed messages that travel between the services.

Every message is a frozen, keyword-only dataclass whose constructor validates its content
(types, shapes consistent across fields, finiteness), so an invalid message cannot exist, on
the sending side or after decoding (``raspectloc_common.codec`` builds decoded messages through
the same constructors). Arrays are stored as read-only numpy arrays; a writeable input array is
copied, so later changes by the caller do not reach the message.

Each type carries class attributes:

- ``TYPE_NAME``: its name on the wire;
- ``VERSION``: its schema version, written to the payload header and checked on decode;
- ``ENCODING``: the Zenoh encoding ``application/msgpack;raspectloc.<Type>/<VERSION>``;
- ``MAX_BYTES``: the largest encoded payload accepted (checked before msgpack decoding).

Every message has a ``header: Header`` (sequence number, stamp in ns, frame). The schema
version is a property of the type, not of an instance, so ``Header`` holds only
``seq, stamp_ns, frame``; the codec writes ``v`` beside them on the wire. Messages compare
equal field by field (arrays by value, NaN equal to NaN, same dtype); they are not hashable.

Frames: ``"map"`` (= ground-truth frame), ``"odom"``, ``"robot"`` (the probe's bearings), a
sensor's own frame such as ``"lidar"`` (LidarScan angles; its mount places it on the robot).
"""

from __future__ import annotations

import hashlib
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import Any, ClassVar

import numpy as np

from raspectloc_common.spectra import SpectralAxis

INT64_MAX = 2**63 - 1
MAX_NAME_LEN = 64
MAX_TEXT_LEN = 4096
MAX_COUNTERS = 256

KiB = 1024
MiB = 1024 * KiB

# ErrorReply codes used by the services (the field accepts any short name).
ERR_BAD_REQUEST = "bad_request"
ERR_UNAVAILABLE = "unavailable"
ERR_INTERNAL = "internal"
ERR_REFUSED = "refused"  # added in 0.2: not authorised, or the instrument's interlock is open

_REGISTRY: dict[str, type[Message]] = {}
MESSAGE_TYPES: Mapping[str, type[Message]] = MappingProxyType(_REGISTRY)
"""Wire name -> message class, for every registered message type (read-only)."""


# ---------------------------------------------------------------- validation helpers


def _int(name: str, value: Any, lo: int = 0, hi: int = INT64_MAX) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name}: expected an integer, got {type(value).__name__} {value!r}")
    value = int(value)
    if not lo <= value <= hi:
        raise ValueError(f"{name}: expected an integer in [{lo}, {hi}], got {value}")
    return value


def _float(name: str, value: Any, lo: float = -math.inf, lo_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name}: expected a number, got {type(value).__name__} {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name}: expected a finite number, got {value}")
    if value < lo or (lo_open and value == lo):
        raise ValueError(f"{name}: expected a number {'>' if lo_open else '>='} {lo}, got {value}")
    return value


def _opt_float(name: str, value: Any, lo: float, lo_open: bool) -> float | None:
    return None if value is None else _float(name, value, lo, lo_open)


def _bool(name: str, value: Any) -> bool:
    if not isinstance(value, bool | np.bool_):
        raise TypeError(f"{name}: expected true or false, got {type(value).__name__} {value!r}")
    return bool(value)


def _str(name: str, value: Any, max_len: int = MAX_NAME_LEN, empty: bool = True) -> str:
    if not isinstance(value, str):
        raise TypeError(f"{name}: expected a string, got {type(value).__name__} {value!r}")
    if len(value) > max_len:
        raise ValueError(f"{name}: expected at most {max_len} characters, got {len(value)}")
    if not empty and not value:
        raise ValueError(f"{name}: expected a non-empty string")
    return value


def _array(name: str, value: Any, kinds: str, dtype: Any, ndim: int) -> np.ndarray:
    """Read-only array of ``dtype`` (``None`` = keep float32/float64) from ``value``."""
    arr = np.asarray(value)
    if arr.dtype.kind not in kinds:
        raise TypeError(f"{name}: expected dtype kind {kinds!r}, got {arr.dtype}")
    if arr.ndim != ndim:
        raise ValueError(f"{name}: expected a {ndim}-D array, got shape {arr.shape}")
    if dtype is None:
        dtype = np.float32 if arr.dtype == np.float32 else np.float64
    if arr.dtype.kind == "u" and arr.size and int(arr.max()) > INT64_MAX:
        raise ValueError(f"{name}: value {int(arr.max())} exceeds int64")
    out = np.asarray(arr, dtype=dtype)
    if out.flags.writeable:  # may alias the caller's array: copy so the message stays frozen
        out = out.copy()
        out.setflags(write=False)
    return out


def _spectra(value: Any) -> np.ndarray:
    """ProbeScan spectra: uint16 kept as uint16 (integer counts), else float32 / float64."""
    if isinstance(value, np.ndarray) and value.dtype == np.uint16:
        return _array("spectra", value, "u", np.uint16, 2)
    return _array("spectra", value, "iuf", None, 2)


def integer_counts(spectra: Any) -> np.ndarray:
    """``spectra`` as uint16 when that is lossless (every value an integer in 0..65535, as an
    instrument's ADC counts are), else unchanged: what a probe driver puts in a ProbeScan."""
    arr = np.asarray(spectra)
    if arr.dtype == np.uint16 or arr.size == 0:
        return arr
    if arr.dtype.kind == "f":
        if not np.all(np.isfinite(arr)):
            return arr
        lo, hi = float(arr.min()), float(arr.max())
        if lo < 0 or hi > 65535 or not np.array_equal(arr, np.rint(arr)):
            return arr
    elif arr.dtype.kind in "iu":
        if int(arr.min()) < 0 or int(arr.max()) > 65535:
            return arr
    else:
        return arr
    return arr.astype(np.uint16)


def _finite(name: str, arr: np.ndarray) -> None:
    if not np.all(np.isfinite(arr)):
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
        raise ValueError(f"{name}: expected finite values, got {arr[bad]} at {bad}")


def _covariance(name: str, value: Any) -> np.ndarray:
    cov = _array(name, value, "iuf", np.float64, 2)
    if cov.shape != (3, 3):
        raise ValueError(f"{name}: expected shape (3, 3), got {cov.shape}")
    _finite(name, cov)
    scale = 1.0 + float(np.max(np.abs(cov)))
    # np.allclose(cov, cov.T, rtol=0, atol=...) in one reduction: allclose's general form
    # was half of building a PoseEstimate, 50 times a second per robot (80 -> 43 us;
    # benchmarks/reports/2026-12-18-hot-paths-messages.md).
    if float(np.max(np.abs(cov - cov.T))) > 1e-9 * scale:
        raise ValueError(f"{name}: expected a symmetric matrix, got {cov.tolist()}")
    if np.any(np.diag(cov) < 0):
        raise ValueError(f"{name}: variances (diagonal) must be >= 0, got {np.diag(cov).tolist()}")
    return cov


def _set(obj: Any, name: str, value: Any) -> None:
    object.__setattr__(obj, name, value)


def _equal(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        if not (isinstance(a, np.ndarray) and isinstance(b, np.ndarray)):
            return False
        if a.dtype != b.dtype:
            return False
        return bool(np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"))
    return bool(a == b)


# ---------------------------------------------------------------- base types


@dataclass(frozen=True)
class Header:
    """Common header. seq: per-publisher counter; stamp_ns: time the data refers to [ns]."""

    seq: int = 0
    stamp_ns: int = 0
    frame: str = ""

    def __post_init__(self) -> None:
        _set(self, "seq", _int("header.seq", self.seq))
        _set(self, "stamp_ns", _int("header.stamp_ns", self.stamp_ns))
        _set(self, "frame", _str("header.frame", self.frame))


@dataclass(frozen=True)
class Pose2D:
    """Planar pose: x, y [m], yaw [rad] (not wrapped)."""

    x: float
    y: float
    yaw: float

    def __post_init__(self) -> None:
        for name in ("x", "y", "yaw"):
            _set(self, name, _float(f"pose.{name}", getattr(self, name)))


@dataclass(frozen=True)
class Twist2D:
    """Planar velocity in the robot frame: vx, vy [m/s], wz [rad/s]."""

    vx: float
    vy: float
    wz: float

    def __post_init__(self) -> None:
        for name in ("vx", "vy", "wz"):
            _set(self, name, _float(f"twist.{name}", getattr(self, name)))


class Message:
    """Base of all messages: class attributes, field-wise equality, registration."""

    TYPE_NAME: ClassVar[str]
    VERSION: ClassVar[int]
    ENCODING: ClassVar[str]
    MAX_BYTES: ClassVar[int]
    header: Header

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return all(_equal(getattr(self, f.name), getattr(other, f.name)) for f in fields(self))

    __hash__ = None  # type: ignore[assignment]

    def _check_header(self) -> None:
        if not isinstance(self.header, Header):
            raise TypeError(f"header: expected a Header, got {type(self.header).__name__}")


def _message(version: int, max_bytes: int):
    """Class decorator: frozen kw-only dataclass, versioned, registered in MESSAGE_TYPES."""

    def wrap(cls: type) -> type:
        cls = dataclass(frozen=True, eq=False, kw_only=True)(cls)
        cls.TYPE_NAME = cls.__name__
        cls.VERSION = version
        cls.ENCODING = f"application/msgpack;raspectloc.{cls.__name__}/{version}"
        cls.MAX_BYTES = max_bytes
        _REGISTRY[cls.__name__] = cls
        return cls

    return wrap


def _check_pose(name: str, value: Any) -> None:
    if not isinstance(value, Pose2D):
        raise TypeError(f"{name}: expected a Pose2D, got {type(value).__name__}")


# ---------------------------------------------------------------- data messages


@_message(version=1, max_bytes=32 * MiB)
class ProbeScan(Message):
    """One rotation (or one reading) of the Raman probe: R readings, n spectral bins.

    stamps_ns : ndarray int64, shape (R,), acquisition time of each reading [ns], >= 0
    bearings : ndarray float64, shape (R,), [rad], robot frame, finite
    ranges : ndarray float64, shape (R,), [m], >= 0; NaN = no range for that reading
    spectra : ndarray float32, float64 or uint16, shape (R, n), raw counts, finite. uint16
        (added in 0.2; ``integer_counts``): an instrument's integer counts as they are,
        written as byte-planar pixel-to-pixel differences on the wire (codec), which
        compresses about 40 % better in recordings than the same integers as float32;
        consumers convert to float.
    has_spectrum : ndarray bool, shape (R,); False = the reading has no spectrum (hit nothing
        or beyond the probe's range); its row of ``spectra`` is then meaningless (send zeros).
        A mask rather than NaN rows, so that any NaN in a spectrum is always a fault.
    axis : SpectralAxis, n wavenumbers [cm^-1]
    integration_time_s : float, [s], > 0
    laser_power_mw : float, [mW], >= 0
    probe_id : str, which probe (instrument name or sim preset)
    valid : ndarray bool, shape (R,), or None (added in 0.2; older payloads decode as None):
        False for a reading the driver flags as bad (a saturated pixel, a fault during its
        integration); the localiser takes no material evidence from it. None: all valid.
    temperature_c : ndarray float64, shape (R,), or None (added in 0.2; older payloads decode
        as None): the detector's temperature during each reading [degC], NaN where the
        instrument did not report one. None: no instrument temperature (simulated probes).
    """

    header: Header = field(default_factory=Header)
    stamps_ns: np.ndarray
    bearings: np.ndarray
    ranges: np.ndarray
    spectra: np.ndarray
    has_spectrum: np.ndarray
    axis: SpectralAxis
    integration_time_s: float
    laser_power_mw: float
    probe_id: str = ""
    valid: np.ndarray | None = None
    temperature_c: np.ndarray | None = None

    def __post_init__(self) -> None:
        self._check_header()
        if not isinstance(self.axis, SpectralAxis):
            raise TypeError(f"axis: expected a SpectralAxis, got {type(self.axis).__name__}")
        for name, value in self._readings().items():
            _set(self, name, value)
        t = _float("integration_time_s", self.integration_time_s, 0.0, True)
        _set(self, "integration_time_s", t)
        _set(self, "laser_power_mw", _float("laser_power_mw", self.laser_power_mw, 0.0))
        _set(self, "probe_id", _str("probe_id", self.probe_id))

    def _readings(self) -> dict[str, np.ndarray]:
        """Validated per-reading arrays, by field name."""
        out = {
            "stamps_ns": _array("stamps_ns", self.stamps_ns, "iu", np.int64, 1),
            "bearings": _array("bearings", self.bearings, "iuf", np.float64, 1),
            "ranges": _array("ranges", self.ranges, "iuf", np.float64, 1),
            "has_spectrum": _array("has_spectrum", self.has_spectrum, "b", np.bool_, 1),
            "spectra": _spectra(self.spectra),
        }
        names = ["bearings", "ranges", "has_spectrum"]
        if self.valid is not None:
            out["valid"] = _array("valid", self.valid, "b", np.bool_, 1)
            names.append("valid")
        if self.temperature_c is not None:
            out["temperature_c"] = _array("temperature_c", self.temperature_c, "iuf", np.float64, 1)
            if np.any(np.isinf(out["temperature_c"])):
                raise ValueError("temperature_c: expected finite values or NaN (not reported)")
            names.append("temperature_c")
        r = out["stamps_ns"].shape[0]
        for name in names:
            if out[name].shape[0] != r:
                raise ValueError(
                    f"{name}: expected {r} readings (as stamps_ns), got {out[name].shape[0]}"
                )
        if out["spectra"].shape != (r, self.axis.n):
            raise ValueError(
                f"spectra: expected shape ({r}, {self.axis.n}) (readings, axis bins), "
                f"got {out['spectra'].shape}"
            )
        if r and int(out["stamps_ns"].min()) < 0:
            raise ValueError(f"stamps_ns: expected values >= 0, got {int(out['stamps_ns'].min())}")
        _finite("bearings", out["bearings"])
        known = out["ranges"][~np.isnan(out["ranges"])]
        if not np.all(np.isfinite(known)) or np.any(known < 0):
            raise ValueError("ranges: expected finite values >= 0 or NaN (no range)")
        _finite("spectra", out["spectra"])
        return out

    @property
    def n_readings(self) -> int:
        return int(self.stamps_ns.shape[0])


@_message(version=1, max_bytes=1 * MiB)
class LidarScan(Message):
    """One planar lidar scan of B beams, taken at ``header.stamp_ns`` (acquisition time) in the
    sensor frame ``header.frame`` (e.g. "lidar").

    angles : ndarray float64, shape (B,), beam angles [rad, sensor frame], finite
    ranges : ndarray float64, shape (B,), [m], >= 0; NaN = no return. As in ROS LaserScan, a
        reader treats a value outside [range_min, range_max] as no return.
    range_min, range_max : float, [m], finite, 0 <= range_min < range_max
    mount : Pose2D, pose of the sensor frame in the robot base frame [m, m, rad]
    sensor_id : str, which lidar (device name or "sim-lidar")
    1 MiB holds about 65,000 beams.
    """

    header: Header = field(default_factory=Header)
    angles: np.ndarray
    ranges: np.ndarray
    range_min: float
    range_max: float
    mount: Pose2D = field(default_factory=lambda: Pose2D(0.0, 0.0, 0.0))
    sensor_id: str = ""

    def __post_init__(self) -> None:
        self._check_header()
        angles = _array("angles", self.angles, "iuf", np.float64, 1)
        ranges = _array("ranges", self.ranges, "iuf", np.float64, 1)
        if ranges.shape != angles.shape:
            raise ValueError(
                f"ranges: expected {angles.shape[0]} beams (as angles), got {ranges.shape[0]}"
            )
        _finite("angles", angles)
        known = ranges[~np.isnan(ranges)]
        if not np.all(np.isfinite(known)) or np.any(known < 0):
            raise ValueError("ranges: expected finite values >= 0 or NaN (no return)")
        lo = _float("range_min", self.range_min, 0.0)
        hi = _float("range_max", self.range_max)
        if not lo < hi:
            raise ValueError(f"range_max: expected a number > range_min ({lo}), got {hi}")
        _check_pose("mount", self.mount)
        _set(self, "angles", angles)
        _set(self, "ranges", ranges)
        _set(self, "range_min", lo)
        _set(self, "range_max", hi)
        _set(self, "sensor_id", _str("sensor_id", self.sensor_id))

    @property
    def n_beams(self) -> int:
        return int(self.angles.shape[0])


@_message(version=1, max_bytes=64 * KiB)
class Odometry(Message):
    """Robot pose in the odom frame, optional velocity and 3x3 covariance (x, y, yaw)."""

    header: Header = field(default_factory=Header)
    pose: Pose2D
    twist: Twist2D | None = None
    covariance: np.ndarray | None = None

    def __post_init__(self) -> None:
        self._check_header()
        _check_pose("pose", self.pose)
        if self.twist is not None and not isinstance(self.twist, Twist2D):
            raise TypeError(f"twist: expected a Twist2D or None, got {type(self.twist).__name__}")
        if self.covariance is not None:
            _set(self, "covariance", _covariance("covariance", self.covariance))


@_message(version=1, max_bytes=64 * KiB)
class Truth(Message):
    """Simulated ground-truth pose in the map frame."""

    header: Header = field(default_factory=Header)
    pose: Pose2D

    def __post_init__(self) -> None:
        self._check_header()
        _check_pose("pose", self.pose)


@_message(version=1, max_bytes=64 * KiB)
class Clock(Message):
    """Simulation time [ns]."""

    header: Header = field(default_factory=Header)
    sim_time_ns: int

    def __post_init__(self) -> None:
        self._check_header()
        _set(self, "sim_time_ns", _int("sim_time_ns", self.sim_time_ns))


@_message(version=1, max_bytes=64 * KiB)
class PoseEstimate(Message):
    """Localiser output in the map frame.

    header.stamp_ns is the time the estimate refers to (the last reading used, or for a pose
    between updates the odometry sample it is based on); update_stamp_ns is when it was made
    (latency = update_stamp_ns - header.stamp_ns).
    covariance : ndarray float64, shape (3, 3), [m^2, m^2, rad^2] (x, y, yaw)
    from_update (added in 0.2; older payloads decode as True, all they had): True for the
    pose of a filter update, False for a pose between updates (the last update's map->odom
    correction applied to newer odometry, its covariance grown by the motion since).
    """

    header: Header = field(default_factory=Header)
    pose: Pose2D
    covariance: np.ndarray
    particle_count: int
    converged: bool
    update_stamp_ns: int
    from_update: bool = True

    def __post_init__(self) -> None:
        self._check_header()
        _check_pose("pose", self.pose)
        _set(self, "covariance", _covariance("covariance", self.covariance))
        _set(self, "particle_count", _int("particle_count", self.particle_count))
        _set(self, "converged", _bool("converged", self.converged))
        _set(self, "update_stamp_ns", _int("update_stamp_ns", self.update_stamp_ns))
        _set(self, "from_update", _bool("from_update", self.from_update))


@_message(version=1, max_bytes=24 * MiB)
class ParticleCloud(Message):
    """Particles in the map frame.

    poses : ndarray float32 or float64, shape (N, 3), [m, m, rad], finite
    weights : ndarray float32 or float64, shape (N,), finite, >= 0
    """

    header: Header = field(default_factory=Header)
    poses: np.ndarray
    weights: np.ndarray

    def __post_init__(self) -> None:
        self._check_header()
        poses = _array("poses", self.poses, "iuf", None, 2)
        weights = _array("weights", self.weights, "iuf", None, 1)
        if poses.shape[1:] != (3,):
            raise ValueError(f"poses: expected shape (N, 3), got {poses.shape}")
        if weights.shape[0] != poses.shape[0]:
            raise ValueError(
                f"weights: expected {poses.shape[0]} values (one per pose), got {weights.shape[0]}"
            )
        _finite("poses", poses)
        _finite("weights", weights)
        if np.any(weights < 0):
            raise ValueError(f"weights: expected values >= 0, got {float(weights.min())}")
        _set(self, "poses", poses)
        _set(self, "weights", weights)


def _counters(name: str, value: Any) -> Mapping[str, int | float]:
    if not isinstance(value, Mapping):
        raise TypeError(f"{name}: expected a mapping of name -> number, got {type(value).__name__}")
    if len(value) > MAX_COUNTERS:
        raise ValueError(f"{name}: expected at most {MAX_COUNTERS} entries, got {len(value)}")
    out: dict[str, int | float] = {}
    for key, number in value.items():
        _str(f"{name} key", key, empty=False)
        if isinstance(number, bool) or not isinstance(number, numbers.Real):
            raise TypeError(f"{name}[{key!r}]: expected a number, got {type(number).__name__}")
        if isinstance(number, numbers.Integral):
            out[key] = _int(f"{name}[{key!r}]", number, -INT64_MAX - 1)
        else:
            out[key] = _float(f"{name}[{key!r}]", number)
    return MappingProxyType(out)


@_message(version=1, max_bytes=256 * KiB)
class Diagnostics(Message):
    """Counters of one service, e.g. scans_received, scans_dropped, payloads_rejected,
    last_latency_s. counters : mapping str -> int or finite float (at most 256 entries)."""

    header: Header = field(default_factory=Header)
    service: str
    counters: Mapping[str, int | float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._check_header()
        _set(self, "service", _str("service", self.service, empty=False))
        _set(self, "counters", _counters("counters", self.counters))


# ---------------------------------------------------------------- service requests / replies


@_message(version=1, max_bytes=64 * KiB)
class SetPoseRequest(Message):
    """Re-initialise the filter around ``pose`` (map frame) with ``covariance`` (3, 3)."""

    header: Header = field(default_factory=Header)
    pose: Pose2D
    covariance: np.ndarray

    def __post_init__(self) -> None:
        self._check_header()
        _check_pose("pose", self.pose)
        _set(self, "covariance", _covariance("covariance", self.covariance))


@_message(version=1, max_bytes=64 * KiB)
class GlobalLocaliseRequest(Message):
    """Re-initialise the filter uniformly over free space (global localisation)."""

    header: Header = field(default_factory=Header)

    def __post_init__(self) -> None:
        self._check_header()


@_message(version=1, max_bytes=64 * KiB)
class StatusRequest(Message):
    """Ask a service for its status."""

    header: Header = field(default_factory=Header)

    def __post_init__(self) -> None:
        self._check_header()


@_message(version=1, max_bytes=256 * KiB)
class StatusReply(Message):
    """Status of a service: state name (e.g. "running"), converged flag, last pose if any
    (map frame) and counters (as in Diagnostics)."""

    header: Header = field(default_factory=Header)
    service: str
    state: str
    converged: bool = False
    pose: Pose2D | None = None
    counters: Mapping[str, int | float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._check_header()
        _set(self, "service", _str("service", self.service, empty=False))
        _set(self, "state", _str("state", self.state, empty=False))
        _set(self, "converged", _bool("converged", self.converged))
        if self.pose is not None:
            _check_pose("pose", self.pose)
        _set(self, "counters", _counters("counters", self.counters))


@_message(version=1, max_bytes=64 * KiB)
class ProbeConfigRequest(Message):
    """Change the probe's acquisition settings; None leaves a setting unchanged (both None =
    just report the current settings). integration_time_s > 0 [s]; laser_power_mw >= 0 [mW].

    arm_laser (added in 0.2, default False): also switch the laser on, which the probe does only
    when ``arm_token`` matches its configured token and its driver's interlock is closed (the
    laser stays off after a reconnect or a watchdog trip until such a request).
    """

    header: Header = field(default_factory=Header)
    integration_time_s: float | None = None
    laser_power_mw: float | None = None
    arm_laser: bool = False
    arm_token: str = ""

    def __post_init__(self) -> None:
        self._check_header()
        t = _opt_float("integration_time_s", self.integration_time_s, 0.0, True)
        _set(self, "integration_time_s", t)
        _set(self, "laser_power_mw", _opt_float("laser_power_mw", self.laser_power_mw, 0.0, False))
        _set(self, "arm_laser", _bool("arm_laser", self.arm_laser))
        _set(self, "arm_token", _str("arm_token", self.arm_token, max_len=256))
        if self.arm_laser and self.laser_power_mw == 0:
            raise ValueError("arm_laser: cannot arm the laser and set laser_power_mw 0 at once")


@_message(version=1, max_bytes=64 * KiB)
class ProbeConfigReply(Message):
    """The probe's settings after a ProbeConfigRequest was applied; laser_on (added in 0.2):
    whether the laser is emitting, None when the driver cannot tell; interlock_closed (added in
    0.2): whether the laser's interlock allows it to fire, None when there is no interlock signal
    (or the driver cannot tell)."""

    header: Header = field(default_factory=Header)
    probe_id: str
    integration_time_s: float
    laser_power_mw: float
    laser_on: bool | None = None
    interlock_closed: bool | None = None

    def __post_init__(self) -> None:
        self._check_header()
        _set(self, "probe_id", _str("probe_id", self.probe_id))
        _set(
            self,
            "integration_time_s",
            _float("integration_time_s", self.integration_time_s, 0.0, True),
        )
        _set(self, "laser_power_mw", _float("laser_power_mw", self.laser_power_mw, 0.0))
        if self.laser_on is not None:
            _set(self, "laser_on", _bool("laser_on", self.laser_on))
        if self.interlock_closed is not None:
            _set(self, "interlock_closed", _bool("interlock_closed", self.interlock_closed))


@_message(version=1, max_bytes=64 * KiB)
class Ack(Message):
    """Success reply to a command; ``message`` is optional detail for a human."""

    header: Header = field(default_factory=Header)
    message: str = ""

    def __post_init__(self) -> None:
        self._check_header()
        _set(self, "message", _str("message", self.message, MAX_TEXT_LEN))


@_message(version=1, max_bytes=64 * KiB)
class ErrorReply(Message):
    """Failure reply to any request: short ``code`` (ERR_* constants) and a human message."""

    header: Header = field(default_factory=Header)
    code: str
    message: str = ""

    def __post_init__(self) -> None:
        self._check_header()
        _set(self, "code", _str("code", self.code, empty=False))
        _set(self, "message", _str("message", self.message, MAX_TEXT_LEN))


# ---------------------------------------------------------------- replay control


REPLAY_COMMANDS = ("status", "pause", "resume", "step")


@_message(version=1, max_bytes=64 * KiB)
class ReplayControlRequest(Message):
    """Control a replay: ``command`` one of REPLAY_COMMANDS; ``count`` messages to publish for
    "step" (>= 1; the replay stays paused afterwards), ignored otherwise."""

    header: Header = field(default_factory=Header)
    command: str
    count: int = 1

    def __post_init__(self) -> None:
        self._check_header()
        if self.command not in REPLAY_COMMANDS:
            raise ValueError(f"command: expected one of {REPLAY_COMMANDS}, got {self.command!r}")
        _set(self, "count", _int("count", self.count, 1))


@_message(version=1, max_bytes=64 * KiB)
class ReplayControlReply(Message):
    """State of a replay after a request: ``state`` "playing", "paused" or "finished";
    ``published`` messages so far (this pass), ``total`` in the selection, ``position_ns`` the
    log time of the last published message [ns] (0 before the first)."""

    header: Header = field(default_factory=Header)
    state: str
    published: int
    total: int
    position_ns: int = 0

    def __post_init__(self) -> None:
        self._check_header()
        _set(self, "state", _str("state", self.state, empty=False))
        _set(self, "published", _int("published", self.published))
        _set(self, "total", _int("total", self.total))
        _set(self, "position_ns", _int("position_ns", self.position_ns))


MAP_MAX_ARCHIVE_BYTES = 32 * MiB - 64 * KiB
"""Largest map archive a MapReply carries, so that the reply stays within the 32 MiB every
message type keeps to (the CVSSP floor's archive is 0.75 MB)."""


@_message(version=1, max_bytes=64 * KiB)
class MapRequest(Message):
    """Ask for the material map (``srv/map/get``)."""

    header: Header = field(default_factory=Header)

    def __post_init__(self) -> None:
        self._check_header()


@_message(version=1, max_bytes=MAP_MAX_ARCHIVE_BYTES + 64 * KiB)
class MapReply(Message):
    """The material map as an archive (``raspectloc_common.map_archive``: a tar of the map
    folder); ``source`` says where the server got it (e.g. "run.mcap:map.tar"); ``sha256`` is
    the archive's digest (hex), checked here, so a damaged archive does not decode."""

    header: Header = field(default_factory=Header)
    source: str
    media_type: str
    archive: bytes
    sha256: str

    def __post_init__(self) -> None:
        self._check_header()
        _set(self, "source", _str("source", self.source, MAX_TEXT_LEN, empty=False))
        _set(self, "media_type", _str("media_type", self.media_type, empty=False))
        if not isinstance(self.archive, bytes | bytearray | memoryview):
            raise TypeError(f"archive: expected bytes, got {type(self.archive).__name__}")
        _set(self, "archive", bytes(self.archive))
        if not 0 < len(self.archive) <= MAP_MAX_ARCHIVE_BYTES:
            raise ValueError(
                f"archive: expected 1 to {MAP_MAX_ARCHIVE_BYTES} bytes, got {len(self.archive)}"
            )
        _set(self, "sha256", _str("sha256", self.sha256, empty=False))
        if len(self.sha256) != 64 or any(c not in "0123456789abcdef" for c in self.sha256):
            raise ValueError(f"sha256: expected 64 lowercase hex digits, got {self.sha256!r}")
        digest = hashlib.sha256(self.archive).hexdigest()
        if digest != self.sha256:  # a damaged archive cannot pass for the map
            raise ValueError(f"sha256: {self.sha256} is not the archive's digest {digest}")
