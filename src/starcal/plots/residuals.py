"""The residual map (paper Fig. 7)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from ..errors import InputError
from ..io.atomic import atomic_path


def pyplot():
    """matplotlib.pyplot on the non-interactive Agg backend (no screen here)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


# pgf needs a LaTeX installation, not only matplotlib and Pillow: refused with the unknown.
_UNSUPPORTED = frozenset({"pgf"})


def image_formats() -> list[str]:
    """The file suffixes (without the dot) that :func:`image_format` accepts."""
    from matplotlib.backend_bases import FigureCanvasBase

    return sorted(set(FigureCanvasBase.get_supported_filetypes()) - _UNSUPPORTED)


def image_format(path: str | os.PathLike, option: str | None = None) -> str:
    """The image format a figure's file name asks for: its suffix, or PNG without one.

    Parameters
    ----------
    path : str or path-like
    option : str, optional
        The option that named ``path`` (``"--plot"``), for the message.

    Returns
    -------
    str
        A ``savefig`` format: ``"png"``, ``"jpg"``, ``"pdf"``, ``"svg"``, ...

    Raises
    ------
    InputError
        A suffix matplotlib cannot write, naming the formats it can.
    """
    suffix = Path(path).suffix.lower().lstrip(".")
    if not suffix:
        return "png"
    known = image_formats()
    if suffix not in known:
        where = f"{option} {path}" if option else str(path)
        raise InputError(f"{where}: '.{suffix}' is not an image format starcal can write; "
                         f"end the file name in one of {', '.join('.' + k for k in known)} (or "
                         "give it no suffix for PNG)")
    return suffix


def save_figure(fig, path: str | os.PathLike) -> None:
    """Write ``fig`` atomically in the format ``path``'s suffix names (see :func:`image_format`)."""
    fmt = image_format(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=fmt)


def arrows_within(xy: np.ndarray, vec: np.ndarray, scale: float, resolution: tuple[int, int],
                  cap: float | None = None) -> tuple[np.ndarray, int, tuple, tuple]:
    """The arrows as drawn, and axis limits that hold every one of them.

    Parameters
    ----------
    xy : (N, 2) tails, px
    vec : (N, 2) the vectors, in their unit (px of residual or distortion)
    scale : vector units per px of arrow (quiver's ``scale`` with ``scale_units="xy"``)
    resolution : (width, height) px
    cap : longest arrow drawn, in vector units; longer ones are shortened to it (their
        direction kept).  None: none is shortened.

    Returns
    -------
    shown : (N, 2) the vectors drawn
    n_capped : how many were shortened
    xlim, ylim : limits holding the detector with a 5 % margin and every arrow's tip (rows
        downwards: ``ylim`` runs from the bottom to the top)
    """
    w, h = resolution
    vec = np.asarray(vec, float)
    xy = np.asarray(xy, float)
    n = np.hypot(vec[:, 0], vec[:, 1]) if vec.size else np.zeros(0)
    shown = vec.copy()
    n_capped = 0
    if cap is not None and cap > 0:
        over = np.isfinite(n) & (n > cap)
        n_capped = int(over.sum())
        shown[over] *= (cap / n[over])[:, None]
    tips = xy + shown / scale
    ok = np.isfinite(tips).all(axis=1)
    x0, x1, y0, y1 = -0.05 * w, 1.05 * w, -0.05 * h, 1.05 * h
    if ok.any():
        pad = 0.02 * w
        x0 = min(x0, float(tips[ok, 0].min()) - pad)
        x1 = max(x1, float(tips[ok, 0].max()) + pad)
        y0 = min(y0, float(tips[ok, 1].min()) - pad)
        y1 = max(y1, float(tips[ok, 1].max()) + pad)
    return shown, n_capped, (x0, x1), (y1, y0)


def panel_title(name: str, width: int = 26, lines: int = 2) -> str:
    """An image's name for a small panel's title: whole, wrapped at ``width`` characters over
    at most ``lines`` lines; a longer one keeps its start and its end around an ellipsis (the
    start names the night, the end the try)."""
    if len(name) > width * lines:
        keep = width * lines - 1
        name = name[:keep - keep // 2] + "…" + name[len(name) - keep // 2:]
    return "\n".join(name[i:i + width] for i in range(0, len(name), width))


#: Arrows of a residual map longer than this many times its key are shortened (a flagged
#: outlier's arrow would otherwise cross the detector); the title says how many.
ARROW_CAP = 4.0


#: Above this many points :func:`residual_map` draws cell means instead of each residual.
MAX_ARROWS = 3000


def cell_means(xy: ArrayLike, residuals: ArrayLike, resolution: tuple[int, int],
               columns: int = 32) -> tuple[np.ndarray, np.ndarray, float]:
    """Mean residual per cell of a grid over the detector (square cells, ``columns`` across).

    Returns
    -------
    centres : ndarray, shape (C, 2)
        Centroid of the points in each non-empty cell, px.
    means : ndarray, shape (C, 2)
        Their mean residual, px.
    per_cell : float
        Mean number of points per non-empty cell.
    """
    xy = np.asarray(xy, float)
    res = np.asarray(residuals, float)
    w, h = resolution
    size = w / columns
    rows = max(1, int(np.ceil(h / size)))
    cx = np.clip((xy[:, 0] // size).astype(np.int64), 0, columns - 1)
    cy = np.clip((xy[:, 1] // size).astype(np.int64), 0, rows - 1)
    cell = cy * columns + cx
    n = np.bincount(cell, minlength=columns * rows)
    on = n > 0
    mean = lambda v: np.bincount(cell, v, columns * rows)[on] / n[on]  # noqa: E731
    centres = np.column_stack([mean(xy[:, 0]), mean(xy[:, 1])])
    means = np.column_stack([mean(res[:, 0]), mean(res[:, 1])])
    return centres, means, float(n[on].mean()) if on.any() else 0.0


def residual_map(path: str | os.PathLike, xy: ArrayLike, residuals: ArrayLike,
                 resolution: tuple[int, int], *, title: str = "Reprojection residuals",
                 rms: float | None = None, flagged: ArrayLike | None = None) -> None:
    """Residual vectors drawn on the detector plane, scaled, with a key (paper Fig. 7).

    Above :data:`MAX_ARROWS` points the unflagged points' mean residual per cell
    (:func:`cell_means`) is drawn instead, and the title says so.

    Parameters
    ----------
    path : path of the image; its suffix names the format (PNG without one)
    xy : (N, 2) observed centroids, px
    residuals : (N, 2) model − observed, px
    resolution : (width, height) px
    rms : RMS to print in the title
    flagged : (N,) bool, points drawn in red (outliers)
    """
    image_format(path)  # an unknown suffix is refused before the drawing
    plt = pyplot()
    xy = np.asarray(xy, float)
    res = np.asarray(residuals, float)
    w, h = resolution
    headline = "" if rms is None else f" — RMS {rms:.4f} px"
    fl0 = np.zeros(len(xy), bool) if flagged is None else np.asarray(flagged, bool)
    if rms is not None and fl0.any() and not fl0.all():
        # A robust fit's headline: the points not flagged, every point's beside it.
        inl = res[~fl0]
        headline = (f" — RMS {float(np.sqrt(np.mean(np.sum(inl * inl, axis=1)))):.4f} px "
                    f"over the {int((~fl0).sum())} not flagged ({rms:.4f} px over all)")
    if len(xy) > MAX_ARROWS:
        # Thousands of images: one arrow per star is an unreadable (and slow) carpet; the
        # mean residual per cell shows what a map is for, the systematic pattern.
        keep = ~np.asarray(flagged, bool) if flagged is not None else np.ones(len(xy), bool)
        xy_c, res_c, per_cell = cell_means(xy[keep], res[keep], resolution)
        title += f" (mean per cell of {per_cell:.0f} stars on average)"
        pts = xy[np.asarray(flagged, bool)] if flagged is not None else np.empty((0, 2))
        flagged = np.r_[np.zeros(len(xy_c), bool), np.ones(len(pts), bool)]
        xy = np.r_[xy_c, pts]
        res = np.r_[res_c, np.zeros_like(pts)]
    mag = np.hypot(res[:, 0], res[:, 1])
    typical = float(np.percentile(mag, 90)) if mag.size else 1.0
    typical = typical if typical > 0 else 1.0
    key = float(f"{typical:.1g}")
    # Arrow of length `key` px drawn as 8 % of the detector width.
    scale = key / (0.08 * w)
    shown, n_capped, xlim, ylim = arrows_within(xy, res, scale, resolution, ARROW_CAP * key)
    if n_capped:
        headline += f"; {n_capped} arrow(s) over {ARROW_CAP * key:g} px shortened"
    fig, ax = plt.subplots(figsize=(7, 7 * h / w + 0.9), dpi=110)
    ax.plot([-0.5, w - 0.5, w - 0.5, -0.5, -0.5], [-0.5, -0.5, h - 0.5, h - 0.5, -0.5],
            color="0.6", lw=0.8)
    q = ax.quiver(xy[:, 0], xy[:, 1], shown[:, 0], shown[:, 1], angles="xy",
                  scale_units="xy", scale=scale, width=0.003, color="tab:blue")
    if flagged is not None and np.any(flagged):
        f = np.asarray(flagged, bool)
        ax.scatter(xy[f, 0], xy[f, 1], s=40, facecolors="none", edgecolors="tab:red",
                   label="flagged outlier")
        # Below the axes, never over the arrows.
        ax.legend(loc="upper left", bbox_to_anchor=(0.0, -0.1), frameon=False,
                  fontsize=9)
    # The key below the axes too, at the right: the title has the width above.
    ax.quiverkey(q, 0.82, -0.13, key, f"{key:g} px", labelpos="E", coordinates="axes")
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)  # row 0 at the top, as on the detector
    ax.set_aspect("equal")
    ax.set_xlabel("x (column), px")
    ax.set_ylabel("y (row), px")
    import textwrap

    ax.set_title(textwrap.fill(title + headline, 80), loc="left",
                 fontsize=10, pad=10)
    fig.tight_layout()
    try:
        save_figure(fig, path)
    finally:
        plt.close(fig)


def residual_maps(path: str | os.PathLike, xy: ArrayLike, residuals: ArrayLike,
                  groups: ArrayLike, names: list[str], resolution: tuple[int, int], *,
                  flagged: ArrayLike | None = None, max_panels: int = 24,
                  title: str = "Residuals per image") -> None:
    """One small residual map per image (group), all with the same arrow scale.

    Parameters
    ----------
    path : path of the PNG
    xy : (N, 2) observed centroids, px
    residuals : (N, 2) model − observed, px
    groups : (N,) int, each point's image (index into ``names``)
    names : the images' names
    resolution : (width, height) px
    flagged : (N,) bool, points drawn in red (outliers)
    max_panels : at most this many images are drawn (the first ones); the title says so
    """
    plt = pyplot()
    xy = np.asarray(xy, float)
    res = np.asarray(residuals, float)
    g = np.asarray(groups)
    f = np.zeros(len(xy), bool) if flagged is None else np.asarray(flagged, bool)
    w, h = resolution
    k = min(len(names), max_panels)
    cols = min(k, 4)
    rows = -(-k // cols)
    mag = np.hypot(res[:, 0], res[:, 1])
    typical = float(np.percentile(mag[~f] if (~f).any() else mag, 90)) if mag.size else 1.0
    key = float(f"{typical if typical > 0 else 1.0:.1g}")
    scale = key / (0.12 * w)
    shown, n_capped, _, _ = arrows_within(xy, res, scale, resolution, ARROW_CAP * key)
    # One scale for every panel: limits that hold every panel's arrows.
    _, _, xlim, ylim = arrows_within(xy, shown, scale, resolution)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.2 * rows * h / w + 0.5 * rows
                                                  + 0.8), dpi=100, squeeze=False)
    for j, ax in enumerate(axes.ravel()):
        if j >= k:
            ax.axis("off")
            continue
        s = g == j
        ax.plot([-0.5, w - 0.5, w - 0.5, -0.5, -0.5], [-0.5, -0.5, h - 0.5, h - 0.5, -0.5],
                color="0.6", lw=0.6)
        ax.quiver(xy[s, 0], xy[s, 1], shown[s, 0], shown[s, 1], angles="xy",
                  scale_units="xy", scale=scale, width=0.006, color="tab:blue")
        if (s & f).any():
            ax.scatter(xy[s & f, 0], xy[s & f, 1], s=25, facecolors="none",
                       edgecolors="tab:red")
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(panel_title(str(names[j])), fontsize=9)
    more = f" (first {k} of {len(names)})" if k < len(names) else ""
    fig.suptitle(f"{title}{more}; arrow of 12 % of the width = {key:g} px"
                 + ("; red: flagged outliers" if f.any() else "")
                 + (f"; {n_capped} arrow(s) over {ARROW_CAP * key:g} px shortened"
                    if n_capped else ""), fontsize=10)
    fig.tight_layout()
    try:
        save_figure(fig, path)
    finally:
        plt.close(fig)
