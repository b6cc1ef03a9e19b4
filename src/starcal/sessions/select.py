"""Which model the sessions support: for each declared camera parameter, one value for every
session, a line in temperature, or one value per session, chosen by how well each predicts a
session held out (leave-one-session-out), with the BIC beside it."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.result import CalibrationResult
from ..errors import InputError
from ..model.parameters import Parameters
from ..model.sensor import Sensor
from .data import SessionsData
from .fit import calibrate_sessions, held_out_errors

#: The declarations of a parameter, fewest parameters first (ties go to the earlier).
OPTIONS = ("shared", "linear", "per-session")
#: A richer declaration is kept only where it lowers the held-out squared error by more than
#: this many standard errors of the paired difference (over the held-out positions): a one-
#: sided test at a false-alarm rate of 2.3 % per parameter and option.
SIGNIFICANCE = 2.0


@dataclass(frozen=True)
class Declaration:
    """One candidate: the declarations of every chosen parameter, its fit and its figures.

    Attributes
    ----------
    name : str
        The parameter this candidate varies.
    option : str
        One of :data:`OPTIONS`, for ``name``.
    thermal : mapping of str -> int
    per_session : tuple of str
        The whole declaration fitted (the parameters decided before ``name`` as chosen).
    fit : CalibrationResult
    held_out_rms_px : float
        Every held-out session's positions pooled, px (NaN where a session cannot be held
        out: a line through one temperature).
    bic : float
    """

    name: str
    option: str
    thermal: Mapping[str, int]
    per_session: tuple[str, ...]
    fit: CalibrationResult
    held_out_rms_px: float
    bic: float


@dataclass(frozen=True)
class DeclarationSelection:
    """The chosen declaration of each parameter and every candidate tried.

    Attributes
    ----------
    candidates : tuple of Declaration
    chosen : mapping of str -> str
        Each parameter's option.
    thermal : mapping of str -> int
    per_session : tuple of str
        The chosen declaration, for :func:`~starcal.sessions.fit.calibrate_sessions`.
    best : Declaration
        The candidate of the chosen declaration (the last parameter's chosen one).
    """

    candidates: tuple[Declaration, ...]
    chosen: Mapping[str, str]
    thermal: Mapping[str, int]
    per_session: tuple[str, ...]
    best: Declaration

    def rows(self) -> tuple[dict, ...]:
        """Every candidate as the JSON and the report list it
        (:attr:`starcal.sessions.details.SessionsDetails.declarations`)."""
        return tuple({"parameter": c.name, "option": c.option, "n_free": c.fit.n_free,
                      "rms_px": c.fit.rms_px, "held_out_rms_px": c.held_out_rms_px,
                      "bic": c.bic, "chosen": self.chosen[c.name] == c.option}
                     for c in self.candidates)

    def table(self) -> str:
        """:func:`declarations_table` of :meth:`rows`."""
        return declarations_table(self.rows())


def declarations_table(rows) -> str:
    """One line per candidate of :meth:`DeclarationSelection.rows` (the JSON's, too):
    parameter, option, free parameters, RMS, held-out RMS, BIC minus the least of that
    parameter's, and which was chosen."""
    head = (f"{'parameter':<10} {'option':<12} {'free':>5} {'RMS px':>8} {'held-out':>8} "
            f"{'dBIC':>8}")
    lines = [head, "-" * len(head)]
    for name in dict.fromkeys(r["parameter"] for r in rows):
        mine = [r for r in rows if r["parameter"] == name]
        bmin = min(r["bic"] for r in mine)
        for r in mine:
            held = r["held_out_rms_px"]
            held = "-" if not math.isfinite(held) else f"{held:.5f}"
            lines.append(f"{name:<10} {r['option']:<12} {r['n_free']:5d} {r['rms_px']:8.5f} "
                         f"{held:>8} {r['bic'] - bmin:8.1f}"
                         + ("  <- chosen" if r["chosen"] else ""))
    return "\n".join(lines)


def choose_declarations(names: Sequence[str], fit_and_hold_out: Callable,
                        temperatures: Sequence[float | None], *,
                        thermal: Mapping[str, int] | None = None,
                        per_session: Sequence[str] = (),
                        options_of: Sequence[str] = OPTIONS) -> DeclarationSelection:
    """For each of ``names`` in turn, fit it under each of ``options_of`` (the names before it
    as chosen, the others as ``thermal`` and ``per_session`` declare).  Starting from the
    first (shared), an option with more parameters is kept where it predicts the held-out
    sessions better: the mean of each point's paired difference in squared held-out error
    below −:data:`SIGNIFICANCE` standard errors (the points' errors are correlated between
    candidates, so the difference, not the two RMS, is tested).

    Parameters
    ----------
    names : sequence of str
    fit_and_hold_out : callable
        ``(thermal, per_session) -> (CalibrationResult, e2)``: the fit of that declaration
        and each point's squared held-out error (NaN where a session cannot be held out).
    temperatures : sequence of float or None
        The sessions' (a line needs every one, and three distinct to hold one out).
    thermal, per_session
        The declarations of the parameters not chosen.
    options_of : sequence of str
        The options tried, fewest parameters first (a subset of :data:`OPTIONS`).

    Raises
    ------
    InputError
        Fewer than two sessions; a name also in ``thermal`` or ``per_session``.
    """
    if len(temperatures) < 2:
        raise InputError("choosing how parameters vary needs two sessions or more (one to "
                         "hold out)")
    fixed_th, fixed_ps = dict(thermal or {}), tuple(per_session)
    both = [n for n in names if n in fixed_th or n in fixed_ps]
    if both:
        raise InputError(f"{both[0]} is declared (--thermal or --per-session) and to be "
                         "chosen; give it one of the two")
    timed = all(t is not None for t in temperatures) and len(set(temperatures)) >= 3
    chosen: dict[str, str] = {}
    cands: list[Declaration] = []
    best = None
    for name in names:
        rows = []
        for option in options_of:
            if option == "linear" and not timed:
                continue  # a line needs every temperature, and three to be held out
            decl = {**chosen, name: option}
            th = {**fixed_th, **{k: 1 for k, v in decl.items() if v == "linear"}}
            ps = fixed_ps + tuple(k for k, v in decl.items() if v == "per-session")
            fit, e2 = fit_and_hold_out(th, ps)
            pooled = float(np.sqrt(np.mean(e2))) if np.isfinite(e2).all() else math.nan
            rows.append((Declaration(name, option, th, ps, fit, pooled, float(fit.bic)), e2))
        pick, pick_e2 = rows[0]
        for c, e2 in rows[1:]:
            if not (c.fit.success and np.isfinite(e2).all()):
                continue
            if not (pick.fit.success and np.isfinite(pick_e2).all()):
                # The simpler one is not believable, or cannot predict every session.
                pick, pick_e2 = c, e2
                continue
            d = e2 - pick_e2
            if d.mean() < -SIGNIFICANCE * d.std(ddof=1) / math.sqrt(len(d)):
                pick, pick_e2 = c, e2
        chosen[name] = pick.option
        best = pick
        cands += [c for c, _ in rows]
    return DeclarationSelection(tuple(cands), chosen, dict(best.thermal), best.per_session, best)


def select_declarations(data: SessionsData, names: Sequence[str], method: str = "lm", *,
                        sensor: Sensor | None = None, parameters: Parameters | None = None,
                        free: Iterable[str] | None = None, thermal: Mapping[str, int] | None = None,
                        per_session: Sequence[str] = (), seed: int | None = None,
                        options: Mapping[str, Any] | None = None, loss: str = "linear",
                        loss_scale: float | None = None) -> DeclarationSelection:
    """:func:`choose_declarations` of turntable sessions: each candidate by
    :func:`~starcal.sessions.fit.calibrate_sessions`, held out by
    :func:`~starcal.sessions.fit.held_out_errors` (shared, linear, per session)."""
    def fit_and_hold_out(th, ps):
        fit = calibrate_sessions(data, method, sensor=sensor, parameters=parameters,
                                 free=free, thermal=th, per_session=ps, seed=seed,
                                 options=options, loss=loss, loss_scale=loss_scale)
        return fit, held_out_errors(data, fit, method, sensor=fit.sensor,
                                    parameters=parameters, free=free, seed=fit.seed,
                                    options=options, loss=loss, loss_scale=fit.loss_scale)

    return choose_declarations(names, fit_and_hold_out, data.temperatures, thermal=thermal,
                               per_session=per_session)


__all__ = ["Declaration", "DeclarationSelection", "OPTIONS", "SIGNIFICANCE",
           "choose_declarations", "declarations_table", "select_declarations"]
