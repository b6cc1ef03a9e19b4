"""The thermal model of a sessions calibration: each thermal parameter against temperature,
every session's own fit with its error bar beside the fitted polynomial and its 1σ band."""

from __future__ import annotations

import os
from typing import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike

from .residuals import pyplot, save_figure


def thermal_curves(path: str | os.PathLike, *, temperatures_c: ArrayLike,
                   session_values: Mapping[str, tuple[Sequence[float], Sequence[float]]],
                   curves: Mapping[str, tuple[ArrayLike, ArrayLike, ArrayLike]],
                   units: Mapping[str, str]) -> None:
    """One panel per thermal parameter: each session fitted alone (value ± stderr) and the
    joint fit's polynomial with its 1σ band.

    Parameters
    ----------
    path : path of the figure
    temperatures_c : array_like, shape (S,)
        The sessions' temperatures, deg C.
    session_values : mapping of name -> (values (S,), stderr (S,))
        Each session's own calibration of the parameter.
    curves : mapping of name -> (T (M,), p(T) (M,), σ (M,))
        The joint fit's polynomial on a grid of temperatures and its standard error there.
    units : mapping of name -> str
    """
    plt = pyplot()
    names = list(curves)
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.4), squeeze=False)
    T = np.asarray(temperatures_c, dtype=float)
    for ax, n in zip(axes[0], names):
        tg, pg, sg = (np.asarray(a, dtype=float) for a in curves[n])
        ax.fill_between(tg, pg - sg, pg + sg, color="C0", alpha=0.25, lw=0,
                        label="joint fit ± 1σ")
        ax.plot(tg, pg, color="C0", lw=1.5)
        v, s = (np.asarray(a, dtype=float) for a in session_values[n])
        ax.errorbar(T, v, yerr=s, fmt="o", color="C3", ms=4, capsize=3,
                    label="each session alone")
        ax.set_xlabel("temperature, deg C")
        ax.set_ylabel(f"{n} [{units.get(n, '')}]")
        ax.ticklabel_format(axis="y", useOffset=True, style="sci", scilimits=(-3, 4))
        ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


__all__ = ["thermal_curves"]
