"""The paper's experiments as data: the sweeps' grids and the numbers it reports (MODEL.md §6).

The paper gives only the end points of each curve in its text (its figures were lost), so only
those are recorded here.  RMS values in px, 30 trials per point in the paper.
"""

from __future__ import annotations

import numpy as np

from ..solvers import METHODS

#: The paper's methods (the registry's ``in_paper`` trait), then the others, in registry order.
PAPER_METHODS = tuple(m.name for m in METHODS.values() if m.in_paper)
DEFAULT_METHODS = PAPER_METHODS + tuple(m.name for m in METHODS.values() if not m.in_paper)

#: Noise sweep (Fig. 5): centroid σ in px, 197 points.
NOISE_LEVELS_PX = tuple(float(s) for s in np.round(np.arange(0.02, 0.1401, 0.02), 2))
NOISE_SWEEP_POINTS = 197

#: Data-size sweep (Fig. 6): number of points at σ = 0.04 px.
SIZES = (60, 80, 100, 120, 140, 160, 180, 197)
SIZE_SWEEP_NOISE_PX = 0.04

#: Table 2 (real turntable data, 30 frames averaged per position).
TABLE2_FRAMES = 30

#: Reported RMS reprojection error, px: {experiment: {method: {x: rms}}}; x is σ (px) for
#: ``noise``, the number of points for ``size``, ``None`` for ``table2``.
PAPER_RMS: dict[str, dict[str, dict]] = {
    "noise": {"woa-lm": {0.02: 0.049, 0.14: 0.192}, "woa": {0.02: 0.170, 0.14: 0.237},
              "two-step": {0.02: 0.072, 0.14: 0.231}, "li": {0.02: 0.094, 0.14: 0.252}},
    "size": {"woa-lm": {60: 0.078, 197: 0.063}, "woa": {60: 0.168, 197: 0.117},
             "two-step": {60: 0.092, 197: 0.083}, "li": {60: 0.134, 197: 0.098}},
    "table2": {"woa-lm": {None: 0.039}, "woa": {None: 0.124}, "two-step": {None: 0.062},
               "li": {None: 0.098}},
}


def paper_value(experiment: str, method: str, x) -> float | None:
    """The paper's reported RMS (px) for one point of one curve, or None where it gives none."""
    curve = PAPER_RMS.get(experiment, {}).get(method, {})
    for k, v in curve.items():
        if k is None and x is None:
            return v
        if k is not None and x is not None and abs(float(k) - float(x)) < 1e-9:
            return v
    return None
