"""Figures of an error budget: each class's 1σ attitude error per axis, and the low-frequency
residual field over the detector."""

from __future__ import annotations

import os
from typing import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike

from .residuals import pyplot, save_figure


def budget_bars(path: str | os.PathLike,
                classes: Mapping[str, Sequence[float | None]]) -> None:
    """Grouped bars: each class's 1σ error about X, Y and Z (arcsec, log scale); a class not
    computed is marked "n/a".

    Parameters
    ----------
    path : path of the figure
    classes : mapping of name -> (x, y, z) arcsec or None each
        In the order to draw (the total last).
    """
    plt = pyplot()
    names = list(classes)
    fig, ax = plt.subplots(figsize=(8.5, 3.6))
    width = 0.26
    vals = np.array([[np.nan if v is None else float(v) for v in classes[n]] for n in names])
    finite = vals[np.isfinite(vals) & (vals > 0)]
    floor = finite.min() / 3 if finite.size else 1e-3
    for j, axis in enumerate("XYZ"):
        v = vals[:, j]
        ax.bar(np.arange(len(names)) + (j - 1) * width, np.where(np.isfinite(v) & (v > 0), v,
                                                                 np.nan),
               width, label=f"{axis}" + (" (roll)" if axis == "Z" else ""))
    for i, n in enumerate(names):
        if not np.isfinite(vals[i]).any():
            ax.text(i, floor * 1.5, "n/a", ha="center", va="bottom", fontsize=8, color="0.4")
    ax.set_yscale("log")
    ax.set_ylim(bottom=floor)
    ax.set_xticks(np.arange(len(names)), [n.replace("_", " ") for n in names], fontsize=8)
    ax.set_ylabel("1σ attitude error, arcsec")
    ax.legend(fontsize=8, loc="upper left", ncols=3)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def fov_field(path: str | os.PathLike, x_edges_px: ArrayLike, y_edges_px: ArrayLike,
              mean_px: ArrayLike, resolution: tuple[int, int]) -> None:
    """The binned mean residual (px) as arrows at the bins' centres, their length in colour.

    Parameters
    ----------
    path : path of the figure
    x_edges_px, y_edges_px : array_like, shapes (nx + 1,), (ny + 1,)
    mean_px : array_like, shape (ny, nx, 2)
        NaN where a bin has too few points.
    resolution : (width, height) px
    """
    plt = pyplot()
    xe, ye = np.asarray(x_edges_px, float), np.asarray(y_edges_px, float)
    m = np.asarray(mean_px, dtype=float)
    xc, yc = 0.5 * (xe[1:] + xe[:-1]), 0.5 * (ye[1:] + ye[:-1])
    X, Y = np.meshgrid(xc, yc)
    mag = np.hypot(m[..., 0], m[..., 1])
    w, h = resolution
    fig, ax = plt.subplots(figsize=(6.4, 6.4 * h / w + 0.6))
    im = ax.pcolormesh(xe, ye, mag, cmap="viridis", shading="flat")
    ok = np.isfinite(mag)
    scale = np.nanmax(mag[ok]) if ok.any() else 1.0
    # Arrows of the largest bin mean a bin wide: the field's shape, not its size, is shown.
    ax.quiver(X[ok], Y[ok], m[..., 0][ok], m[..., 1][ok], angles="xy", scale_units="xy",
              pivot="middle", scale=(scale or 1.0) / (0.9 * np.min(np.diff(xe))), color="w", width=0.004)
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.set_aspect("equal")
    ax.set_xlabel("x, px")
    ax.set_ylabel("y, px")
    fig.colorbar(im, ax=ax, label="binned mean residual, px", shrink=0.8)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


__all__ = ["budget_bars", "fov_field"]
