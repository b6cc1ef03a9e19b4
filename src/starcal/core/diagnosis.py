"""Is a converged fit believable?  The checks that turn "converged" into "a calibration".

A solver converges to *an* optimum; it can be the wrong one, or the right one of the wrong data.
After every fit the runner asks three questions; each "no" is a cause in
:attr:`Diagnosis.causes`, and a result with causes is not a success (the CLI exits 3 and names
them):

1. **Are the residuals noise, not a pattern?**  The whiteness ``W`` of the residuals (each
   point's against its nearest neighbour on the detector within its image,
   :class:`starcal.solvers.hybrid.Judge`) is about 1 for noise and far below it where the
   model leaves a smooth field: wrong units, a flipped axis, a wrong resolution, a missing
   distortion term.  Measured on clean simulations (lab 30–197 positions, sky 3–10 images of
   6–24 stars, 300 and 200 data sets each) the least ``W`` was 0.72; on the real tetra3 matches
   ``W`` = 0.92; a y-flipped sky gives 0.08, right ascension in hours 0.08.  Below
   :data:`WHITENESS_MIN` (0.5) counts as systematic, where at least :data:`MIN_POINTS` points
   have a neighbour (the spread of ``W`` is about 0.18 at 30 points).
2. **Do a few points decide the answer?**  After a least-squares fit with flagged outliers (or
   one that failed check 1), an LM refinement with the Cauchy loss starts from it; where it
   flags points and some parameter moves by more than :data:`ROBUST_SHIFT_MAX` (3) of its
   stderr, those outliers, not the data, chose the least-squares answer; they are named.
3. **Did the optimum stay inside the box?**  Parameters that ended on their bounds.

Where a check fails the problem adds what it can tell about the likely cause
(``problem.likely_causes``: angles in radians, right ascension in hours, a mirrored image).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Whiteness below this is a systematic residual field (module docstring).
WHITENESS_MIN = 0.5
#: Fewest points with a neighbour for the whiteness test to judge.
MIN_POINTS = 30
#: Largest shift (robust stderr) of any parameter between least squares and a Cauchy refinement.
ROBUST_SHIFT_MAX = 3.0


@dataclass(frozen=True)
class Diagnosis:
    """The answers to the module docstring's questions.

    Attributes
    ----------
    whiteness : float
        ``W`` of the fit's weighted residuals (NaN where too few points have a neighbour).
    robust_shift : float
        Largest |least squares − Cauchy refinement| over the free calibration parameters, in
        the refinement's stderr (NaN where not computed: a robust fit, or nothing flagged).
    pinned : tuple of str
        Free parameters on their bounds.
    causes : tuple of str
        One sentence per failed check, with the likely cause where the problem can tell.
    """

    whiteness: float
    robust_shift: float
    pinned: tuple[str, ...]
    causes: tuple[str, ...]

    @property
    def noise_like(self) -> bool:
        """No check failed."""
        return not self.causes


def diagnose(problem, result, refit=None) -> Diagnosis:
    """Run the checks of the module docstring on ``result``, a fit of ``problem``.

    Parameters
    ----------
    problem : CalibrationProblem
        The plain (least-squares) problem.
    result : CalibrationResult
    refit : callable, optional
        ``refit(x0) -> CalibrationResult``: the Cauchy LM refinement for check 2 (skipped when
        None).
    """
    from ..solvers.hybrid import nearest_neighbours, whiteness

    causes: list[str] = []
    # Over the unflagged points: one gross outlier alone would pull W towards 1/2, and the
    # outliers have their own check.
    keep = ~result.flagged
    groups = None if problem.groups is None else np.asarray(problem.groups)[keep]
    nn = nearest_neighbours(np.asarray(problem.positions)[keep], groups)
    e = result.residuals[keep] * np.asarray(problem.weights)[keep, None]
    w = (whiteness(e, nn) if np.count_nonzero(nn >= 0) >= MIN_POINTS and np.isfinite(e).all()
         else math.nan)
    if w < WHITENESS_MIN:
        causes.append(f"the residuals are systematic, not noise (whiteness {w:.2f} < "
                      f"{WHITENESS_MIN:g}): the model does not describe the data")
    shift = math.nan
    # The Cauchy refinement asks whether a few points decide the answer: after a least-squares
    # fit with flagged points, or one already found wanting (whose outliers may hide in a
    # wrong answer's large residuals).
    if refit is not None and result.loss == "linear" and (result.outliers or causes):
        robust = refit(result.x)
        names = robust.free_names
        sd = np.array([robust.stderr[n] for n in names])
        d = np.abs(np.array([result.params[n] - robust.params[n] for n in names]))
        ok = np.isfinite(sd) & (sd > 0)
        if ok.any() and robust.outliers:
            z = d[ok] / sd[ok]
            shift = float(z.max())
            if shift > ROBUST_SHIFT_MAX:
                worst = names[int(np.flatnonzero(ok)[int(np.argmax(z))])]
                listed = "; ".join(o.where() for o in robust.outliers[:5]) + (
                    "; ..." if len(robust.outliers) > 5 else "")
                causes.append(f"{len(robust.outliers)} outlier(s) ({listed}) pull this "
                              f"least-squares fit: {worst} moves by {shift:.1f} stderr when "
                              "they are down-weighted; remove them or use --loss cauchy")
    x = np.asarray(result.x)
    on = np.flatnonzero((x <= problem.lower) | (x >= problem.upper))
    pinned = tuple(problem.free_names[i] for i in on)
    if pinned:
        causes.append(", ".join(f"{problem.free_names[i]} = {x[i]:.6g}" for i in on)
                      + " ended on the search box's bounds: the optimum lies outside it (bad "
                      "points? wrong nominal values?); the stderr assume the bound is exact")
    if causes:
        causes += list(problem.likely_causes(result))
    return Diagnosis(w, shift, pinned, tuple(causes))


__all__ = ["Diagnosis", "MIN_POINTS", "ROBUST_SHIFT_MAX", "WHITENESS_MIN", "diagnose"]
