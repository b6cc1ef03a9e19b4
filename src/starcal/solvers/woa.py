"""Whale Optimization Algorithm (Mirjalili & Lewis 2016), MODEL.md §7.

Whales are free vectors in the box ``[lower, upper]``.  Each iteration ``t = 0 … T−1``:

1. the whole population is evaluated in **one** call of ``problem.residuals_batch`` and the
   leader ``X*`` (best whale so far) is updated;
2. ``a = 2 − 2t/T``; per whale ``A = 2a·r1 − a``, ``C = 2·r2`` and ``p ~ U(0, 1)``;
3. if ``p < ½``: when ``|A| < 1`` encircle the leader, ``X ← X* − A·|C·X* − X|``; when
   ``|A| ≥ 1`` explore around a random whale ``X_r``, ``X ← X_r − A·|C·X_r − X|``;
   otherwise spiral, ``X ← |X* − X|·e^{bl}·cos(2πl) + X*`` (``b = 1``);
4. positions are clipped to the box.

Fitness is the objective of MODEL.md §5 (the sum of squared weighted residuals; the RMS is a
monotone function of it).  Points behind the sensor give +inf, which never leads.

The reference formulation leaves choices open; each is an option (defaults in brackets):

- ``coefficients`` [``"scalar"``]: one ``r1``, ``r2`` per whale, as in the authors' published
  code, or ``"vector"``: one per whale and dimension, as the article's vector notation reads
  (then the ``|A| ≥ 1`` test is made per dimension);
- ``spiral`` [``"uniform"``]: ``l ~ U(−1, 1)`` as the article says, or ``"shrinking"``:
  ``l = (a2 − 1)·rand + 1`` with ``a2`` falling from −1 to −2, as the authors' code does;
- ``random_whale`` [``"per-whale"``]: one random whale per exploring whale (the article), or
  ``"per-dimension"``: a fresh random whale for each coordinate (the authors' code);
- ``normalize`` [True]: search in the unit box ``(x − lower)/(upper − lower)``.  The update
  ``|C·X* − X|`` is not invariant to the units or origin of a coordinate, and the free vector
  mixes millimetres, pixels and mm⁻⁴ over 10 orders of magnitude; in the unit box every
  parameter is treated alike.  ``False`` runs in raw units, as the reference does.

A property of the reference update worth knowing: when a whale sits on the leader,
``|C·X* − X| = |C − 1|·|X*|`` is not zero unless ``X*`` is the origin, so encircling whales keep
scattering by about ``a·|X*|`` and settle only as ``a → 0``.  WOA alone is therefore a coarse
optimiser (on the paper's problem, 30 × 500 leaves tens of px of RMS); it is a global search
to hand over to LM, which :mod:`.hybrid` does.

:func:`solve` is the vectorised implementation; :func:`solve_plain` is the same algorithm
written the plain way (one whale and one coordinate at a time, one model call per whale).  Both
draw the same random numbers in the same order, so with the same seed they follow the same
trajectory; the plain one exists to test the fast one and to show the speed ratio.
"""

from __future__ import annotations

from dataclasses import dataclass

import math

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError
from ..model._kernels import lab_residuals_batch
from .problem import LeastSquaresProblem
from .result import STATUS, SolverResult

Array = NDArray[np.float64]

COEFFICIENTS = ("scalar", "vector")
SPIRALS = ("uniform", "shrinking")
RANDOM_WHALES = ("per-whale", "per-dimension")


class Swarm:
    """A whale population that advances one iteration at a time (the hybrid drives it too).

    Parameters
    ----------
    problem : LeastSquaresProblem
        Supplies ``residuals_batch`` and the box ``lower``, ``upper`` (all finite).
    rng : numpy.random.Generator
        Source of every random number.
    n_whales : int
        Population size M (paper-sized: 30).
    max_iter : int
        T, the length of the schedule of ``a`` (paper-sized: 500).
    b : float
        Shape of the logarithmic spiral.
    coefficients, spiral, random_whale, normalize
        The variants of the module docstring.
    init : array_like, shape (K, P), optional
        Free vectors to place among the initial whales (the rest are uniform in the box).

    Attributes
    ----------
    U : ndarray, shape (M, P)
        Positions in search coordinates (the unit box when ``normalize``).
    fitness : ndarray, shape (M,)
        Sum of squared residuals of the positions last evaluated.
    best_u : ndarray, shape (P,)
        The leader, search coordinates.
    best_fitness : float
    t : int
        Iterations done.
    nfev : int
        Parameter vectors evaluated.
    history : list of float
        ``best_fitness`` after each iteration's evaluation.
    """

    def __init__(self, problem: LeastSquaresProblem, rng: np.random.Generator, *,
                 n_whales: int = 30, max_iter: int = 500, b: float = 1.0,
                 coefficients: str = "scalar", spiral: str = "uniform",
                 random_whale: str = "per-whale", normalize: bool = True,
                 init: ArrayLike | None = None):
        _check_choice("coefficients", coefficients, COEFFICIENTS)
        _check_choice("spiral", spiral, SPIRALS)
        _check_choice("random_whale", random_whale, RANDOM_WHALES)
        if n_whales < 2:
            raise InputError(f"WOA option n_whales must be at least 2, got {n_whales}")
        if max_iter < 1:
            raise InputError(f"WOA option max_iter must be at least 1, got {max_iter}")
        lo = np.asarray(problem.lower, dtype=float)
        hi = np.asarray(problem.upper, dtype=float)
        if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
            raise InputError("WOA needs finite bounds on every free parameter (its search box)")
        self.problem = problem
        self.rng = rng
        self.M, self.P = int(n_whales), lo.size
        self.T = int(max_iter)
        self.b = float(b)
        self.coefficients, self.spiral, self.random_whale = coefficients, spiral, random_whale
        self.normalize = bool(normalize)
        if self.normalize:
            self._lo, self._span = lo, hi - lo
            self.box_lo, self.box_hi = np.zeros(self.P), np.ones(self.P)
        else:
            self._lo, self._span = np.zeros(self.P), np.ones(self.P)
            self.box_lo, self.box_hi = lo, hi
        self.U = self.box_lo + (self.box_hi - self.box_lo) * rng.random((self.M, self.P))
        if init is not None:
            init = np.atleast_2d(np.asarray(init, dtype=float))[: self.M]
            self.U[: len(init)] = np.clip(self.to_search(init), self.box_lo, self.box_hi)
        self.fitness = np.full(self.M, np.inf)
        self.best_u = self.U[0].copy()
        self.best_fitness = math.inf
        self.t = 0
        self.nfev = 0
        self.history: list[float] = []
        kc = self.P if coefficients == "vector" else 1
        self._K = 2 * kc + 2 + (self.P if random_whale == "per-dimension" else 1)
        # Looked up on the class: a wrapper that forwards attributes to a lab problem (the
        # robust loss's) has residuals of its own, which the lab kernel's are not.
        inputs = getattr(type(problem), "compiled_batch_inputs", None)
        self._compiled = inputs(problem) if inputs is not None else None
        if self._compiled is not None:
            values = self._compiled[0]
            self._F = np.empty((self.M, values.size))
            self._F[:] = values
            self._R = np.empty((self.M, problem.n_residuals))

    # -- coordinates ------------------------------------------------------------------------
    def to_free(self, U: ArrayLike) -> Array:
        """Free vectors from search coordinates."""
        return self._lo + np.asarray(U) * self._span

    def to_search(self, X: ArrayLike) -> Array:
        """Search coordinates from free vectors."""
        return (np.asarray(X) - self._lo) / self._span

    @property
    def best_x(self) -> Array:
        """The leader as a free vector, clipped into the problem's box."""
        return np.clip(self.to_free(self.best_u), self.problem.lower, self.problem.upper)

    # -- one iteration ----------------------------------------------------------------------
    def evaluate(self) -> None:
        """Fitness of the whole population in one batched model call; update the leader."""
        if self._compiled is not None:
            _, free, wc, obs, weights = self._compiled
            fit = _evaluate_lab(self.U, self._lo, self._span, free, wc, obs, weights, self._F,
                                self._R)
        else:
            fit = _sum_squares(self.problem.residuals_batch(self.to_free(self.U)))
        self.fitness = fit
        self.nfev += self.M
        k = int(np.argmin(fit))
        if fit[k] < self.best_fitness:
            self.best_fitness = float(fit[k])
            self.best_u = self.U[k].copy()
        self.history.append(self.best_fitness)

    def draws(self) -> Array:
        """This iteration's random numbers, one ``(M, K)`` block in a fixed layout.

        Columns: ``r1`` (1 or P), ``r2`` (1 or P), ``p``, ``l``, and the random whale (1 or P,
        as a uniform number; whale ``floor(u·M)``).
        """
        return self.rng.random((self.M, self._K))

    def schedule(self) -> tuple[float, float]:
        """``a`` (2 → 0) and ``a2`` (−1 → −2) at the current iteration."""
        frac = self.t / self.T
        return 2.0 - 2.0 * frac, -1.0 - frac

    def move(self) -> None:
        """Update every position at once (steps 2–4, one compiled loop over the population)."""
        a, a2 = self.schedule()
        new = np.empty_like(self.U)
        _move(self.U, self.best_u, self.draws(), a, a2, self.b, self.coefficients == "vector",
              self.spiral == "shrinking", self.random_whale == "per-dimension",
              self.box_lo, self.box_hi, new)
        self.U = new
        self.t += 1

    def step(self) -> None:
        """One iteration: evaluate, then move."""
        self.evaluate()
        self.move()


def solve(problem: LeastSquaresProblem, x0: ArrayLike | None = None, *, rng=None,
          n_whales: int = 30, max_iter: int = 500, b: float = 1.0,
          coefficients: str = "scalar", spiral: str = "uniform",
          random_whale: str = "per-whale", normalize: bool = True,
          include_x0: bool = False) -> SolverResult:
    """Minimise the sum of squared residuals by WOA over the box of the free parameters.

    Parameters
    ----------
    problem : LeastSquaresProblem
    x0 : array_like, shape (P,), optional
        Ignored unless ``include_x0`` (a global method needs no initial guess).
    rng : numpy.random.Generator or int or None
        Random source (``numpy.random.default_rng(rng)`` if not a Generator).
    n_whales, max_iter : int
        Population size and iterations; the budget is ``n_whales * max_iter`` evaluations.
    b : float
        Spiral shape (1 in the reference).
    coefficients, spiral, random_whale, normalize : see the module docstring.
    include_x0 : bool
        Make ``x0`` one of the initial whales.

    Returns
    -------
    SolverResult
        The leader.  ``status`` 5 and ``success`` False: a population method that spent its
        budget cannot claim an optimum.  ``info.history`` (T,) is the best sum of squares
        after each iteration.
    """
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    init = None if not include_x0 or x0 is None else np.asarray(x0, dtype=float)[None]
    swarm = Swarm(problem, rng, n_whales=n_whales, max_iter=max_iter, b=b,
                  coefficients=coefficients, spiral=spiral, random_whale=random_whale,
                  normalize=normalize, init=init)
    if swarm._compiled is not None:
        _run_compiled(swarm, swarm._compiled)
    else:
        for _ in range(swarm.T):
            swarm.step()
    return _result(problem, swarm)


def _run_compiled(swarm: Swarm, inputs: tuple) -> None:
    """All ``swarm.T`` iterations of :func:`solve` in one compiled loop (:func:`_iterate`).

    ``inputs`` are the lab model kernel's (``problem.compiled_batch_inputs()``, see
    :meth:`starcal.lab.problem.LabProblem.compiled_batch_inputs`).  The random numbers are
    drawn at once, ``(T, M, K)``: the same stream, in the same order, as T draws of ``(M, K)``,
    so the same whales, leader and history for a seed as the step-by-step loop.
    """
    values, free, wc, obs, weights = inputs
    D = swarm.rng.random((swarm.T, swarm.M, swarm._K))
    history = np.empty(swarm.T)
    U = np.array(swarm.U, dtype=float, order="C")
    best_u = np.array(swarm.best_u, dtype=float)
    best = _iterate(U, best_u, float(swarm.best_fitness), D, swarm.b,
                    swarm.coefficients == "vector", swarm.spiral == "shrinking",
                    swarm.random_whale == "per-dimension", swarm.box_lo, swarm.box_hi,
                    swarm._lo, swarm._span, values, free, wc, obs, weights, history)
    swarm.U, swarm.best_u, swarm.best_fitness = U, best_u, float(best)
    swarm.fitness = np.full(swarm.M, np.nan)  # (of positions since moved; not read after)
    swarm.t += swarm.T
    swarm.nfev += swarm.T * swarm.M
    swarm.history.extend(history.tolist())


def solve_plain(problem: LeastSquaresProblem, x0: ArrayLike | None = None, *, rng=None,
                n_whales: int = 30, max_iter: int = 500, b: float = 1.0,
                coefficients: str = "scalar", spiral: str = "uniform",
                random_whale: str = "per-whale", normalize: bool = True,
                include_x0: bool = False) -> SolverResult:
    """:func:`solve` written the plain way: one whale, one coordinate, one model call at a time.

    Same arguments, same random numbers, same result (to round-off); only slower.  Not
    registered as a method: it is the reference the vectorised loop is tested and timed against.
    """
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    init = None if not include_x0 or x0 is None else np.asarray(x0, dtype=float)[None]
    sw = Swarm(problem, rng, n_whales=n_whales, max_iter=max_iter, b=b,
               coefficients=coefficients, spiral=spiral, random_whale=random_whale,
               normalize=normalize, init=init)
    M, P = sw.M, sw.P
    X = [list(map(float, row)) for row in sw.U]
    lo, hi = list(map(float, sw.box_lo)), list(map(float, sw.box_hi))
    best = list(X[0])
    best_fit = math.inf
    vector = sw.coefficients == "vector"
    shrinking = sw.spiral == "shrinking"
    per_dim = sw.random_whale == "per-dimension"
    kc = P if vector else 1
    for _ in range(sw.T):
        for i in range(M):
            r = problem.residuals(sw.to_free(np.array(X[i])))
            fit = float(_sum_squares(r[None])[0])
            sw.nfev += 1
            if fit < best_fit:  # False for NaN
                best_fit, best = fit, list(X[i])
        sw.history.append(best_fit)
        D = sw.draws()
        a, a2 = sw.schedule()
        new = []
        for i in range(M):
            d = [float(v) for v in D[i]]
            row = []
            for j in range(P):
                jc = j if vector else 0
                A = 2.0 * a * d[jc] - a
                C = 2.0 * d[kc + jc]
                if d[2 * kc] < 0.5:
                    if abs(A) >= 1.0:
                        k = int(d[2 * kc + 2 + (j if per_dim else 0)] * M)
                        ref = X[k][j]
                    else:
                        ref = best[j]
                    v = ref - A * abs(C * ref - X[i][j])
                else:
                    u = d[2 * kc + 1]
                    l = (a2 - 1.0) * u + 1.0 if shrinking else 2.0 * u - 1.0
                    v = abs(best[j] - X[i][j]) * (math.exp(sw.b * l) * math.cos(2.0 * math.pi * l)) + best[j]
                row.append(min(max(v, lo[j]), hi[j]))
            new.append(row)
        X = new
        sw.t += 1
    sw.U = np.array(X)
    sw.best_u = np.array(best)
    sw.best_fitness = best_fit
    return _result(problem, sw)


@njit(cache=True)
def _sum_squares(R):
    # Row sums of squares; NaN (an undefined model) counts as +inf so it never leads.  Four
    # rows at a time: each sum still runs along its row from 0 (the same round-off), but four
    # independent additions pipeline where one waits on the last.
    M, n = R.shape
    out = np.empty(M)
    for i in range(0, M - 3, 4):
        s0 = s1 = s2 = s3 = 0.0
        for j in range(n):
            s0 += R[i, j] * R[i, j]
            s1 += R[i + 1, j] * R[i + 1, j]
            s2 += R[i + 2, j] * R[i + 2, j]
            s3 += R[i + 3, j] * R[i + 3, j]
        out[i], out[i + 1], out[i + 2], out[i + 3] = s0, s1, s2, s3
    for i in range(M - M % 4, M):
        s = 0.0
        for j in range(n):
            s += R[i, j] * R[i, j]
        out[i] = s
    for i in range(M):
        if not out[i] == out[i]:
            out[i] = np.inf
    return out


@njit(cache=True)
def _move(U, star, D, a, a2, b, vector, shrinking, per_dim, lo, hi, out):
    # The loop of solve_plain, compiled: the same arithmetic in the same order.
    M, P = U.shape
    kc = P if vector else 1
    for i in range(M):
        explore_spiral = D[i, 2 * kc] >= 0.5
        u = D[i, 2 * kc + 1]
        l = (a2 - 1.0) * u + 1.0 if shrinking else 2.0 * u - 1.0
        spiral = math.exp(b * l) * math.cos(2.0 * math.pi * l)
        for j in range(P):
            jc = j if vector else 0
            if explore_spiral:
                v = abs(star[j] - U[i, j]) * spiral + star[j]
            else:
                A = 2.0 * a * D[i, jc] - a
                C = 2.0 * D[i, kc + jc]
                if abs(A) >= 1.0:
                    k = int(D[i, 2 * kc + 2 + (j if per_dim else 0)] * M)
                    ref = U[k, j]
                else:
                    ref = star[j]
                v = ref - A * abs(C * ref - U[i, j])
            out[i, j] = min(max(v, lo[j]), hi[j])


@njit(cache=True)
def _evaluate_lab(U, lo, span, free, wc, obs, weights, F, R):
    # Swarm.evaluate's sums of squares over the lab kernel: the free vectors lo + U span into
    # the full vectors F (their fixed values already there), the residuals into R.
    M, P = U.shape
    for i in range(M):
        for j in range(P):
            F[i, free[j]] = lo[j] + U[i, j] * span[j]
    lab_residuals_batch(F, wc, obs, weights, R)
    return _sum_squares(R)


@njit(cache=True)
def _iterate(U, best_u, best_fit, D, b, vector, shrinking, per_dim, box_lo, box_hi, lo, span,
             values, free, wc, obs, weights, history):
    # Swarm.step T times over the lab kernel: evaluate (free vectors lo + U span into the
    # full vectors, the batch residuals, their sums of squares, the leader), then move, with
    # the same arithmetic in the same order.  U and best_u are updated in place (U's rows
    # alternate with a second buffer); returns the best sum of squares.
    T, M = D.shape[0], U.shape[0]
    F = np.empty((M, values.size))
    for i in range(M):
        F[i, :] = values
    R = np.empty((M, 2 * wc.shape[1]))
    cur = U.copy()
    new = np.empty_like(U)
    for t in range(T):
        fit = _evaluate_lab(cur, lo, span, free, wc, obs, weights, F, R)
        k = np.argmin(fit)
        if fit[k] < best_fit:
            best_fit = fit[k]
            best_u[:] = cur[k]
        history[t] = best_fit
        frac = t / T
        _move(cur, best_u, D[t], 2.0 - 2.0 * frac, -1.0 - frac, b, vector, shrinking, per_dim,
              box_lo, box_hi, new)
        cur, new = new, cur
    U[:, :] = cur
    return best_fit


@dataclass(frozen=True)
class WOAInfo:
    """WOA's extras.

    Attributes
    ----------
    history : ndarray, shape (T,)
        Best sum of squares after each iteration.
    n_whales : int
    coefficients, spiral, random_whale : str
        The variant used (see :func:`solve`).
    normalize : bool
    """

    history: np.ndarray
    n_whales: int
    coefficients: str
    spiral: str
    random_whale: str
    normalize: bool


def _result(problem: LeastSquaresProblem, swarm: Swarm) -> SolverResult:
    x = swarm.best_x
    r = problem.residuals(x)
    cost = 0.5 * float(r @ r)
    return SolverResult(x, cost, r, None, 5, STATUS[5], False, swarm.t, swarm.nfev + 1, 0,
                        info=WOAInfo(np.array(swarm.history), swarm.M, swarm.coefficients,
                                     swarm.spiral, swarm.random_whale, swarm.normalize))


def _check_choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise InputError(f"WOA option {name} must be one of {', '.join(choices)}; got {value!r}")
