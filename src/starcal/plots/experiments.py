"""Figures of ``starcal reproduce``: thin drawings of :class:`~starcal.experiments.ReproduceResult`.

Each function writes one PNG atomically and draws only what the result holds: the method
curves, the statistical floor (or the Cramér-Rao limit) as a black dashed line, and the
paper's reported end points as open markers in the method's colour.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from ..experiments.paper import DEFAULT_METHODS, PAPER_RMS
from ..solvers import METHODS
from .residuals import pyplot, residual_map, save_figure

#: One colour and marker per method, the same in every figure.
STYLE = {"woa-lm": ("tab:blue", "o"), "woa": ("tab:orange", "s"), "two-step": ("tab:green", "^"),
         "li": ("tab:red", "D"), "lm": ("tab:purple", "v")}
_EXTRA = ["tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:gray"]

LABELS = {name: m.short for name, m in METHODS.items()}

_X = {"noise": ("centroid noise σ, px", "Reprojection RMS against centroid noise (197 points)"),
      "size": ("number of points", "Reprojection RMS against data size (σ = 0.04 px)")}


def style(method: str) -> tuple[str, str]:
    """(colour, marker) of a method."""
    if method in STYLE:
        return STYLE[method]
    return _EXTRA[sum(map(ord, method)) % len(_EXTRA)], "x"


def label(method: str) -> str:
    return LABELS.get(method, method)


def _rows(result, experiment: str, method: str | None = None) -> list[dict[str, Any]]:
    return [s for s in result.summary if s["experiment"] == experiment
            and (method is None or s["method"] == method)]


def _save(fig, path) -> None:
    fig.tight_layout()
    try:
        save_figure(fig, path)
    finally:
        pyplot().close(fig)


def _floor_line(ax, rows, key="floor_px", label_text="statistical floor σ√((2N−P)/N)"):
    x = [r["x"] for r in rows]
    ax.plot(x, [r[key] for r in rows], color="black", ls="--", lw=1.3, zorder=5,
            label=label_text)


def _nested(result, method: str) -> tuple[float, float]:
    """(marker size, x-dodge fraction) of a method: earlier methods get bigger markers, so
    curves that coincide (several methods at the optimum) stay visible as nested markers."""
    i = list(result.methods).index(method) if method in result.methods else 0
    n = max(1, len(result.methods))
    return 9.0 - 5.0 * i / max(1, n - 1), (i - (n - 1) / 2) * 0.006


#: The ratio panel shows RMS / floor up to this; curves above it leave the panel (noted).
RATIO_TOP = 1.25


def sweep_figure(path: str | os.PathLike, result, experiment: str) -> None:
    """RMS against the sweep's variable (paper Fig. 5 or 6), and RMS / floor near 1 below it.

    Curves far above everything else (more than 4x the largest of the floor and the paper's
    points) are left off the top panel's scale and say so in the legend, so they do not
    flatten the rest.

    Parameters
    ----------
    path : path of the PNG
    result : ReproduceResult
    experiment : ``"noise"`` or ``"size"``
    """
    plt = pyplot()
    xlabel, title = _X[experiment]
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(10.5, 8.0), dpi=100, sharex=True,
                                  gridspec_kw={"height_ratios": [3, 2]})
    floor_rows = _rows(result, experiment, result.methods[0])
    floor_at = {float(r["x"]): r["floor_px"] for r in floor_rows}
    xs = np.array(sorted(floor_at))
    span = float(xs[-1] - xs[0]) if xs.size > 1 else 1.0
    paper_curves = {m: [(float(x), v) for x, v in c.items() if float(x) in floor_at]
                    for m, c in PAPER_RMS.get(experiment, {}).items()}
    ref = max([max(floor_at.values())] + [v for c in paper_curves.values() for _, v in c])
    top = 1.15 * ref
    for m in result.methods:
        rows = _rows(result, experiment, m)
        if rows and np.nanmax([r["rms_px"] for r in rows]) <= 4 * ref:
            top = max(top, 1.1 * float(np.nanmax([r["rms_px"] for r in rows])))
    over = []
    for m in result.methods:
        rows = _rows(result, experiment, m)
        if not rows:
            continue
        c, mk = style(m)
        ms, dodge = _nested(result, m)
        # Dodged sideways only in the flat ratio panel: on a rising curve a sideways shift
        # would read as a vertical one.
        x = np.array([r["x"] for r in rows], float)
        y = np.array([r["rms_px"] for r in rows], float)
        ratio = y / np.array([r["floor_px"] for r in rows])
        lab = f"{label(m)} (ours)"
        if np.nanmax(y) > top:
            lab += f" — off scale, {np.nanmin(y):.3g} to {np.nanmax(y):.3g} px"
        if np.nanmax(ratio) > RATIO_TOP:
            r = float(np.nanmax(ratio))
            over.append(f"{label(m)} (up to {r:,.0f}×)" if r >= 100 else
                        f"{label(m)} (up to {r:.2f}×)")
        ax.plot(x, y, color=c, marker=mk, ms=ms, lw=1.3, label=lab)
        ax2.plot(x + dodge * span, ratio, color=c, marker=mk, ms=ms, lw=1.3)
        if m == result.headline:
            cv = np.array([r["cv_over_floor"] for r in rows], float)
            ax2.plot(x, cv, color="black", ls="-.", marker="x", ms=8, mew=2, lw=1.2,
                     zorder=5, label=f"{label(m)}: control-variate estimate of E[RMS] / floor")
    any_paper = False
    # The paper's end points, also for methods not run here (then labelled "paper only").
    for m, pts in paper_curves.items():
        if not pts:
            continue
        c, mk = style(m)
        any_paper = True
        px, py = np.array(pts).T
        lab = None if m in result.methods else f"{label(m)} (paper only)"
        ax.plot(px, py, ls="none", marker=mk, ms=12, mfc="none", mec=c, mew=1.8, label=lab)
        ax2.plot(px, py / np.array([floor_at[x] for x in px]), ls="none", marker=mk, ms=12,
                 mfc="none", mec=c, mew=1.8)
    _floor_line(ax, floor_rows)
    if any_paper:
        ax.plot([], [], ls="none", marker="o", ms=12, mfc="none", mec="0.3", mew=1.8,
                label="paper's reported end points (open)")
    ax.fill_between([], [], color="0.85", label="floor ± 2 % (lower panel)")
    ax.set_ylabel("reprojection RMS, px")
    ax.set_title(f"{title}, {result.trials} trials per point", fontsize=11)
    ax.grid(alpha=0.3)
    ax.set_ylim(0, top)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    ax2.axhspan(0.98, 1.02, color="0.85", zorder=0)
    ax2.axhline(1.0, color="black", ls="--", lw=1.3)
    ax2.set_ylim(0.9, RATIO_TOP)
    ax2.set_ylabel("RMS / floor")
    ax2.set_xlabel(xlabel)
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=7.5, loc="upper right")
    ax2.set_title("RMS / floor, zoomed on the floor" + (
        "; above this panel: " + ", ".join(over) if over else ""), fontsize=8.5)
    _save(fig, path)


def table2_figure(path: str | os.PathLike, result) -> None:
    """Bars of the lab-like comparison (Table 2): ours beside the paper's, with the floor."""
    plt = pyplot()
    ours = {r["method"]: r for r in _rows(result, "table2")}
    paper = {m: v[None] for m, v in PAPER_RMS["table2"].items()}
    methods = [m for m in DEFAULT_METHODS if m in ours or m in paper]
    methods += [m for m in ours if m not in methods]
    fig, ax = plt.subplots(figsize=(7.5, 4.6), dpi=110)
    w = 0.38
    for i, m in enumerate(methods):
        c, _ = style(m)
        if m in ours:
            v = ours[m]["rms_px"]
            ax.bar(i - w / 2, v, w, color=c, label="ours" if i == 0 else None)
            ax.text(i - w / 2, v, f"{v:.4g}", ha="center", va="bottom", fontsize=8)
        if m in paper:
            ax.bar(i + w / 2, paper[m], w, color="none", edgecolor=c, hatch="//",
                   label="paper (hatched)" if i == 0 else None)
            ax.text(i + w / 2, paper[m], f"{paper[m]:.3f}", ha="center", va="bottom",
                    fontsize=8)
    fr = next(iter(ours.values()), None)
    if fr is not None:
        ax.axhline(fr["floor_px"], color="black", ls="--", lw=1.3,
                   label=f"statistical floor {fr['floor_px']:.4f} px")
    ax.set_xticks(np.arange(len(methods)),
                  [label(m) + ("" if m in ours else "\n(not run)") for m in methods])
    ax.set_yscale("log")
    ax.set_ylabel("reprojection RMS, px (log)")
    ax.set_xlabel("method")
    ax.set_title("Lab-like data set: 197 positions, 30 frames averaged"
                 + (f" (σ = {fr['effective_noise_px']:.4f} px after averaging), "
                    f"{result.trials} trials" if fr else ""), fontsize=10)
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8)
    _save(fig, path)


def model_error_figure(path: str | os.PathLike, result) -> None:
    """Model error against σ and against N, each with its Cramér-Rao limit (log scale)."""
    plt = pyplot()
    exps = [e for e in ("noise", "size") if _rows(result, e)]
    fig, axes = plt.subplots(1, max(1, len(exps)), figsize=(6.2 * max(1, len(exps)), 4.8),
                             dpi=110, squeeze=False)
    for ax, e in zip(axes[0], exps):
        for m in result.methods:
            rows = _rows(result, e, m)
            c, mk = style(m)
            ms, _ = _nested(result, m)  # nested markers, no dodge: these curves rise
            x = np.array([r["x"] for r in rows], float)
            ax.plot(x, [r["model_error_px"] for r in rows], color=c, marker=mk, ms=ms,
                    lw=1.3, label=label(m))
        _floor_line(ax, _rows(result, e, result.methods[0]), "crb_px",
                    "Cramér-Rao limit √(trace(G cov Gᵀ)/n)")
        ax.set_yscale("log")
        ax.set_xlabel(_X[e][0])
        ax.set_ylabel("model error (RMS over 1024 grid directions), px")
        ax.set_title("against centroid noise (197 points)" if e == "noise"
                     else "against data size (σ = 0.04 px)", fontsize=10)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    fig.suptitle(f"Model error of the calibrated model against the truth, {result.trials} "
                 "trials per point", fontsize=11)
    _save(fig, path)


def success_figure(path: str | os.PathLike, result) -> None:
    """Share of trials that reach the least-squares optimum against the initial-guess error."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 4.8), dpi=110)
    for m in result.methods:
        rows = _rows(result, "guess", m)
        c, mk = style(m)
        ms, dodge = _nested(result, m)
        ax.plot(np.array([r["x"] for r in rows], float) + dodge, [100 * r["success_rate"]
                for r in rows], color=c, marker=mk, ms=ms, lw=1.3, label=label(m))
    ax.set_xlabel("initial-guess error, fraction of each parameter's bound half-width")
    ax.set_ylabel("success rate, % of trials")
    ax.set_ylim(-5, 105)
    ax.set_title(f"Reaching the optimum (RMS within 1 % of it) from a displaced start; "
                 f"σ = 0.04 px, {result.trials} trials", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _save(fig, path)


def residual_figure(path: str | os.PathLike, result) -> None:
    """The residual map of the lab-like data set (paper Fig. 7)."""
    rm = result.residual_map
    residual_map(path, rm["xy"], rm["residuals"], rm["resolution"],
                 title=f"Residuals, {label(rm['method'])}, lab-like data", rms=rm["rms"])


#: File name -> drawing function, in report order.
FIGURES = {
    "fig5_noise.png": lambda p, r: sweep_figure(p, r, "noise"),
    "fig6_size.png": lambda p, r: sweep_figure(p, r, "size"),
    "table2.png": table2_figure,
    "fig7_residuals.png": residual_figure,
    "model_error.png": model_error_figure,
    "success_rate.png": success_figure,
}
