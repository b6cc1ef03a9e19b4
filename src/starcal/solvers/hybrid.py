"""Hybrid WOA-LM: a whale population proposes, Levenberg-Marquardt refines, a test decides.

The paper says WOA and LM are fused "dynamically" without saying how.  The rule here:

1. **Search.**  A fresh WOA population (:class:`~.woa.Swarm`, uniform in the parameter box; no
   initial guess needed) iterates until it *stagnates*: after at least ``min_iter`` iterations,
   the best sum of squares improved by less than ``stall_tol`` (relative) over the last
   ``patience`` iterations, or the round's ``round_iter`` schedule is spent.
2. **Refine.**  LM (:mod:`.lm`, tight tolerances) starts from the best whale.  A probe gets at
   most ``probe_max_iter`` iterations: from a good start LM converges in 10–30; a probe still
   running after that is crawling along a bound and is abandoned (measured: the local traps of
   this problem are such crawls, with a distortion coefficient pinned at its bound while the
   principal point and tilts try to compensate).
3. **Judge.**  A converged LM answer is *accepted* as the global optimum when its residuals look
   like noise and not like a model that is still wrong:

   - with a known noise level ``noise_px`` (in residual units): the residual variance
     ``s² = Σr²/(m − P)`` must satisfy ``s² ≤ σ²·(1 + 5·sqrt(2/(m − P)))``, i.e. within five
     standard deviations of the χ² expectation;
   - otherwise (σ unknown) the **whiteness test**: with ``e_i`` a point's residual vector and
     ``nn(i)`` its nearest neighbour on the detector (within the same image on the night sky,
     whose stars share an attitude),
     ``W = Σ|e_i − e_nn(i)|² / (2 Σ|e_i|²)``.  Independent noise gives ``W ≈ 1`` (spread about
     ``sqrt(2/N)``, ≈0.1 at 197 points); a wrong optimum leaves a smooth systematic residual
     field of size ``s`` that neighbours share, so ``W ≈ σ²/(σ² + s²) ≪ 1``.  Accept when
     ``W ≥ whiteness_min`` (0.5: five spreads below 1, yet a wrong optimum only passes if its
     systematic error is below the noise);
   - an RMS below ``exact_rms`` (noise-free data) is accepted outright;
   - an answer reached in ``confirm_rounds`` (4) different rounds (same cost to 1e-9,
     relative) is accepted as *confirmed* even when it fails the test: that is what real data
     with a model error look like (every start ends there), and the result says so.  Four,
     not two: a wrong local minimum can be a strong attractor (measured: one of 100 random
     sensors has one that catches 20 % of the rounds; two rounds in a row confirmed it once in
     100 runs), and a round that misses is cheap.  An answer with parameters pinned on the
     box's bounds is never confirmed: since LM holds such parameters on the bound (active
     set) it converges there, and a non-white answer on a bound is a trap of the box.
4. **Back to the population.**  A rejected answer sends the search back to the population: LM
   probes the next-best whales that lie outside the rejected starts' neighbourhood (``probes``
   per round), then a new round starts with a fresh population drawn from the same generator.
   Rounds are independent, so the chance that every round misses multiplies.
5. After ``max_rounds`` the best converged answer is returned; ``success`` is True only if it
   was accepted or confirmed, and the message says which.

``info`` is a :class:`HybridInfo`; its ``log`` records every probe (:class:`Probe`): round,
WOA iterations, start fitness, LM status and RMS, the test statistic and the verdict.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError
from .problem import LeastSquaresProblem
from . import lm
from .result import SolverResult
from .woa import Swarm

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Probe:
    """One LM probe of the hybrid.

    Attributes
    ----------
    round, woa_iter : int
        The population round and its WOA iterations before the hand-off.
    start_cost : float
        ``0.5 Σ r²`` at the whale LM started from.
    lm_status, lm_nit, lm_nfev : int
        LM's status code, iterations and residual evaluations.
    rms : float
        RMS of the weighted residuals LM ended at.
    statistic : float
        The acceptance test's statistic (NaN when LM did not converge).
    verdict : str
        ``"accepted: ..."``, ``"confirmed: ..."`` or ``"rejected: ..."`` with the reason.
    """

    round: int
    woa_iter: int
    start_cost: float
    lm_status: int
    lm_nit: int
    lm_nfev: int
    rms: float
    statistic: float
    verdict: str


@dataclass(frozen=True)
class HybridInfo:
    """The hybrid's extras: every probe, the verdict and the budget spent.

    Attributes
    ----------
    log : tuple of Probe
    verdict : str
        ``"accepted"``, ``"confirmed"`` or ``"unverified"``.
    rounds, woa_iterations, lm_probes, woa_nfev : int
    """

    log: tuple[Probe, ...]
    verdict: str
    rounds: int
    woa_iterations: int
    lm_probes: int
    woa_nfev: int


class Judge:
    """The acceptance test of step 3, bound to one problem (neighbours computed once).

    Parameters
    ----------
    problem : LeastSquaresProblem
        Its ``positions`` and ``groups`` give each point's nearest neighbour on the detector
        within its group (:func:`nearest_neighbours`); points alone in their group are left
        out of the test.
    noise_px : float, optional
        Known residual noise σ (residual units: px for unit weights).
    whiteness_min, exact_rms : float
        Thresholds of the module docstring.
    """

    def __init__(self, problem: LeastSquaresProblem, *, noise_px: float | None = None,
                 whiteness_min: float = 0.5, exact_rms: float = 1e-6):
        self.m = int(problem.n_residuals)
        self.n = self.m // 2
        self.dof = self.m - int(problem.n_free)
        self.noise = noise_px
        self.whiteness_min = whiteness_min
        self.exact_rms = exact_rms
        self._nn = nearest_neighbours(problem.positions, problem.groups)

    def whiteness(self, r: ArrayLike) -> float:
        """``W`` of residuals ``r`` (m,), component-major: ≈1 for noise, ≪1 for systematic."""
        r = np.asarray(r, dtype=float)
        return whiteness(np.stack([r[: self.n], r[self.n: 2 * self.n]], axis=1), self._nn)

    def __call__(self, res: SolverResult) -> tuple[bool, float, str]:
        """(accepted, statistic, reason) for a converged LM answer."""
        ssq = 2.0 * res.cost
        rms = math.sqrt(ssq / self.n)
        if rms <= self.exact_rms:
            return True, rms, f"RMS {rms:.2g} below {self.exact_rms:g}: an exact fit"
        if self.noise is not None:
            s2 = ssq / self.dof
            bound = self.noise ** 2 * (1.0 + 5.0 * math.sqrt(2.0 / self.dof))
            ok = s2 <= bound
            return ok, math.sqrt(s2), (f"implied noise {math.sqrt(s2):.4g} "
                                       f"{'<=' if ok else '>'} {math.sqrt(bound):.4g} "
                                       f"(known σ {self.noise:g}, χ² 5-sigma bound)")
        w = self.whiteness(res.fun)
        ok = w >= self.whiteness_min
        return ok, w, (f"whiteness {w:.3f} {'>=' if ok else '<'} {self.whiteness_min:g} "
                       f"({'residuals look like noise' if ok else 'systematic residuals'})")


def solve(problem: LeastSquaresProblem, x0: ArrayLike | None = None, *, rng=None,
          n_whales: int = 30, round_iter: int = 100, min_iter: int = 10, patience: int = 10,
          stall_tol: float = 0.01, probes: int = 3, max_rounds: int = 8,
          probe_max_iter: int = 50, min_separation: float = 0.1, confirm_rounds: int = 4,
          noise_px: float | None = None, whiteness_min: float = 0.5, exact_rms: float = 1e-6,
          include_x0: bool = False, lm_options: dict | None = None,
          woa_options: dict | None = None) -> SolverResult:
    """Hybrid WOA-LM (module docstring): global search, LM refinement, judged hand-off.

    Parameters
    ----------
    problem : LeastSquaresProblem
    x0 : array_like, shape (P,), optional
        Ignored unless ``include_x0`` (the hybrid needs no initial guess).
    rng : numpy.random.Generator or int or None
    n_whales : int
        Population size.
    round_iter : int
        Length of one round's WOA schedule (``a`` falls from 2 to 0 over it).
    min_iter, patience, stall_tol
        Stagnation rule of step 1.
    probes : int
        LM probes per round (best whale first, then the next-best distinct ones).
    max_rounds : int
        Fresh populations at most.
    probe_max_iter : int
        LM iterations allowed per probe.
    confirm_rounds : int
        Rounds that must reach the same answer before one that fails the test is confirmed.
    min_separation : float
        A whale is a new start if it differs from every earlier start of the round by more
        than this in some coordinate, as a fraction of the box.
    noise_px : float, optional
        Known noise σ in residual units; switches the test to the χ² bound.
    whiteness_min, exact_rms : float
        Thresholds of the acceptance test.
    include_x0 : bool
        Put ``x0`` among the first round's whales.
    lm_options, woa_options : dict, optional
        Passed to :func:`.lm.solve` and :class:`.woa.Swarm` (``b``, ``coefficients``, ...).

    Returns
    -------
    SolverResult
        ``info``: a :class:`HybridInfo`.
    """
    if min(probes, max_rounds, probe_max_iter, confirm_rounds) < 1:
        raise InputError("woa-lm options probes, max_rounds, probe_max_iter and confirm_rounds "
                         "must be >= 1")
    if noise_px is not None and not (math.isfinite(noise_px) and noise_px > 0):
        raise InputError(f"woa-lm option noise_px must be a positive number, got {noise_px!r}")
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    lm_opts = dict(lm_options or {})
    lm_opts["max_iter"] = min(int(lm_opts.get("max_iter", probe_max_iter)), probe_max_iter)
    judge = Judge(problem, noise_px=noise_px, whiteness_min=whiteness_min, exact_rms=exact_rms)
    log: list[Probe] = []
    found: list[tuple[SolverResult, int, str]] = []  # converged answers, round, verdict
    nfev = njev = nit = woa_iter = woa_nfev = 0
    chosen: tuple[SolverResult, str, str] | None = None
    init = np.asarray(x0, dtype=float)[None] if include_x0 and x0 is not None else None
    for rnd in range(max_rounds):
        swarm = Swarm(problem, rng, n_whales=n_whales, max_iter=round_iter,
                      init=init if rnd == 0 else None, **dict(woa_options or {}))
        _search(swarm, min_iter, patience, stall_tol)
        woa_iter += swarm.t
        woa_nfev += swarm.nfev
        starts: list[Array] = []
        for X_u in _distinct_starts(swarm, probes, min_separation):
            starts.append(X_u)
            x_start = np.clip(swarm.to_free(X_u), problem.lower, problem.upper)
            res = lm.solve(problem, x_start, **lm_opts)
            nfev += res.nfev
            njev += res.njev
            nit += res.nit
            rms = math.sqrt(2.0 * res.cost / judge.n) if math.isfinite(res.cost) else math.inf
            base = {"round": rnd, "woa_iter": swarm.t, "start_cost": 0.5 * _ssq(problem, x_start),
                    "lm_status": res.status, "lm_nit": res.nit, "lm_nfev": res.nfev, "rms": rms}
            nfev += 1

            if not res.success:
                log.append(Probe(**base, statistic=math.nan,
                                 verdict=f"rejected: LM did not converge ({res.message})"))
                continue
            ok, stat, why = judge(res)
            if ok:
                log.append(Probe(**base, statistic=stat, verdict="accepted: " + why))
                chosen = (res, "accepted", why)
                break
            found.append((res, rnd, why))
            # A non-white answer pinned on a bound of the box is a trap of the box, not a model
            # error (LM's active set lets it converge there): it never counts as confirmed.
            pinned = bool(res.info.active)
            same = [] if pinned else sorted(
                {f[1] for f in found if not f[0].info.active
                 and abs(f[0].cost - res.cost) <= 1e-9 * max(res.cost, 1e-300)})
            if pinned:
                why += "; parameters pinned on the box's bounds"
            if len(same) >= confirm_rounds:
                log.append(Probe(**base, statistic=stat, verdict=(
                    f"confirmed: reached in rounds {', '.join(map(str, same))}; " + why)))
                chosen = (res, "confirmed", why)
                break
            log.append(Probe(**base, statistic=stat, verdict="rejected: " + why))
        if chosen is not None:
            break
    if chosen is not None:
        res, verdict, why = chosen
        msg = (f"{res.message}; global optimum {verdict} ({why})" if verdict == "accepted" else
               f"{res.message}; optimum confirmed from {confirm_rounds} independent rounds, but {why}: "
               "the model may not describe the data")
        success = True
    elif found:
        res, _, why = min(found, key=lambda f: f[0].cost)
        verdict, success = "unverified", False
        msg = (f"best of {len(found)} converged LM answers after {max_rounds} rounds, none "
               f"verified as the global optimum ({why})")
    else:
        verdict, success = "unverified", False
        x = swarm.best_x
        r = problem.residuals(x)
        nfev += 1
        res = SolverResult(x, 0.5 * float(r @ r), r, None, -1, "", False)
        msg = (f"no LM probe converged in {max_rounds} rounds; returning the best whale, "
               "which is not an optimum")
    info = HybridInfo(tuple(log), verdict, rnd + 1, woa_iter, len(log), woa_nfev)
    # An unverified answer is not LM's "converged", whatever the probe said: status 6.
    status = res.status if success else 6
    return SolverResult(res.x, res.cost, res.fun, res.jac, status, msg, success,
                        nit + woa_iter, nfev + woa_nfev, njev, info)


def _search(swarm: Swarm, min_iter: int, patience: int, stall_tol: float) -> None:
    """Iterate the swarm until it stagnates (step 1) or its schedule ends."""
    h = swarm.history
    while swarm.t < swarm.T:
        swarm.step()
        t = swarm.t
        if t >= max(min_iter, patience + 1) and math.isfinite(h[-1]):
            old = h[-1 - patience]
            if old - h[-1] <= stall_tol * old:
                break
    swarm.evaluate()  # the last move's positions, so the leader and fitness are current


def _distinct_starts(swarm: Swarm, k: int, sep: float):
    """The best whale, then the next-best ones away from earlier starts (unit-box max-norm)."""
    order = np.argsort(swarm.fitness)
    span = swarm.box_hi - swarm.box_lo
    picked: list[Array] = [swarm.best_u]
    yield swarm.best_u
    for i in order:
        if len(picked) >= k or not np.isfinite(swarm.fitness[i]):
            return
        u = swarm.U[i]
        if all(np.max(np.abs(u - q) / span) > sep for q in picked):
            picked.append(u)
            yield u


def _ssq(problem: LeastSquaresProblem, x: Array) -> float:
    r = problem.residuals(x)
    return float(r @ r)


def whiteness(E: ArrayLike, nn: NDArray[np.int64]) -> float:
    """``W = Σ|e_i − e_nn(i)|² / (2 Σ|e_i|²)`` over the points that have a neighbour.

    Parameters
    ----------
    E : array_like, shape (N, 2)
        Residual vectors.
    nn : ndarray of int, shape (N,)
        Each point's neighbour, −1 for none (:func:`nearest_neighbours`).
    """
    E = np.asarray(E, dtype=float)
    has = nn >= 0
    den = 2.0 * float(np.sum(E[has] ** 2))
    if den == 0.0:
        return 1.0
    D = E[has] - E[nn[has]]
    return float(np.sum(D * D)) / den


def nearest_neighbours(positions: ArrayLike, groups: ArrayLike | None = None) -> NDArray[np.int64]:
    """Each point's nearest neighbour on the detector within its group; −1 where it has none.

    Parameters
    ----------
    positions : array_like, shape (N, 2)
        Detector positions, px.
    groups : array_like of int, shape (N,), optional
        Points that share a systematic error beyond their position (the stars of one image);
        neighbours are taken within a group only.
    """
    xy = np.asarray(positions, dtype=float)
    n = len(xy)
    if n < 2:
        return np.full(n, -1, dtype=np.int64)
    g = np.zeros(n) if groups is None else np.asarray(groups, dtype=float)
    if n <= BRUTE_FORCE_MAX:
        # A lab's few hundred points: every pair, compiled, in a tenth of building a tree.
        nn = np.empty(n, dtype=np.int64)
        _nearest_brute(np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1]), g, nn)
        return nn
    from scipy.spatial import cKDTree

    # One tree over (x, y, group × a distance no detector reaches): neighbours never cross
    # groups unless a point is alone in its group, which the check below catches.
    span = float(np.ptp(xy, axis=0).max()) + 1.0
    pts = np.column_stack([xy, g * 1e3 * span])
    nn = cKDTree(pts).query(pts, k=2)[1][:, 1].astype(np.int64)
    nn[g[nn] != g] = -1
    return nn


#: Up to this many points :func:`nearest_neighbours` compares every pair (N² / 2 distances:
#: 2 ms at 2,000, where the k-d tree takes about as long); beyond it, a k-d tree.
BRUTE_FORCE_MAX = 2000


@njit(cache=True)
def _nearest_brute(x, y, g, out):
    """Each point's nearest other point of its group (−1 for none) by comparing every pair.

    The squared distance ``dx² + dy²`` is the k-d tree's (whose group coordinate adds an exact
    0 within a group); of equally near neighbours the first in order is taken.
    """
    n = x.shape[0]
    best = np.full(n, np.inf)
    out[:] = -1
    for i in range(n):
        xi, yi, gi = x[i], y[i], g[i]
        for j in range(i + 1, n):
            if g[j] != gi:
                continue
            dx = xi - x[j]
            dy = yi - y[j]
            d = dx * dx + dy * dy
            if d < best[i]:
                best[i] = d
                out[i] = j
            if d < best[j]:
                best[j] = d
                out[j] = i
