"""Range checks shared by the simulator's parameter classes."""

from __future__ import annotations

import math


def check_range(name: str, pair: tuple[float, float], lo: float = 0.0) -> None:
    """``pair`` (min, max) finite with lo <= min <= max, else a ValueError naming ``name``."""
    a, b = pair
    if not (math.isfinite(a) and math.isfinite(b) and lo <= a <= b):
        raise ValueError(f"{name} must be finite with {lo} <= min <= max, got {pair!r}")
