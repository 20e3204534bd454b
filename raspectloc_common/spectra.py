"""Spectral axis and preprocessing.

(Skeleton: ``SpectralAxis`` is the shared type; the preprocessing pipeline is added here.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class SpectralAxis:
    """Raman shift axis.

    wavenumbers : ndarray, shape (n,), [cm^-1], strictly increasing and finite.
    """

    wavenumbers: np.ndarray

    def __post_init__(self) -> None:
        wn = np.asarray(self.wavenumbers, dtype=np.float64)
        if wn.ndim != 1 or wn.size < 2:
            raise ValueError(f"wavenumbers: expected a 1-D array of at least 2 values, got shape {wn.shape}")
        if not np.all(np.isfinite(wn)):
            raise ValueError("wavenumbers: contains NaN or infinite values")
        if np.any(np.diff(wn) <= 0):
            i = int(np.argmax(np.diff(wn) <= 0))
            raise ValueError(f"wavenumbers: not strictly increasing at index {i + 1} ({wn[i]} -> {wn[i + 1]})")
        wn = wn.copy()
        wn.setflags(write=False)
        object.__setattr__(self, "wavenumbers", wn)

    @classmethod
    def linear(cls, start: float, stop: float, n: int) -> SpectralAxis:
        """Evenly spaced axis from ``start`` to ``stop`` cm^-1 inclusive, ``n`` points."""
        return cls(np.linspace(start, stop, int(n)))

    @property
    def n(self) -> int:
        return int(self.wavenumbers.size)

    @property
    def min(self) -> float:
        return float(self.wavenumbers[0])

    @property
    def max(self) -> float:
        return float(self.wavenumbers[-1])

    def same_as(self, other: SpectralAxis, atol: float = 1e-6) -> bool:
        """True when both axes have the same points (within ``atol`` cm^-1)."""
        return self.n == other.n and bool(np.allclose(self.wavenumbers, other.wavenumbers, rtol=0, atol=atol))

    def __eq__(self, other: object) -> bool:
        return isinstance(other, SpectralAxis) and self.same_as(other)

    def __hash__(self) -> int:
        return hash((self.n, round(self.min, 6), round(self.max, 6)))

    def __len__(self) -> int:
        return self.n
