"""The runner: one way from a problem and a method to a :class:`CalibrationResult`.

:func:`run` is what every calibration goes through, lab or sky: it checks the method and its
options against the method's record (:data:`starcal.solvers.METHODS`), draws and records the
seed, times the solve, applies a robust loss where asked, flags the outliers and wraps the
answer with the one covariance rule (:mod:`starcal.core.result`).  The front doors
(:func:`starcal.calibrate`, :func:`starcal.sky.fit_sky`) validate their data and build the
problem; this does the rest.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Mapping

import numpy as np
from numpy.typing import ArrayLike

from ..errors import InputError
from ..solvers import METHODS, get_method, lm
from . import robust
from .checks import resolve_seed
from .diagnosis import StatedNoise, diagnose
from .problem import CalibrationProblem
from .result import CalibrationResult, build_result


def run(problem: CalibrationProblem, method: str = "lm", *, x0: ArrayLike | None = None,
        seed: int | None = None, options: Mapping[str, Any] | None = None,
        loss: str = "linear", loss_scale: float | None = None,
        weight_source: str | None = None, notes: tuple[str, ...] = (),
        check: bool = True, uncertainties: bool = True,
        noise: StatedNoise | None = None) -> CalibrationResult:
    """Solve ``problem`` with ``method`` and wrap the answer.

    Parameters
    ----------
    problem : CalibrationProblem
        A lab or sky problem (its weights already set).
    method : str
        A key of :data:`starcal.solvers.METHODS`.
    x0 : array_like, shape (P,), optional
        Start (default ``problem.x0()``); global methods search the box instead.
    seed : int, optional
        Seed of the method's random numbers (``numpy.random.default_rng(seed)``); drawn and
        recorded in ``result.seed`` when None.
    options : mapping, optional
        The method's options (checked against its record).
    loss : {"linear", "huber", "cauchy"}
        Least squares, or a robust loss (:mod:`starcal.core.robust`; only for methods that end
        in LM).
    loss_scale : float, optional
        Robust loss scale in px (default: :data:`starcal.core.robust.DEFAULT_SCALE_SIGMAS`
        robust σ of a preliminary least-squares fit).
    weight_source : str, optional
        Recorded: where ``problem.weights`` came from.
    notes : tuple of str
        Warnings of the front door, passed on into the result.
    check : bool
        Diagnose the answer (:mod:`starcal.core.diagnosis`); a converged fit that fails a check
        is not a success (status 7), and the causes are among its warnings.
    uncertainties : bool
        Compute the covariance (False: stderr and covariance are NaN; for fits whose answer
        alone is used, such as cross-validation's training fits).
    noise : StatedNoise, optional
        The centroid noise the user states: the diagnosis holds the residuals against it (a
        fit far above it is not a success).  Without it, woa-lm's option ``noise_px`` (in
        residual units, px × weight, as its acceptance test reads it) is used where given.

    Raises
    ------
    InputError
        An unknown method, loss or option; a lab-only method on other data; a robust loss with
        a method that does not end in LM; a bad seed.
    """
    record, opts, seed, res, solved, loss_scale, elapsed = _solve(
        problem, method, x0, seed, options, loss, loss_scale, None, timed=True)
    assessment = robust.assess(problem, res.x, loss)
    result = build_result(record.name, problem, solved, res, elapsed, assessment=assessment,
                          loss=loss, loss_scale=loss_scale, seed=seed,
                          weight_source=weight_source, notes=tuple(notes),
                          uncertainties=uncertainties)
    if not check:
        return result

    def refit(x):  # the Cauchy refinement that asks whether outliers decide the answer
        return run(problem, "lm", x0=x, loss="cauchy", weight_source=weight_source, check=False)

    loose = _loose(opts)

    def polish(x):  # LM from a method's answer: does the method stop short?
        # Its stderr are read only under a loose ftol (how far it moves the answer).
        return run(problem, "lm", x0=x, weight_source=weight_source, check=False,
                   uncertainties=loose)

    if noise is None and opts.get("noise_px") is not None:
        # The solver was told the noise; an answer far above it must not pass as a success.
        w = np.asarray(problem.weights, dtype=float)
        noise = StatedNoise(float(opts["noise_px"]) / w, f"{opts['noise_px']:g} px" + (
            "" if np.all(w == 1) else " (option noise_px, in weighted residual units)"))
    diag = diagnose(problem, result, solved=solved, refit=refit,
                    polish=None if (record.ends_in_lm and not loose) or loss != "linear"
                    else polish, noise=noise, loose=loose)
    warnings = result.warnings + diag.notes
    if not diag.judged:
        # Did not converge: the message says so already; parameters on bounds are named in it
        # (once: not among the warnings too).
        message = "; ".join((result.message,) + diag.causes)
        return dataclasses.replace(result, diagnosis=diag, message=message, warnings=warnings)
    warnings += diag.causes
    if diag.noise_like:
        return dataclasses.replace(result, diagnosis=diag, warnings=warnings)
    failed = result.success
    return dataclasses.replace(
        result, diagnosis=diag, success=False, status=7 if failed else result.status,
        message=(_but(result, diag.causes[0]) if failed else result.message),
        warnings=warnings)


def solve_only(problem: CalibrationProblem, method: str = "lm", *,
               x0: ArrayLike | None = None, seed: int | None = None,
               options: Mapping[str, Any] | None = None, loss: str = "linear",
               loss_scale: float | None = None, refine_x0: ArrayLike | None = None):
    """The solve of :func:`run` alone, for fits whose answer alone is used (the training fits
    of cross-validation): the same checks, method and robust loss, but no result (no
    residual figures, angles, outliers, covariance or diagnosis, which cost as much as the
    solve at 10,000 images).

    Parameters are those of :func:`run`, and

    refine_x0 : array_like, shape (P,), optional
        With a robust loss, the start of its LM refinement in place of the least-squares
        answer (whose residuals still set the loss scale): a start near the robust optimum
        (the full fit's answer for a training fit), which needs fewer iterations.

    Returns
    -------
    (SolverResult, float or None)
        The solver's answer and the loss scale used, px (None for least squares, or as given).
    """
    _, _, _, res, _, loss_scale, _ = _solve(problem, method, x0, seed, options, loss,
                                            loss_scale, refine_x0, timed=False)
    return res, loss_scale


def _solve(problem, method, x0, seed, options, loss, loss_scale, refine_x0, *, timed):
    # run's checks and solve; ``timed``: the compiled kernels loaded before the clock starts.
    record = get_method(method)
    if loss not in robust.LOSSES:
        raise InputError(f"unknown loss {loss!r}; expected one of {', '.join(robust.LOSSES)}")
    if record.lab_only and problem.kind != "lab":
        raise InputError(f"method {record.name} works on turntable lab data only, not on "
                         f"{problem.kind} data (use one of "
                         f"{', '.join(m.name for m in METHODS.values() if not m.lab_only)})")
    if loss != "linear" and not record.takes_robust_loss:
        # The robust stage is an LM refinement; it would turn WOA, Li or two-step into LM
        # under their own names.
        raise InputError(f"loss {loss!r} needs a method that ends in LM "
                         f"({' or '.join(m.name for m in METHODS.values() if m.takes_robust_loss)}"
                         f"), not {record.name!r}; with {record.name} use --loss linear")
    opts = record.check_options(options)
    seed = resolve_seed(seed)
    rng = np.random.default_rng(seed)
    x0 = problem.x0() if x0 is None else np.asarray(x0, dtype=float)
    if timed:
        # Loads the compiled kernels before the clock starts (the Jacobian in blocks where the
        # problem has a block structure: 10,000 images' dense Jacobian would take 96 GB).
        lm.warm_up(problem, x0)
    t0 = time.perf_counter()
    if loss == "linear":
        res, solved = record.solve(problem, x0, rng=rng, **opts), problem
    else:
        res, solved, loss_scale = robust.solve_robust(problem, record.solve, x0, loss=loss,
                                                      loss_scale=loss_scale, rng=rng,
                                                      options=opts, refine_x0=refine_x0)
    elapsed = time.perf_counter() - t0
    return record, opts, seed, res, solved, loss_scale, elapsed


#: How woa-lm's message says its own test accepted the answer (solvers/hybrid.py).
_ACCEPTED = "; global optimum accepted ("


def _but(result, cause: str) -> str:
    """The message of a converged fit that failed the diagnosis: the solver's, then the cause.

    Where woa-lm's hand-off test had accepted the answer, the two verdicts are said as one
    that does not contradict itself: which test passed on what, and which failed on what.  Its
    test reads every point's residual (isolated large residuals, the outliers, look like noise
    to the whiteness test: each is unlike its neighbour) where the diagnosis reads only the
    points not flagged.
    """
    head, sep, why = result.message.partition(_ACCEPTED)
    if not sep:
        return f"{result.message}; but {cause}"
    why = (why[:-1] if why.endswith(")") else why).replace(" (residuals look like noise)", "")
    n = len(result.flagged)
    k = int(np.count_nonzero(result.flagged))
    over = (f"over all {n} points, the {k} flagged as outliers included (an isolated large "
            "residual is unlike its neighbours, so it reads as noise there)" if k else
            f"over all {n} points")
    return (f"{head}; woa-lm's own hand-off test accepted it as the global optimum ({why}, "
            f"{over}), but the diagnosis over the {n - k} points not flagged fails: {cause}")


def _loose(opts) -> bool:
    """Whether the options (or the LM options nested in them) loosen LM's ftol past
    :data:`starcal.solvers.lm.LOOSE_FTOL`."""
    from ..solvers.lm import LOOSE_FTOL

    for k, v in dict(opts or {}).items():
        if isinstance(v, Mapping) and _loose(v):
            return True
        if k == "ftol" and isinstance(v, (int, float)) and v > LOOSE_FTOL:
            return True
    return False


__all__ = ["run", "solve_only"]
