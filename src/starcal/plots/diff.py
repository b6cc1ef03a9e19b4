"""The projection-difference map of two calibrations (:mod:`starcal.calibration_diff`)."""

from __future__ import annotations

import os

import numpy as np

from .residuals import image_format, pyplot, save_figure


def diff_map(path: str | os.PathLike, diff, resolution: tuple[int, int]) -> None:
    """Draw the difference over the detector: its size in arcsec (filled contours) with the
    pixel displacement as arrows, and beside it the size in units of its 1σ.

    Parameters
    ----------
    path : path of the image (written atomically; its suffix names the format, PNG without one)
    diff : starcal.calibration_diff.CalibrationDiff
        The grid (``x_px`` (nx,), ``y_px`` (ny,)), ``difference_arcsec`` and ``sigma_arcsec``
        (ny, nx), ``difference_px`` (ny, nx, 2).
    resolution : (width, height) px
    """
    image_format(path)  # an unknown suffix is refused before the drawing
    plt = pyplot()
    w, h = resolution
    X, Y = np.meshgrid(diff.x_px, diff.y_px)
    size = np.asarray(diff.difference_arcsec, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = size / np.asarray(diff.sigma_arcsec, dtype=float)
    fig, axes = plt.subplots(1, 2, figsize=(12.4, 5.6 * h / w + 1.3), dpi=110)
    big, px, bx, by = diff.largest()
    panels = ((axes[0], size, "difference, arcsec", "viridis"),
              (axes[1], ratio, "difference / its 1σ", "magma_r"))
    for ax, values, label, cmap in panels:
        if np.isfinite(values).sum() >= 4 and np.nanmax(values) > np.nanmin(values):
            cs = ax.contourf(X, Y, np.ma.masked_invalid(values), levels=14, cmap=cmap)
            fig.colorbar(cs, ax=ax, label=label, shrink=0.85)
        else:
            ax.text(w / 2, h / 2, f"{label}: {np.nanmax(values):.3g} everywhere",
                    ha="center", va="center")
        ax.plot([-0.5, w - 0.5, w - 0.5, -0.5, -0.5], [-0.5, -0.5, h - 0.5, h - 0.5, -0.5],
                color="0.5", lw=0.8)
        ax.plot(bx, by, "o", mfc="none", mec="tab:red", ms=10,
                label=f"largest {big:.3g} arcsec ({px:.3g} px)")
        ax.set_xlim(-0.05 * w, 1.05 * w)
        ax.set_ylim(1.05 * h, -0.05 * h)  # row 0 at the top, as on the detector
        ax.set_aspect("equal")
        ax.set_xlabel("x (column), px")
        ax.set_ylabel("y (row), px")
    d = np.asarray(diff.difference_px, dtype=float)
    scale = np.nanmax(np.hypot(d[..., 0], d[..., 1])) if np.isfinite(d).any() else 0.0
    if scale > 0:
        # Arrows drawn 0.08 of the detector's width at the largest difference.
        k = 0.08 * w / scale
        axes[0].quiver(X, Y, d[..., 0] * k, d[..., 1] * k, angles="xy", scale_units="xy",
                       scale=1.0, width=0.003, color="w")
        axes[0].set_title(f"A − B after the aligning rotation; arrows: px (longest "
                          f"{scale:.3g} px)", loc="left", fontsize=9)
    verdict = "DIFFER" if diff.differ else "agree"
    axes[1].set_title(f"χ² {diff.chi2:.4g} on {diff.dof} dof, p = {diff.p_value:.3g} "
                      f"(bound {diff.false_alarm:g}): {verdict}", loc="left", fontsize=9)
    axes[1].legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), fontsize=8,
                   frameon=False)
    fig.suptitle(f"Projection difference A − B: {diff.sources[0]} − {diff.sources[1]}",
                 fontsize=10)
    fig.tight_layout()
    try:
        save_figure(fig, path)
    finally:
        plt.close(fig)


__all__ = ["diff_map"]
