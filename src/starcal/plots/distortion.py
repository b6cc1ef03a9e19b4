"""The distortion field of a calibration: where the lens moves a star, over the detector."""

from __future__ import annotations

import os
from typing import Mapping

import numpy as np

from ..model import camera
from ..model.cameras import CAMERA_MODELS
from .residuals import arrows_within, image_format, pyplot, save_figure


def distortion_grid(params: Mapping[str, float], resolution: tuple[int, int],
                    n: int = 15) -> tuple[np.ndarray, np.ndarray]:
    """Pixels of an ``n × n`` grid over the detector and the distortion there.

    Parameters
    ----------
    params : mapping
        ``f, u0, v0, q1, q2, p1, p2, Dx, Dy`` by MODEL.md name.
    resolution : (width, height) px
    n : int
        Grid points per side.

    Returns
    -------
    xy : ndarray, shape (n*n, 2)
        Ideal (undistorted) pixel positions, px.
    d : ndarray, shape (n*n, 2)
        Distortion (δx/Dx, δy/Dy) at them, px: the distorted pixel is ``xy + d``.
    """
    w, h = resolution
    gx, gy = np.meshgrid(np.linspace(-0.5, w - 0.5, n), np.linspace(-0.5, h - 0.5, n))
    x, y = gx.ravel(), gy.ravel()
    model = next((m for m in CAMERA_MODELS.values()
                  if m.name != "brown" and set(m.names) <= set(params)), None)
    if model is not None:
        # Another camera model: the displacement from its undistorted projection (the same
        # direction through the model with its distortion terms at zero).
        theta = model.theta({n: params[n] for n in model.names})
        ideal = theta.copy()
        ideal[3:] = 0.0
        xy = np.column_stack([x, y])
        V, ok = model.unproject(xy, ideal)
        d = model.project(np.where(ok[:, None], V, np.nan), theta) - xy
        return xy, d
    Dx, Dy = params.get("Dx", 1.0), params.get("Dy", 1.0)  # a sky fit: pixel units
    X = (x - params["u0"]) * Dx
    Y = (y - params["v0"]) * Dy
    dx, dy = camera.distortion(X, Y, params["q1"], params["q2"], params["p1"], params["p2"])
    return np.column_stack([x, y]), np.column_stack([dx / Dx, dy / Dy])


def distortion_field(path: str | os.PathLike, params: Mapping[str, float],
                     resolution: tuple[int, int], *, n: int = 15,
                     title: str = "Distortion field") -> float:
    """Draw the distortion as arrows over the detector, its magnitude as contours; write it.

    Parameters
    ----------
    path : path of the image (written atomically; its suffix names the format, PNG without one)
    params : mapping of the intrinsics by MODEL.md name
    resolution : (width, height) px
    n : grid points per side for the arrows

    Returns
    -------
    float
        The largest distortion over the detector (on a fine grid), px.
    """
    image_format(path)  # an unknown suffix is refused before the drawing
    plt = pyplot()
    w, h = resolution
    xy, d = distortion_grid(params, resolution, n)
    fxy, fd = distortion_grid(params, resolution, 81)
    mag = np.hypot(fd[:, 0], fd[:, 1]).reshape(81, 81)
    biggest = float(mag.max())
    fig, ax = plt.subplots(figsize=(7, 7 * h / w + 0.6), dpi=110)
    cs = ax.contourf(fxy[:, 0].reshape(81, 81), fxy[:, 1].reshape(81, 81), mag, levels=12,
                     cmap="viridis", alpha=0.55)
    fig.colorbar(cs, ax=ax, label="|distortion|, px", shrink=0.8)
    m = np.hypot(d[:, 0], d[:, 1])
    typical = float(np.percentile(m, 90)) if m.size and m.max() > 0 else 1.0
    key = float(f"{typical:.1g}") if typical > 0 else 1.0
    # The longest arrow spans at most one grid step, so none reaches its neighbour; the
    # limits hold every tip (the corners' point outwards).
    step = w / max(n - 1, 1)
    longest = float(np.nanmax(m)) if m.size and np.isfinite(m).any() else 0.0
    scale = max(key / (0.06 * w), longest / step) if longest > 0 else key / (0.06 * w)
    shown, _, xlim, ylim = arrows_within(xy, d, scale, resolution)
    q = ax.quiver(xy[:, 0], xy[:, 1], shown[:, 0], shown[:, 1], angles="xy",
                  scale_units="xy", scale=scale, width=0.003, color="k")
    ax.quiverkey(q, 0.14, 1.03, key, f"{key:g} px", labelpos="E", coordinates="axes")
    ax.plot(params["u0"], params["v0"], "r+", ms=12, label="principal point")
    # Below the axes, never over the arrows.
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), frameon=False, fontsize=9)
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)  # row 0 at the top, as on the detector
    ax.set_aspect("equal")
    ax.set_xlabel("x (column), px")
    ax.set_ylabel("y (row), px")
    ax.set_title(f"{title} — up to {biggest:.3g} px", pad=18)
    fig.tight_layout()
    try:
        save_figure(fig, path)
    finally:
        plt.close(fig)
    return biggest
