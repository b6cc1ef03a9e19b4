"""Is a converged fit believable?  The checks that turn "converged" into "a calibration".

A solver converges to *an* optimum; it can be the wrong one, or the right one of the wrong data.
After every fit the runner asks these questions; each "no" is a cause in
:attr:`Diagnosis.causes`, and a result with causes is not a success (the CLI exits 3 and names
them):

1. **Are the residuals noise, not a pattern?**  The whiteness ``W`` of the residuals (each
   point's against its nearest neighbour on the detector within its image,
   :func:`starcal.solvers.hybrid.whiteness`, over the unflagged points) is about 1 for noise and
   far below it where the model leaves a smooth field: wrong units, a flipped axis, a wrong
   resolution, a missing distortion term, or a method that stops short.  Measured on clean
   simulations (lab 30–197 positions, sky 3–10 images of 6–24 stars, 300 and 200 data sets
   each) the least ``W`` was 0.72; on the real tetra3 matches ``W`` = 0.92; a y-flipped sky
   gives 0.08, right ascension in hours 0.08.  Below :data:`WHITENESS_MIN` (0.5) counts as
   systematic, where at least :data:`MIN_POINTS` points have a neighbour (the spread of ``W``
   is about 0.18 at 30 points).  Where the method does not end in LM (Li, two-step, WOA) and
   LM from its answer does reach noise-like residuals, the cause named is the method.
2. **Do a few points decide the answer?**  After a least-squares fit with flagged outliers (or
   one that failed check 1), an LM refinement with the Cauchy loss starts from it; where it
   flags points and some parameter moves by more than :data:`ROBUST_SHIFT_MAX` (3) of its
   stderr, those outliers, not the data, chose the least-squares answer; they are named.
3. **Did the optimum stay inside the box?**  A parameter on its bound fails only where the bound
   binds: where the Gauss-Newton step with it released would go more than
   :data:`BOUND_BINDING` (3) stderr past it.  A parameter that merely sits there, within the
   scatter the data allow (noisy data, a term the data barely determine), gets a note.
   Parameters whose box is the whole circle (φ3) are periodic, never bounded.  After check 1
   or 4 failed, with no outliers of check 2 to explain it, the stderr are scaled by residuals
   that are not noise, so every parameter on a bound is then a cause: the bound may be what
   keeps the fit from the optimum.
4. **Where the centroid noise is stated, do the residuals match it?**  With σ_i the stated
   σ of point i (``calibrate --noise``: the per-frame σ over √n_frames), ``χ² = Σ |r_i|² / σ_i²``
   over the unflagged points follows χ²(2N − P) at the least-squares optimum of honest data.
   Above its upper :data:`NOISE_FALSE_ALARM` (10⁻³) quantile the fit fails: the model does not
   describe the data, the method stops short, or the noise is larger than stated (at 2N − P =
   384 the bound is χ²/dof = 1.24, RMS / floor = 1.11).  Below the lower 10⁻³ quantile the
   residuals are far below the stated noise: a note only (the noise is smaller than stated;
   nothing is wrong with the fit for that).  Honest data fail with probability 10⁻³ per
   calibration.

Checks 1–4 judge a solver's *optimum*.  After a fit that did not converge ``noise_like`` is None
(not judged), and the parameters on the search box's bounds where the solver stopped are named
(a bound may be why it did not converge, or they may be passing it on the way: without an
optimum the binding test cannot tell); the problem's hints are given as notes.  Where a check
fails the problem adds what it can tell about the likely cause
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
#: A bound binds where the released Gauss-Newton step goes this many stderr past it.
BOUND_BINDING = 3.0
#: Chance that honest data at the stated noise fail check 4 (per calibration), and the chance
#: of the note for residuals far below it.
NOISE_FALSE_ALARM = 1e-3
#: With a loose stopping rule, an answer that LM moves by more than this many stderr stops short.
STOP_SHORT_STDERR = 1.0


@dataclass(frozen=True)
class StatedNoise:
    """The centroid noise a user states: what check 4 holds the residuals against.

    Attributes
    ----------
    sigma_px : ndarray, shape (N,)
        Per-axis σ of each point's centroid, px.
    label : str
        How messages give it (``"0.04 px"``, ``"0.04 px per frame (0.0073 px per position,
        30 frames)"``).
    """

    sigma_px: np.ndarray
    label: str

    @classmethod
    def per_frame(cls, sigma_px: float, n_points: int, n_frames=None) -> "StatedNoise":
        """σ per frame and axis; a point that averages ``n_frames[i]`` frames has σ/√n_i.

        Parameters
        ----------
        sigma_px : float
            Stated per-frame σ, px (finite, > 0).
        n_points : int
        n_frames : array_like of int, shape (N,), optional
            Frames averaged into each point (default one each).
        """
        n = np.ones(n_points) if n_frames is None else np.asarray(n_frames, dtype=float)
        sig = float(sigma_px) / np.sqrt(n)
        label = f"{sigma_px:g} px"
        if (n > 1).any():
            eff = float(np.sqrt(np.mean(sig ** 2)))  # what the floor uses
            frames = f"{int(n[0])} frames" if np.ptp(n) == 0 else (
                f"{int(n.min())}-{int(n.max())} frames")
            label += f" per frame ({eff:.4g} px per position, {frames})"
        return cls(sig, label)

    @property
    def rms_sigma_px(self) -> float:
        """Quadratic mean of the points' σ: the σ of the statistical floor."""
        return float(np.sqrt(np.mean(self.sigma_px ** 2)))


@dataclass(frozen=True)
class NoiseTest:
    """Check 4's numbers: the residuals' χ² against the stated noise.

    Attributes
    ----------
    label : str
        The stated noise (:attr:`StatedNoise.label`).
    chi2 : float
        ``Σ |r_i|² / σ_i²`` over the unflagged points.
    dof : int
        ``2 N_in − P``.
    lower, upper : float
        The χ²(dof) quantiles at :data:`NOISE_FALSE_ALARM` and 1 − it.
    """

    label: str
    chi2: float
    dof: int
    lower: float
    upper: float

    @property
    def implied_sigma_ratio(self) -> float:
        """``sqrt(χ² / dof)``: the residuals' noise over the stated one (≈ 1 when right)."""
        return math.sqrt(self.chi2 / self.dof)

    def describe(self) -> str:
        """One clause: χ², its degrees of freedom and the bound passed or crossed."""
        return (f"χ² = {self.chi2:.1f} on {self.dof} degrees of freedom (χ²/dof "
                f"{self.chi2 / self.dof:.3f}; noise-like within [{self.lower:.1f}, "
                f"{self.upper:.1f}] at a false-alarm rate of {NOISE_FALSE_ALARM:g} per "
                "calibration)")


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
        Free parameters on their bounds (periodic ones excepted).
    causes : tuple of str
        One sentence per failed check, with the likely cause where the problem can tell.
    notes : tuple of str
        What is worth knowing but fails nothing (a parameter resting on a bound that does not
        bind; residuals far below the stated noise; the problem's hints after a fit that did
        not converge).
    judged : bool
        The fit converged, so checks 1, 2 and 4 ran (False: only check 3 did).
    noise_test : NoiseTest or None
        Check 4's numbers, where a noise was stated and the fit converged.
    """

    whiteness: float
    robust_shift: float
    pinned: tuple[str, ...]
    causes: tuple[str, ...]
    notes: tuple[str, ...] = ()
    judged: bool = True
    noise_test: NoiseTest | None = None

    @property
    def noise_like(self) -> bool | None:
        """No check failed; None for a fit that did not converge (its residuals are not those
        of an optimum, so they are not judged; ``null`` in the calibration JSON)."""
        return None if not self.judged else not self.causes


def diagnose(problem, result, *, solved=None, refit=None, polish=None,
             noise: StatedNoise | None = None, loose: bool = False) -> Diagnosis:
    """Run the checks of the module docstring on ``result``, a fit of ``problem``.

    Parameters
    ----------
    problem : CalibrationProblem
        The plain (least-squares) problem.
    result : CalibrationResult
    solved : CalibrationProblem, optional
        The problem the solver minimised (its robust wrapper), for check 3 (default ``problem``).
    refit : callable, optional
        ``refit(x0) -> CalibrationResult``: the Cauchy LM refinement of check 2 (skipped when
        None).
    polish : callable, optional
        ``polish(x0) -> CalibrationResult``: LM from the answer, for a method that does not end
        in LM (checks 1 and 4: is it the method that stops short?).
    noise : StatedNoise, optional
        The centroid noise the user states, for check 4 (skipped when None).
    loose : bool
        The method's LM was given a loose stopping rule (``ftol`` above 1e-6): check 1 then also
        asks ``polish`` whether the answer stops short where its residuals look like noise (a
        stop a few stderr short leaves residuals that still pass the whiteness test).
    """
    causes: list[str] = []
    notes: list[str] = []
    shift = math.nan
    if not result.converged:
        # Not an optimum: checks 1, 2 and 4 would judge residuals the solver did not finish
        # with.  A bound that binds may be why it did not converge, so check 3 still names it.
        pinned = _pinned(problem, result, solved or problem, causes, notes, optimum=False,
                         stopped=True)
        return Diagnosis(math.nan, shift, pinned, tuple(causes),
                         tuple(notes) + tuple(problem.likely_causes(result)), judged=False)
    polished: list = []

    def better():  # LM from the method's answer, computed once for checks 1 and 4
        if not polished:
            polished.append(polish(result.x) if polish is not None else None)
        return polished[0]

    w = residual_whiteness(problem, result)
    if w < WHITENESS_MIN:
        b = better()
        if b is not None and residual_whiteness(problem, b) >= WHITENESS_MIN \
                and b.rms_px < result.rms_px:
            causes.append(f"the residuals are systematic (whiteness {w:.2f} < {WHITENESS_MIN:g}) "
                          f"because method {result.method} stops short of the least-squares "
                          f"optimum: LM from its answer reaches RMS {b.rms_px:.4g} px (from "
                          f"{result.rms_px:.4g}) with noise-like residuals; use woa-lm or lm")
        else:
            causes.append(f"the residuals are systematic, not noise (whiteness {w:.2f} < "
                          f"{WHITENESS_MIN:g}): the model does not describe the data")
    elif loose and polish is not None:
        b = better()
        moved = _moved_stderr(result, b) if b is not None and b.converged else None
        if moved is not None and moved[1] > STOP_SHORT_STDERR:
            causes.append(f"method {result.method} stops short of the least-squares optimum "
                          f"(its loose ftol): LM from its answer moves {moved[0]} by "
                          f"{moved[1]:.1f} stderr and reaches RMS {b.rms_px:.4g} px (from "
                          f"{result.rms_px:.4g}); leave --ftol at its default")
    test = None if noise is None else noise_test(result, noise)
    if test is not None and test.chi2 > test.upper:
        b = better()
        bt = None if b is None else noise_test(b, noise)
        if bt is not None and bt.chi2 <= bt.upper:
            causes.append(f"the residuals are far above the stated noise σ = {test.label} "
                          f"because method {result.method} stops short of the least-squares "
                          f"optimum: {test.describe()}, while LM from its answer reaches RMS "
                          f"{b.rms_px:.4g} px (from {result.rms_px:.4g}), within the stated "
                          "noise; use woa-lm or lm")
        else:
            causes.append(f"the residuals are far above the stated noise σ = {test.label}: "
                          f"{test.describe()}: the model does not describe the data, or the "
                          "noise is larger than stated")
    elif test is not None and test.chi2 < test.lower:
        notes.append(f"the residuals are far below the stated noise σ = {test.label}: "
                     f"{test.describe()}: the noise is smaller than stated")
    # Residuals that are not noise scale the stderr of check 3 too: it cannot then tell a bound
    # that binds from one the data leave alone (unless outliers explain them, below).
    systematic = bool(causes)
    # The Cauchy refinement asks whether a few points decide the answer: after a least-squares
    # fit with flagged points, or one already found wanting (whose outliers may hide in a
    # wrong answer's large residuals).
    if refit is not None and result.loss == "linear" and (result.outliers or causes):
        robust = refit(result.x)
        moved = _moved_stderr(result, robust) if robust.outliers else None
        if moved is not None:
            worst, shift = moved
            if shift > ROBUST_SHIFT_MAX:
                listed = "; ".join(o.where() for o in robust.outliers[:5]) + (
                    "; ..." if len(robust.outliers) > 5 else "")
                causes.append(f"{len(robust.outliers)} outlier(s) ({listed}) pull this "
                              f"least-squares fit: {worst} moves by {shift:.1f} stderr when "
                              "they are down-weighted; remove them or use --loss cauchy")
                systematic = False  # the outliers are the cause to fix first
    pinned = _pinned(problem, result, solved or problem, causes, notes, optimum=not systematic)
    if causes:
        causes += list(problem.likely_causes(result))
    return Diagnosis(w, shift, pinned, tuple(causes), tuple(notes), noise_test=test)


def _moved_stderr(result, better) -> tuple[str, float] | None:
    """The free parameter that ``better`` moves most from ``result``, in ``better``'s stderr."""
    worst = None
    for n in result.free_names:
        se = better.stderr.get(n)
        if n in better.params and n in result.params and se and math.isfinite(se) and se > 0:
            z = abs(better.params[n] - result.params[n]) / se
            if worst is None or z > worst[1]:
                worst = (n, z)
    return worst


def noise_test(result, noise: StatedNoise) -> NoiseTest | None:
    """Check 4's χ² of ``result``'s unflagged pixel residuals against ``noise`` (None where
    there are no more residuals than free parameters)."""
    from scipy.stats import chi2 as chi2_dist

    keep = ~result.flagged
    dof = 2 * int(np.count_nonzero(keep)) - int(result.n_free)
    if dof < 1:
        return None
    r = np.asarray(result.residuals)[keep]
    s = np.broadcast_to(np.asarray(noise.sigma_px, dtype=float), keep.shape)[keep]
    chi2 = float(np.sum(np.sum(r * r, axis=1) / (s * s)))
    return NoiseTest(noise.label, chi2, dof, float(chi2_dist.ppf(NOISE_FALSE_ALARM, dof)),
                     float(chi2_dist.isf(NOISE_FALSE_ALARM, dof)))


def residual_whiteness(problem, result) -> float:
    """``W`` of a fit's weighted residuals over its unflagged points (NaN where fewer than
    :data:`MIN_POINTS` of them have a neighbour): one gross outlier alone would pull ``W``
    towards 1/2, and the outliers have their own check."""
    from ..solvers.hybrid import nearest_neighbours, whiteness

    keep = ~result.flagged
    groups = None if problem.groups is None else np.asarray(problem.groups)[keep]
    nn = nearest_neighbours(np.asarray(problem.positions)[keep], groups)
    e = result.residuals[keep] * np.asarray(problem.weights)[keep, None]
    if np.count_nonzero(nn >= 0) < MIN_POINTS or not np.isfinite(e).all():
        return math.nan
    return whiteness(e, nn)


def _pinned(problem, result, solved, causes: list[str], notes: list[str], *,
            optimum: bool = True, stopped: bool = False) -> tuple[str, ...]:
    """Check 3: parameters on their bounds, binding (a cause) or resting (a note).

    Away from a noise-like optimum (``optimum=False``: a fit that did not converge, or whose
    residuals failed check 1 or 4 without outliers to blame) the stderr are scaled by residuals that are not noise, so
    "within the scatter" means nothing: every parameter on a bound is named in one cause.
    """
    x = np.asarray(result.x)
    lo, hi = np.asarray(problem.lower), np.asarray(problem.upper)
    # An angle whose box is a whole turn (φ3) has no bound at all.
    periodic = np.array([problem.units.get(n) == "rad" for n in problem.free_names]) & (
        (hi - lo) >= 2 * math.pi - 1e-9)
    on = np.flatnonzero(((x <= lo) | (x >= hi)) & ~periodic)
    if not on.size:
        return ()
    names = problem.free_names
    listed = ", ".join(f"{names[i]} = {x[i]:.6g}" for i in on)
    if stopped:
        # Where the solver stopped, not an optimum: nothing is known of the residuals, and a
        # parameter may merely be passing its bound on the way (LM holds it there a while).
        causes.append(f"{listed} were on the search box's bounds when the solver stopped (if "
                      "they are still there once it converges, a bound may exclude the "
                      "optimum: widen the bounds, or check the nominal values and the data)")
        return tuple(names[i] for i in on)
    if not optimum:
        causes.append(f"{listed} ended on the search box's bounds, with residuals that are not "
                      "noise: a bound that excludes the optimum may be what stops the fit there "
                      "(widen the bounds, or check the nominal values and the data)")
        return tuple(names[i] for i in on)
    past = _released_step(solved, x, result.jac)
    binding, resting = [], []
    for i in on:
        # The step's sign that leaves the box: beyond the bound it sits on.  Without a dense
        # Jacobian (block problems) the step is unknown, and the bound counts as binding.
        beyond = math.inf if past is None else past[i] if x[i] >= hi[i] else -past[i]
        (binding if not beyond <= BOUND_BINDING else resting).append((i, beyond))
    if binding:
        causes.append(", ".join(f"{names[i]} = {x[i]:.6g}" for i, _ in binding)
                      + " ended on the search box's bounds, which bind (the data put the optimum"
                      + (f" {min(b for _, b in binding):.1f}+ stderr" if past is not None else "")
                      + " beyond them): bad points? wrong nominal values? The stderr assume "
                      "the bound is exact")
    for i, b in resting:
        notes.append(f"{names[i]} = {x[i]:.6g} rests on its bound, {max(b, 0.0):.1f} stderr from "
                     "where the data alone would put it: within their scatter (the data barely "
                     "determine it); its stderr assumes the bound")
    return tuple(names[i] for i in on)


def _released_step(solved, x, J) -> np.ndarray | None:
    """The Gauss-Newton step from ``x`` with every bound released, in stderr of each parameter
    (signed), or None where there is no dense Jacobian (structured problems)."""
    if J is None:
        return None
    r, J = solved.residuals_and_jacobian(x)
    if not (np.isfinite(r).all() and np.isfinite(J).all()):
        return None
    m, P = J.shape
    norms = np.sqrt(np.einsum("ij,ij->j", J, J))
    norms[norms == 0] = 1.0
    U, S, Vt = np.linalg.svd(J / norms, full_matrices=False)
    good = S > 1e-12 * S[0]
    step = -(Vt[good].T @ ((U[:, good].T @ r) / S[good])) / norms
    s2 = float(r @ r) / max(m - P, 1)
    var = ((Vt[good].T ** 2) / S[good] ** 2).sum(axis=1) / norms ** 2 * s2
    with np.errstate(divide="ignore", invalid="ignore"):
        return step / np.sqrt(var)


__all__ = ["BOUND_BINDING", "Diagnosis", "MIN_POINTS", "NOISE_FALSE_ALARM", "NoiseTest",
           "ROBUST_SHIFT_MAX", "StatedNoise", "WHITENESS_MIN", "diagnose", "noise_test"]
