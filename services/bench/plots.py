"""PNG figures for the bench reports (matplotlib, the optional ``bench`` extra).

Figures are written next to the report with the report's stem plus a suffix, e.g.
``2026-12-14-bench-accuracy-ate-vs-time.png``. matplotlib runs on the Agg backend (no display).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from raspectloc_common.errors import RaSpectLocError

# A curve: (times [s], values), both shape (K,).
Curve = tuple[ArrayLike, ArrayLike]


def _matplotlib() -> Any:
    try:
        import matplotlib
    except ImportError as err:
        raise RaSpectLocError(
            "the bench plots need matplotlib: pip install raspectloc[bench] (or pass --no-plots)"
        ) from err
    return matplotlib


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend; RaSpectLocError saying what to install if absent."""
    _matplotlib().use("Agg")
    import matplotlib.pyplot as plt

    return plt


def figure(ncols: int, nrows: int = 1, cell: tuple[float, float] = (4.2, 3.2)) -> tuple[Any, Any]:
    """A pyplot-free ``Figure`` and its (nrows, ncols) axes array, ``cell`` inches per plot."""
    _matplotlib()
    from matplotlib.figure import Figure

    fig = Figure(figsize=(cell[0] * ncols, cell[1] * nrows), layout="constrained")
    return fig, fig.subplots(nrows, ncols, squeeze=False)


def plot_path(report: Path, suffix: str) -> Path:
    """``<report folder>/<report stem>-<suffix>.png``."""
    report = Path(report)
    return report.with_name(f"{report.stem}-{suffix}.png")


def median_curve(curves: Sequence[Curve], step: float = 1.0) -> tuple[NDArray, NDArray]:
    """Median over ``curves`` on a common time grid of spacing ``step`` [s].

    Each curve is linearly interpolated onto the grid over its own time span only; the grid
    runs from the earliest start to the latest end, and a grid time only some curves cover
    gets the median of those. Returns (grid (G,), median (G,)).
    """
    if not curves:
        raise ValueError("curves must not be empty")
    if not (np.isfinite(step) and step > 0):
        raise ValueError(f"step must be finite and > 0 [s], got {step!r}")
    arrays = [(np.asarray(t, dtype=float), np.asarray(v, dtype=float)) for t, v in curves]
    for t, v in arrays:
        if t.ndim != 1 or t.shape != v.shape or t.size == 0:
            raise ValueError(f"each curve needs 1-D times and values of one length, got {t.shape}")
    start = min(t[0] for t, _ in arrays)
    end = max(t[-1] for t, _ in arrays)
    grid = start + np.arange(int(np.floor((end - start) / step + 1e-9)) + 1) * step
    stack = np.full((len(arrays), grid.size), np.nan)
    for k, (t, v) in enumerate(arrays):
        inside = (grid >= t[0]) & (grid <= t[-1])
        stack[k, inside] = np.interp(grid[inside], t, v)
    return grid, np.nanmedian(stack, axis=0)


def error_curves_png(
    path: Path,
    panels: Sequence[tuple[str, Mapping[str, Sequence[Curve]]]],
    *,
    ylabel: str = "position error [m]",
    log: bool = False,
    xmax: float | None = None,
    step: float = 1.0,
) -> Path:
    """One panel per (title, {label: curves}); each label is drawn as its median curve."""
    if not panels:
        raise ValueError("panels must not be empty")
    plt = pyplot()
    fig, axes = plt.subplots(len(panels), 1, figsize=(9, 3.2 * len(panels)), squeeze=False)
    for ax, (title, series) in zip(axes[:, 0], panels, strict=True):
        for label, curves in series.items():
            if curves:
                grid, med = median_curve(curves, step)
                ax.plot(grid, med, label=label, linewidth=1.2)
        ax.set_title(title)
        ax.set_xlabel("time since start [s]")
        ax.set_ylabel(ylabel)
        if log:
            ax.set_yscale("log")
        if xmax is not None:
            ax.set_xlim(0.0, xmax)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="small", ncol=2)
    return _save(fig, plt, path)


def xy_png(
    path: Path,
    series: Mapping[str, tuple[Sequence[float], Sequence[float]]],
    *,
    xlabel: str,
    ylabel: str,
    title: str,
    logx: bool = False,
    logy: bool = False,
) -> Path:
    """Points joined by lines, one line per label: {label: (x values, y values)}."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for label, (x, y) in series.items():
        ax.plot(x, y, marker="o", label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    if logx:
        ax.set_xscale("log")
    if logy:
        ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="small")
    return _save(fig, plt, path)


def _save(fig: Any, plt: Any, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
