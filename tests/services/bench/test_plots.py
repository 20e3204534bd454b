import sys

import numpy as np
import pytest

from raspectloc_common.errors import RaSpectLocError
from services.bench import plots


def _loop_median(curves, step):
    start = min(t[0] for t, _ in curves)
    end = max(t[-1] for t, _ in curves)
    grid, out = [], []
    g = start
    while g <= end + 1e-9:
        vals = [np.interp(g, t, v) for t, v in curves if t[0] <= g <= t[-1]]
        grid.append(g)
        out.append(float(np.median(vals)))
        g += step
    return np.array(grid), np.array(out)


def test_median_curve_matches_a_plain_loop():
    rng = np.random.default_rng(0)
    curves = []
    for k in range(4):
        t = np.sort(rng.uniform(0.0, 10.0 + k, 30))
        curves.append((t, rng.uniform(0, 1, 30)))
    grid, med = plots.median_curve(curves, 0.5)
    ref_grid, ref = _loop_median(curves, 0.5)
    np.testing.assert_allclose(grid, ref_grid, atol=1e-9)
    np.testing.assert_allclose(med, ref, rtol=1e-12)


def test_median_curve_rejects_bad_input():
    with pytest.raises(ValueError, match="curves must not be empty"):
        plots.median_curve([])
    with pytest.raises(ValueError, match="step"):
        plots.median_curve([([0, 1], [0, 1])], 0.0)
    with pytest.raises(ValueError, match="one length"):
        plots.median_curve([([0, 1, 2], [0, 1])])


def test_pngs_are_written(tmp_path):
    curves = [([0.0, 1.0, 2.0], [1.0, 0.1, 0.01])]
    a = plots.error_curves_png(tmp_path / "a.png", [("one", {"x": curves}), ("two", {"y": curves})],
                               log=True, xmax=2.0)  # fmt: skip
    b = plots.xy_png(tmp_path / "b.png", {"s": ([1, 10], [2, 3])}, xlabel="x", ylabel="y",
                     title="t", logx=True)  # fmt: skip
    for p in (a, b):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert plots.plot_path(tmp_path / "r.md", "latency") == tmp_path / "r-latency.png"


def test_missing_matplotlib_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(RaSpectLocError, match=r"pip install raspectloc\[bench\]"):
        plots.pyplot()
    with pytest.raises(RaSpectLocError, match=r"pip install raspectloc\[bench\]"):
        plots.figure(2)


def test_figure_has_an_axes_grid(tmp_path):
    fig, axes = plots.figure(3, 2)
    assert axes.shape == (2, 3)
    assert tuple(fig.get_size_inches()) == pytest.approx((12.6, 6.4))
