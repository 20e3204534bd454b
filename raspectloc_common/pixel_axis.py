"""A spectrometer's pixel axis and the driver step that puts its counts on a library's axis.

A dispersive Raman spectrometer reports counts per detector pixel. Its EEPROM (or a
calibration file) holds the laser wavelength and a cubic polynomial giving the wavelength seen
by pixel p = 0..N-1::

    wavelength_nm(p) = c0 + c1 p + c2 p^2 + c3 p^3
    raman_shift(p)   = 1e7 / laser_nm - 1e7 / wavelength_nm(p)      [cm^-1]

(Stokes shift: light at longer wavelengths than the laser has positive shift.) A driver turns
the pixel counts into a spectrum on the library's ``SpectralAxis`` with ``to_library_axis``.

This module is driver side: it imports nothing from the simulator, so a real instrument driver
uses exactly what the simulated one does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.polynomial import polynomial as P
from numpy.typing import ArrayLike, NDArray

from raspectloc_common.spectra import SpectralAxis, as_spectra, resample

__all__ = ["PixelCalibration", "to_library_axis"]

ResampleMethod = Literal["bin", "linear"]


@dataclass(frozen=True)
class PixelCalibration:
    """Wavelength calibration of a detector of ``pixels`` pixels (see the module docstring)."""

    laser_nm: float
    """Excitation laser wavelength [nm]."""
    wavelength_coeffs: tuple[float, float, float, float]
    """(c0, c1, c2, c3): wavelength_nm(p) = sum c_k p^k for pixel p = 0..pixels-1 [nm]."""
    pixels: int
    """Number of detector pixels N (>= 2)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.laser_nm) and self.laser_nm > 0):
            raise ValueError(f"laser_nm must be finite and > 0, got {self.laser_nm!r}")
        coeffs = tuple(float(c) for c in self.wavelength_coeffs)
        if len(coeffs) != 4 or not all(math.isfinite(c) for c in coeffs):
            raise ValueError(
                f"wavelength_coeffs must be 4 finite numbers (c0..c3), got {self.wavelength_coeffs!r}"
            )
        object.__setattr__(self, "wavelength_coeffs", coeffs)
        if isinstance(self.pixels, bool) or int(self.pixels) != self.pixels or self.pixels < 2:
            raise ValueError(f"pixels must be an integer >= 2, got {self.pixels!r}")
        self.wavenumbers()  # a calibration whose shift does not increase is refused here

    def wavelengths_nm(self) -> NDArray[np.float64]:
        """Wavelength of every pixel, shape (pixels,), [nm]."""
        return P.polyval(np.arange(int(self.pixels), dtype=np.float64), self.wavelength_coeffs)

    def wavenumbers(self) -> NDArray[np.float64]:
        """Raman shift of every pixel, shape (pixels,), [cm^-1]; strictly increasing.

        Raises ValueError naming ``wavelength_coeffs`` when a wavelength is not positive or the
        shift does not increase strictly with the pixel index.
        """
        wl = self.wavelengths_nm()
        if np.any(wl <= 0):
            i = int(np.argmax(wl <= 0))
            raise ValueError(
                f"wavelength_coeffs {self.wavelength_coeffs}: wavelength of pixel {i} is "
                f"{wl[i]:g} nm (must be > 0)"
            )
        shift = 1e7 / self.laser_nm - 1e7 / wl
        bad = np.diff(shift) <= 0
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(
                f"wavelength_coeffs {self.wavelength_coeffs}: Raman shift not strictly increasing "
                f"at pixel {i + 1} ({shift[i]:g} -> {shift[i + 1]:g} cm^-1)"
            )
        return shift


def to_library_axis(
    counts: ArrayLike,
    pixel_wavenumbers: ArrayLike,
    axis: SpectralAxis,
    method: ResampleMethod = "bin",
) -> NDArray[np.float64]:
    """Counts (K, N) per pixel as spectra (K, axis.n) on the library's ``axis``.

    pixel_wavenumbers : (N,) strictly increasing Raman shift of each pixel [cm^-1] (from the
    calibration the driver believes). ``axis`` must lie within the pixel axis' range.

    method "bin" (default): each library point takes the mean of the piecewise-linear counts
    over its bin (edges halfway to its neighbours, the end bins as wide as their neighbours'
    and clipped to the pixel range). With
    pixels finer than the library bins (1024 pixels over ~1400 cm^-1 against 512 points over
    ~1140 cm^-1) every pixel's photons count, so the shot noise per point falls by about the
    square root of the pixels per bin, where point interpolation would drop the pixels between
    library points; with pixels coarser than the bins it tends to linear interpolation. The
    result stays in counts per pixel (a flat spectrum stays flat). "linear": plain linear
    interpolation at the library points (``spectra.resample``). A 1-D ``counts`` gives a 1-D
    result. Inputs are never modified.
    """
    if method not in ("bin", "linear"):
        raise ValueError(f"method: expected 'bin' or 'linear', got {method!r}")
    x = np.asarray(pixel_wavenumbers, dtype=np.float64)
    try:
        pix = SpectralAxis(x)
    except ValueError as err:
        raise ValueError(f"pixel_wavenumbers: {err}") from err
    y, was_1d = as_spectra(counts, pix.n, name="counts")
    tol = 1e-9 * (pix.max - pix.min)
    if axis.min < pix.min - tol or axis.max > pix.max + tol:
        raise ValueError(
            f"axis: library range {axis.min:g}..{axis.max:g} cm^-1 lies outside the pixel range "
            f"{pix.min:g}..{pix.max:g} cm^-1 (pixel_wavenumbers)"
        )
    if method == "linear":
        out = resample(y, pix, axis, fill=None)
        return out[0] if was_1d else out
    t = axis.wavenumbers
    edges = np.concatenate(
        ([1.5 * t[0] - 0.5 * t[1]], 0.5 * (t[1:] + t[:-1]), [1.5 * t[-1] - 0.5 * t[-2]])
    )
    edges = np.clip(edges, pix.min, pix.max)  # > 0 wide: the axis lies within the pixels'
    cum = _cumulative_integral(y, pix.wavenumbers, edges)
    mean = np.diff(cum, axis=1) / np.diff(edges)
    return mean[0] if was_1d else mean


def _cumulative_integral(
    y: NDArray[np.float64], x: NDArray[np.float64], at: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Integral from x[0] to each ``at`` (within [x[0], x[-1]]) of the piecewise-linear rows y."""
    dx = np.diff(x)
    seg = 0.5 * (y[:, 1:] + y[:, :-1]) * dx
    nodes = np.concatenate((np.zeros((y.shape[0], 1)), np.cumsum(seg, axis=1)), axis=1)
    j = np.clip(np.searchsorted(x, at, side="right") - 1, 0, x.size - 2)
    u = at - x[j]
    slope = (y[:, j + 1] - y[:, j]) / dx[j]
    return nodes[:, j] + y[:, j] * u + 0.5 * slope * u * u
