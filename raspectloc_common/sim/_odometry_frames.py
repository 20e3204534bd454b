"""Helpers shared by the simulated odometry models: the output stamp grid and pose chaining."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from raspectloc_common.geometry import wrap_angle

# Output-grid slack [s]: a stamp within this of the truth's end counts as the end.
_STAMP_EPS = 1e-9


def output_stamps(t0: float, t1: float, rate_hz: float) -> NDArray[np.float64]:
    """``t0 + k / rate_hz`` over [t0, t1], plus ``t1`` if the grid does not land on it [s]."""
    n = int(math.floor((t1 - t0) * rate_hz + _STAMP_EPS)) + 1
    stamps = t0 + np.arange(n) / rate_hz
    stamps = stamps[stamps < t1 + _STAMP_EPS]
    stamps[-1] = min(stamps[-1], t1)
    if t1 - stamps[-1] > _STAMP_EPS:
        stamps = np.append(stamps, t1)
    return stamps


def chain(start: NDArray, increments: NDArray) -> NDArray[np.float64]:
    """Poses start, start ⊕ inc0, start ⊕ inc0 ⊕ inc1, ...: shape (K + 1, 3), vectorised.

    start : shape (3,), increments : shape (K, 3), each in the previous pose's frame.
    """
    yaw = start[2] + np.concatenate([[0.0], np.cumsum(increments[:, 2])])
    c, s = np.cos(yaw[:-1]), np.sin(yaw[:-1])
    dx = c * increments[:, 0] - s * increments[:, 1]
    dy = s * increments[:, 0] + c * increments[:, 1]
    x = start[0] + np.concatenate([[0.0], np.cumsum(dx)])
    y = start[1] + np.concatenate([[0.0], np.cumsum(dy)])
    return np.column_stack([x, y, wrap_angle(yaw)])
