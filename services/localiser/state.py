"""The localiser's saved pose: written atomically, read back strictly.

The file is JSON (one small object, readable by a human)::

    {"format": "raspectloc.localiser_state", "version": 1, "stamp_ns": 12000000000,
     "pose": [x, y, yaw], "covariance": [[..3..], [..3..], [..3..]], "saved_unix_s": 1.7e9}

``save_state`` writes a temporary file in the same folder, fsyncs it and renames it over the
old one (``os.replace`` is atomic on POSIX), so a crash mid-write leaves the previous state
(and at most a temporary file, removed by a later save once it is ``STALE_TEMP_S`` old).
``load_state`` turns every defect of the file (missing, unreadable, too large, not UTF-8, not
JSON, wrong fields) into a ``StateError``, so a damaged file makes the localiser fall back
(its ``initial.fallback``), never fail to start.
"""

from __future__ import annotations

import glob
import json
import math
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from raspectloc_common.errors import RaSpectLocError

FORMAT = "raspectloc.localiser_state"
VERSION = 1
MAX_BYTES = 64 * 1024
"""A state file is a few hundred bytes; anything larger is not one (and is not read whole)."""
STALE_TEMP_S = 60.0
"""A temporary file of a save this old was left by a crash: the next save removes it [s]."""


class StateError(RaSpectLocError):
    """The state file is missing, unreadable or invalid (the message says which and why)."""


@dataclass(frozen=True)
class SavedPose:
    """pose : (3,) [m, m, rad]; covariance : (3, 3) [m^2, m^2, rad^2]; stamp_ns : int [ns];
    odom : (3,) odometry pose at the same instant in the odometry source's own frame (as it
    reports poses when saved, without the localiser's jump correction), or None (older files)."""

    pose: np.ndarray
    covariance: np.ndarray
    stamp_ns: int
    odom: np.ndarray | None = None

    def sigma(self, floor: np.ndarray | tuple[float, float, float]) -> np.ndarray:
        """Standard deviations (3,) from the covariance diagonal, at least ``floor``."""
        return np.maximum(np.sqrt(np.clip(np.diag(self.covariance), 0.0, None)), floor)


def save_state(path: str | Path, saved: SavedPose) -> None:
    """Write ``saved`` to ``path`` atomically (temp file in the same folder, fsync, replace)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    body = {
        "format": FORMAT,
        "version": VERSION,
        "stamp_ns": int(saved.stamp_ns),
        "pose": [float(v) for v in saved.pose],
        "covariance": [[float(v) for v in row] for row in np.asarray(saved.covariance)],
        "odom": None if saved.odom is None else [float(v) for v in saved.odom],
        "saved_unix_s": time.time(),
    }
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(body, f)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _remove_stale_temps(path)
    try:  # make the rename itself durable; not every file system allows opening a folder
        dir_fd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dir_fd)
    except OSError:
        pass
    finally:
        os.close(dir_fd)


def _remove_stale_temps(path: Path) -> None:
    """Remove temporary files of earlier saves of ``path`` older than ``STALE_TEMP_S`` (left by
    a crash mid-write; younger ones may belong to a save in progress)."""
    cutoff = time.time() - STALE_TEMP_S
    for tmp in path.parent.glob(f".{glob.escape(path.name)}.*.tmp"):
        try:
            if tmp.stat().st_mtime < cutoff:
                tmp.unlink()
        except OSError:
            pass  # gone already, or not ours to remove: harmless


def load_state(path: str | Path) -> SavedPose:
    """Read a state file; any defect raises ``StateError`` naming the file and the reason."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_BYTES + 1)
    except FileNotFoundError:
        raise StateError(f"{path}: no saved state (file missing)") from None
    except OSError as err:
        raise StateError(f"{path}: cannot read: {err.strerror or err}") from err
    if len(raw) > MAX_BYTES:
        raise StateError(f"{path}: larger than {MAX_BYTES} bytes: not a localiser state file")
    try:
        body = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as err:
        raise StateError(f"{path}: not UTF-8 text ({err.reason} at byte {err.start})") from err
    except (ValueError, RecursionError) as err:  # RecursionError: absurdly nested arrays
        raise StateError(f"{path}: not valid JSON ({str(err)[:200]})") from err
    if not isinstance(body, dict) or body.get("format") != FORMAT:
        raise StateError(f"{path}: not a localiser state file (format {FORMAT!r} expected)")
    if body.get("version") != VERSION:
        raise StateError(f"{path}: unsupported version {body.get('version')!r} (know {VERSION})")
    pose = _numbers(path, body, "pose", (3,))
    cov = _numbers(path, body, "covariance", (3, 3))
    if not np.allclose(cov, cov.T, atol=1e-9) or np.any(np.diag(cov) < 0):
        raise StateError(f"{path}: covariance must be symmetric with a non-negative diagonal")
    stamp = body.get("stamp_ns")
    if isinstance(stamp, bool) or not isinstance(stamp, int) or stamp < 0:
        raise StateError(f"{path}: stamp_ns must be an integer >= 0, got {stamp!r}")
    odom = None if body.get("odom") is None else _numbers(path, body, "odom", (3,))
    return SavedPose(pose, cov, stamp, odom)


def _numbers(path: Path, body: dict, key: str, shape: tuple[int, ...]) -> np.ndarray:
    value = body.get(key)
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != shape or not all(math.isfinite(v) for v in arr.ravel()):
        raise StateError(f"{path}: {key} must be {shape} finite numbers, got {value!r}")
    return arr
