"""The pointing-uncertainty heat map of a calibration (:mod:`starcal.core.pointing`)."""

from __future__ import annotations

import os

import numpy as np

from .residuals import image_format, pyplot, save_figure


def pointing_heat_map(path: str | os.PathLike, pmap, resolution: tuple[int, int], *,
                      principal_point: tuple[float, float] | None = None,
                      title: str = "Relative pointing uncertainty (1σ)") -> None:
    """Draw the relative map as a heat map over the detector, the absolute figure beside it.

    Parameters
    ----------
    path : path of the image (written atomically; its suffix names the format, PNG without one)
    pmap : starcal.core.pointing.PointingMap
        The grid (``x_px`` (nx,), ``y_px`` (ny,), maps (ny, nx) in arcsec).
    resolution : (width, height) px
    principal_point : (u0, v0) px, optional
        Marked with a cross.
    title : str
    """
    image_format(path)  # an unknown suffix is refused before the drawing
    plt = pyplot()
    w, h = resolution
    rel = np.asarray(pmap.relative_arcsec, dtype=float)
    fig, ax = plt.subplots(figsize=(7.4, 6.6 * h / w + 0.9), dpi=110)
    if np.isfinite(rel).all():
        X, Y = np.meshgrid(pmap.x_px, pmap.y_px)
        cs = ax.contourf(X, Y, rel, levels=14, cmap="magma_r")
        ax.contour(X, Y, rel, levels=cs.levels[::2], colors="k", linewidths=0.4, alpha=0.5)
        fig.colorbar(cs, ax=ax, label="relative 1σ, arcsec", shrink=0.85)
        worst, wx, wy = pmap.worst_relative()
        ax.plot(wx, wy, "o", mfc="none", mec="tab:blue", ms=10,
                label=f"worst {worst:.3g} arcsec")
        lo, hi = pmap.absolute_range()
        absolute = f"{lo:.4g}" if f"{lo:.4g}" == f"{hi:.4g}" else f"{lo:.4g}–{hi:.4g}"
        sub = (f"median {pmap.median_relative():.3g} arcsec between stars; absolute (sensor "
               f"frame) {absolute} arcsec")
    else:
        ax.text(w / 2, h / 2, "undetermined\n(covariance not finite)", ha="center",
                va="center")
        sub = "the covariance of the intrinsics is not finite"
    ax.plot([-0.5, w - 0.5, w - 0.5, -0.5, -0.5], [-0.5, -0.5, h - 0.5, h - 0.5, -0.5],
            color="0.5", lw=0.8)
    if principal_point is not None:
        ax.plot(*principal_point, "+", color="tab:green", ms=12, mew=2, label="principal point")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=2, fontsize=8,
              frameon=False)
    ax.set_xlim(-0.05 * w, 1.05 * w)
    ax.set_ylim(1.05 * h, -0.05 * h)  # row 0 at the top, as on the detector
    ax.set_aspect("equal")
    ax.set_xlabel("x (column), px")
    ax.set_ylabel("y (row), px")
    ax.set_title(f"{title}\n{sub}", loc="left", fontsize=9)
    fig.tight_layout()
    try:
        save_figure(fig, path)
    finally:
        plt.close(fig)


__all__ = ["pointing_heat_map"]
