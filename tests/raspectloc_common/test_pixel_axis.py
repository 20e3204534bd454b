"""Pixel calibration (wavelength polynomial -> Raman shift) and the driver's resample."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad

from raspectloc_common.pixel_axis import PixelCalibration, to_library_axis
from raspectloc_common.spectra import SpectralAxis

CAL = PixelCalibration(785.0, (788.0933, 0.0975849, -2.0e-6, 0.0), 1024)


def test_wavelengths_and_shift_from_the_formula():
    p = np.arange(1024.0)
    wl = 788.0933 + 0.0975849 * p - 2.0e-6 * p**2
    np.testing.assert_allclose(CAL.wavelengths_nm(), wl, rtol=1e-14)
    np.testing.assert_allclose(CAL.wavenumbers(), 1e7 / 785.0 - 1e7 / wl, rtol=1e-12)
    assert CAL.wavenumbers()[0] == pytest.approx(50.0, abs=0.01)
    assert CAL.wavenumbers()[-1] == pytest.approx(1450.0, abs=0.01)
    assert np.all(np.diff(CAL.wavenumbers()) > 0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"laser_nm": 0.0}, "laser_nm must be finite and > 0"),
        ({"wavelength_coeffs": (790.0, 0.1, 0.0)}, "wavelength_coeffs must be 4 finite"),
        ({"wavelength_coeffs": (790.0, np.nan, 0.0, 0.0)}, "wavelength_coeffs must be 4 finite"),
        ({"pixels": 1}, "pixels must be an integer >= 2"),
        ({"pixels": 10.5}, "pixels must be an integer >= 2"),
        ({"wavelength_coeffs": (890.0, -0.1, 0.0, 0.0)}, r"not strictly increasing at pixel 1"),
        ({"wavelength_coeffs": (790.0, 0.1, -1e-4, 0.0)}, r"not strictly increasing at pixel"),
        ({"wavelength_coeffs": (-1.0, 0.0001, 0.0, 0.0)}, r"wavelength of pixel 0 is -1 nm"),
    ],
)
def test_bad_calibration(kwargs, match):
    args = {"laser_nm": 785.0, "wavelength_coeffs": (788.0, 0.1, 0.0, 0.0), "pixels": 1024}
    with pytest.raises(ValueError, match=match):
        PixelCalibration(**{**args, **kwargs})


def test_linear_method_is_plain_interpolation():
    x = CAL.wavenumbers()
    counts = np.vstack([np.sin(x / 50.0), x**2])
    axis = SpectralAxis.linear(146.7885, 1284.808, 512)
    out = to_library_axis(counts, x, axis, method="linear")
    for row, ref in zip(out, counts, strict=True):
        np.testing.assert_allclose(row, np.interp(axis.wavenumbers, x, ref), rtol=1e-12)


def test_bin_method_is_the_bin_mean_of_the_interpolant():
    x = CAL.wavenumbers()
    y = 1000.0 + 500.0 * np.sin(x / 13.0)
    axis = SpectralAxis(np.sort(np.random.default_rng(0).uniform(200.0, 1200.0, 40)))
    out = to_library_axis(y, x, axis)
    t = axis.wavenumbers
    edges = np.concatenate(([1.5 * t[0] - 0.5 * t[1]], (t[1:] + t[:-1]) / 2,
                            [1.5 * t[-1] - 0.5 * t[-2]]))  # fmt: skip
    for i in range(axis.n):
        a, b = edges[i], edges[i + 1]
        ref = quad(lambda v: np.interp(v, x, y), a, b, limit=200, points=x[(x > a) & (x < b)])[0]
        assert out[i] == pytest.approx(ref / (b - a), rel=1e-9)
    assert out.shape == (40,)


def test_bin_method_keeps_flat_and_linear_spectra_and_lowers_noise():
    x = CAL.wavenumbers()
    axis = SpectralAxis.linear(146.7885, 1284.808, 512)
    flat = to_library_axis(np.full((2, x.size), 7.0), x, axis)
    np.testing.assert_allclose(flat, 7.0, rtol=1e-12)
    lin = to_library_axis(3.0 * x + 1.0, x, axis)  # mean of a line over a centred bin
    np.testing.assert_allclose(lin[1:-1], 3.0 * axis.wavenumbers[1:-1] + 1.0, rtol=1e-10)
    # Axis touching the pixel ends: the end bins are clipped, still finite.
    end = SpectralAxis.linear(x[0], x[-1], 300)
    assert np.all(np.isfinite(to_library_axis(x, x, end)))
    noise = np.random.default_rng(1).standard_normal((200, x.size))
    assert to_library_axis(noise, x, axis).std() < 0.85 * to_library_axis(
        noise, x, axis, method="linear"
    ).std()


def test_inputs_untouched_and_errors_name_arguments():
    x = CAL.wavenumbers()
    counts = np.ones((3, x.size))
    x0, c0 = x.copy(), counts.copy()
    axis = SpectralAxis.linear(146.7885, 1284.808, 512)
    to_library_axis(counts, x, axis)
    np.testing.assert_array_equal(counts, c0)
    np.testing.assert_array_equal(x, x0)
    with pytest.raises(ValueError, match=r"axis: library range 20..1284.81 cm\^-1 .* pixel range 50"):
        to_library_axis(counts, x, SpectralAxis.linear(20.0, 1284.808, 10))
    with pytest.raises(ValueError, match=r"counts: expected shape \(k, 1024\)"):
        to_library_axis(np.ones((3, 10)), x, axis)
    with pytest.raises(ValueError, match="pixel_wavenumbers: wavenumbers: not strictly"):
        to_library_axis(counts, x[::-1], axis)
    with pytest.raises(ValueError, match="method: expected 'bin' or 'linear'"):
        to_library_axis(counts, x, axis, method="cubic")
    bad = counts.copy()
    bad[1, 5] = np.nan
    with pytest.raises(ValueError, match="counts: row 1 contains NaN"):
        to_library_axis(bad, x, axis)
