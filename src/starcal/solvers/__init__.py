"""Calibration methods: one module each, one signature, one result type, and their traits.

Every solver is ``solve(problem, x0, *, rng=None, **options) -> SolverResult`` where ``problem``
implements :class:`~starcal.solvers.problem.LeastSquaresProblem` and ``x0`` is the free vector to
start from (global methods may ignore it and search the bounds).

What the rest of starcal needs to know about a method (its label, whether its answer is an LM
optimum, whether it needs the turntable model, where LM's options go, which options it takes)
is data: a :class:`Method` record in :data:`METHODS`.  The runner, the CLI, ``compare`` and the
experiments read these records; nothing else lists methods.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from typing import Any, Callable, Mapping

from ..errors import InputError
from . import hybrid, li, lm, twostep, woa
from .result import STATUS, SolverResult

Solver = Callable[..., SolverResult]


def _option_names(solve: Solver) -> tuple[str, ...]:
    # Keyword options of a solver's signature (beyond problem, x0, rng).
    skip = {"problem", "x0", "rng"}
    return tuple(n for n, p in inspect.signature(solve).parameters.items()
                 if n not in skip and p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD))


@dataclass(frozen=True)
class Method:
    """A calibration method and its traits.

    Attributes
    ----------
    name : str
        The key users type (``--method``).
    label : str
        A short description for help texts.
    short : str
        Its name in figures and tables ("WOA-LM").
    solve : callable
        ``solve(problem, x0, *, rng=None, **options) -> SolverResult``.
    options : tuple of str
        The options ``solve`` takes.
    ends_in_lm : bool
        Its answer is a Levenberg-Marquardt optimum, so a robust loss (an LM refinement of that
        answer) keeps it this method.  Only such methods take a robust loss.
    lab_only : bool
        It needs the turntable model's structure (the distortion at observed points, a
        distortion-free first step), so it cannot fit night-sky data.
    claims_convergence : bool
        It can say it converged (pure WOA spends a budget and never does).
    lm_options_key : str or None
        Where LM's own options (``ftol``, ...) go: ``""`` among the method's options, a key
        (``"lm_options"``) under which they are passed on, or None: the method has no LM stage.
    in_paper : bool
        One of the paper's methods.
    """

    name: str
    label: str
    short: str
    solve: Solver
    options: tuple[str, ...]
    ends_in_lm: bool
    lab_only: bool
    claims_convergence: bool
    lm_options_key: str | None
    in_paper: bool

    @property
    def takes_robust_loss(self) -> bool:
        """A robust loss is an LM refinement: only methods that end in LM take one."""
        return self.ends_in_lm

    def with_lm_options(self, options: Mapping[str, Any] | None,
                        lm_options: Mapping[str, Any]) -> dict[str, Any]:
        """``options`` with LM's ``lm_options`` put where this method passes them to LM.

        Raises
        ------
        InputError
            The method has no LM stage.
        """
        out = dict(options or {})
        if not lm_options:
            return out
        if self.lm_options_key is None:
            raise InputError(f"{', '.join(lm_options)}: LM's stopping rule, but method "
                             f"{self.name} has no LM stage")
        if self.lm_options_key == "":
            out.update(lm_options)
        else:
            out[self.lm_options_key] = {**dict(out.get(self.lm_options_key) or {}), **lm_options}
        return out

    def check_options(self, options: Mapping[str, Any] | None) -> dict[str, Any]:
        """The options as a dict, or an :class:`InputError` naming an unknown one."""
        opts = dict(options or {})
        unknown = [k for k in opts if k not in self.options]
        if unknown:
            raise InputError(f"method {self.name} has no option {unknown[0]!r}; it takes "
                             f"{', '.join(self.options) or 'none'}")
        return opts


def _method(name, label, short, module, *, options_of=None, **traits) -> Method:
    return Method(name, label, short, module.solve, _option_names(options_of or module.solve),
                  **traits)


#: The registered methods, in the order tables list them (ours first, then the paper's rivals).
METHODS: dict[str, Method] = {m.name: m for m in (
    _method("woa-lm", "hybrid WOA-LM: whale search, LM refinement, judged hand-off", "WOA-LM",
            hybrid, ends_in_lm=True, lab_only=False, claims_convergence=True,
            lm_options_key="lm_options", in_paper=True),
    _method("lm", "Levenberg-Marquardt from the nominal values", "LM", lm, ends_in_lm=True,
            lab_only=False, claims_convergence=True, lm_options_key="", in_paper=False),
    _method("woa", "Whale Optimization Algorithm (Mirjalili & Lewis 2016)", "WOA", woa,
            ends_in_lm=False, lab_only=False, claims_convergence=False, lm_options_key=None,
            in_paper=True),
    _method("two-step", "two-step method (Wei et al. 2014)", "two-step", twostep,
            options_of=lm.solve, ends_in_lm=False, lab_only=True, claims_convergence=True,
            lm_options_key="", in_paper=True),
    _method("li", "Li's method: distortion at the observed points", "Li", li,
            options_of=lm.solve, ends_in_lm=False, lab_only=True, claims_convergence=True,
            lm_options_key="", in_paper=True),
)}


def get_method(name: str) -> Method:
    """The record of method ``name``, or an :class:`InputError` listing the known ones."""
    try:
        return METHODS[name]
    except (KeyError, TypeError):
        raise InputError(f"unknown method {name!r}; expected one of {', '.join(METHODS)}") \
            from None


def describe(names) -> str:
    """``name (label)`` of each method, for help texts."""
    return "; ".join(f"{n}: {METHODS[n].label}" for n in names)


def sky_methods() -> tuple[str, ...]:
    """Names of the methods that can fit night-sky data."""
    return tuple(m.name for m in METHODS.values() if not m.lab_only)


__all__ = ["METHODS", "Method", "STATUS", "Solver", "SolverResult", "describe", "get_method",
           "sky_methods"]
