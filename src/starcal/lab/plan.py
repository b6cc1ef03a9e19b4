"""Planning a turntable session: where to aim the star so that the calibration is worth most.

The prediction (MODEL.md §5): at nominal parameters θ0 the positions' Jacobian ``J`` (2N x P,
P free parameters, the installation angles among them) gives the Cramér-Rao covariance
``σ² (JᵀJ)⁻¹``; its intrinsic block (marginal over the installation) and the rotation-free
direction derivatives ``G'`` of the pointing map's grid (:mod:`starcal.core.pointing`) give
the predicted relative pointing uncertainty ``σ_rel,i = σ sqrt(tr(G'_i cov G'_iᵀ))`` at each
node ``i`` of the map's grid (17 nodes along the longer side).  A design is judged by their
mean (and shown with their worst).

Designs:

- ``even``: :func:`starcal.lab.simulate.grid_targets`, the simulator's even grid (with the
  same margin its angles are the simulator's exactly, where θ0 is the simulator's truth);
- ``optimal``: an exchange algorithm (Fedorov's, with exact scores) over candidate target
  pixels (a 41 x 41 grid within the margin, plus the even grid's): starting from the even
  design, each position in turn is removed and the candidate (not already in the design: the
  calibration refuses repeated positions) that lowers the criterion most is put in its place;
  passes repeat until one gains less than :data:`PASS_TOLERANCE`.  Removing and adding a
  position is a rank-2 down- and update of the covariance (Woodbury), so every candidate is
  scored exactly for all of them at once; the exchange scores on a coarser grid
  (:data:`SEARCH_NODES` nodes along the longer side), the result is reported on the map's.
  Starting at the even design and only ever lowering the criterion, the optimal design is
  never predicted worse than the even one.

Every target is turned into turntable angles through the nominal model
(:func:`starcal.lab.simulate.angles_for_pixels`): where the installation differs from the
nominal values by δφ the stars land ``f δφ / D`` px from their targets (6.4 px per mrad on
the paper's sensor), which the margin must absorb; a prior calibration is the best nominal.

Every registered camera model plans alike: the lab's Brown model in mm, or another model's
:meth:`~starcal.model.parameters.Parameters.for_lab_camera` parameters (pixel units and the
angles).  The Jacobian is that model's lab problem's
(:func:`~starcal.lab.camera_problem.lab_problem`), the pointing operators go through its
record (:func:`starcal.core.pointing.operators`) and the angles through its own unprojection.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from ..core import pointing as pt
from ..errors import InputError
from ..model.parameters import Parameters
from ..model.sensor import Sensor
from .camera_problem import lab_problem
from .data import LabData
from .simulate import angles_for_pixels, grid_targets

Array = NDArray[np.float64]

#: Designs of :func:`plan_positions`.
DESIGNS = ("even", "optimal")
#: Fraction of each side of the detector kept clear of targets (the simulator's).
DEFAULT_MARGIN = 0.02
#: Candidate target pixels of the optimal design: a grid of this many along (x, y).
CANDIDATES = (41, 41)
#: Nodes along the detector's longer side of the grid the exchange scores on (the result is
#: then evaluated on the map's 17-node grid).
SEARCH_NODES = 9
#: Most positions the optimal design takes: its time grows with N × candidates (about 0.5 s
#: per 100 positions and pass on a 2-core machine), and beyond a few hundred positions the
#: even grid's uncertainty is already small.
OPTIMAL_MAX_POINTS = 400
#: Exchange passes at most, and the relative gain of a pass below which the search stops.
MAX_PASSES = 4
PASS_TOLERANCE = 1e-3
#: A design whose Jacobian (unit-norm columns) has a singular value below this fraction of its
#: largest does not determine the parameters: its prediction is infinite.  Designs that do have
#: 1e-4 or more; one that does not (an even grid whose few distinct radii cannot separate the
#: radial terms) has rounding, 1e-15, where an inverse gives finite nonsense.
RANK_RTOL = 1e-8
#: The exchange's ridge (on unit-norm columns) where its start does not determine the
#: parameters: the undetermined combinations then cost ~1/RIDGE, and the exchange removes them.
RIDGE = 1e-6


def position_jacobian(parameters: Parameters, theta1: ArrayLike, theta2: ArrayLike,
                      sensor: Sensor | None = None) -> Array:
    """d(pixel)/d(free parameters) of turntable positions at ``parameters``.

    Parameters
    ----------
    parameters : Parameters
        Nominal values and the free flags: the lab's Brown model in mm, or any camera model's
        :meth:`~starcal.model.parameters.Parameters.for_lab_camera` (pixel units); the lab
        problem is that of the calibration (:func:`~starcal.lab.camera_problem.lab_problem`).
    theta1, theta2 : array_like, shape (N,)
        Turntable angles, rad.
    sensor : Sensor, optional

    Returns
    -------
    ndarray, shape (N, 2, P)
        Rows (x, y) of each position, px per unit of each parameter; columns in
        ``parameters.free_names`` order.
    """
    t1 = np.asarray(theta1, dtype=float)
    zeros = np.zeros_like(t1)
    prob = lab_problem(LabData(t1, np.asarray(theta2, dtype=float), zeros, zeros), parameters,
                       sensor=sensor)
    _, J = prob.predict_with_jacobian(parameters.values)  # (2, P, N)
    return np.transpose(J, (2, 0, 1))


def relative_operator(parameters: Parameters, resolution: tuple[int, int],
                      n_long: int = pt.GRID_NODES) -> Array:
    """Rotation-free direction derivatives on the map's grid, by every free parameter.

    Parameters
    ----------
    parameters : Parameters
        Of any camera model (the pointing operators take it through its own record, as the
        calibration's pointing map does).
    resolution : (int, int)
        Detector (width, height), px.
    n_long : int
        Grid nodes along the longer side (:func:`starcal.core.pointing.map_grid`).

    Returns
    -------
    ndarray, shape (M, 3, P)
        ``G'_i`` (rad per unit), zero in the columns of free parameters that are not
        intrinsics (the installation: marginalised, not held).

    Raises
    ------
    InputError
        The nominal distortion cannot be inverted at every node of the grid.
    """
    xs, ys = pt.map_grid(resolution, n_long)
    X, Y = (g.ravel() for g in np.meshgrid(xs, ys))
    free = parameters.free_names
    idx, intr = pt.intrinsic_columns(free)
    try:
        _, Gr, ok = pt.operators(X, Y, parameters, intr, resolution)
    except ValueError:  # an alignment point without a direction
        ok = np.zeros(1, dtype=bool)
    if not ok.all():
        raise InputError("the nominal distortion cannot be inverted over the detector")
    out = np.zeros(Gr.shape[:2] + (len(free),))
    out[..., idx] = Gr
    return out


def _scales(J: Array) -> Array:
    # Unit-norm columns: parameters span 1e-7 (q2, mm⁻⁴) to 1e3 (u0, px).
    n = np.sqrt(np.einsum("ij,ij->j", J, J))
    return 1.0 / np.where(n > 0, n, 1.0)


def _determined(Js: Array) -> bool:
    """Whether a Jacobian ``Js`` (2N, P) of unit-norm columns determines all P parameters."""
    if Js.shape[0] < Js.shape[1]:
        return False
    sv = np.linalg.svd(Js, compute_uv=False)
    return bool(sv.size == 0 or sv[-1] > RANK_RTOL * sv[0])


def predicted_relative(J: ArrayLike, Grel: ArrayLike, sigma_px: float) -> Array:
    """The predicted relative 1σ (arcsec) on a grid of a design.

    Parameters
    ----------
    J : array_like, shape (N, 2, P)
        The design's :func:`position_jacobian`.
    Grel : array_like, shape (M, 3, P)
        :func:`relative_operator`.
    sigma_px : float
        Centroid noise per axis, px.

    Returns
    -------
    ndarray, shape (M,)
        ``inf`` where the design does not determine the parameters.
    """
    J = np.asarray(J, dtype=float).reshape(-1, np.shape(J)[-1])
    s = _scales(J)
    Js = J * s
    if not _determined(Js):
        return np.full(np.shape(Grel)[0], np.inf)
    try:
        C = np.linalg.inv(Js.T @ Js)
    except np.linalg.LinAlgError:
        return np.full(np.shape(Grel)[0], np.inf)
    return sigma_px * pt.angle_sigma(np.asarray(Grel) * s, C) * pt.ARCSEC_PER_RAD


class _Scorer:
    """Exact scores of adding each of K candidates to a design (Woodbury), all at once.

    Adding candidate k (rows ``J_k``, 2 x P) to a design of covariance ``C`` lowers the
    variance at grid point i by ``tr(S_k⁻¹ J_k Q_i J_kᵀ)``, ``Q_i = B_iᵀ B_i``, ``B_i = G_i C``,
    ``S_k = I + J_k C J_kᵀ``.  Every such form ``uᵀ X v`` of a symmetric X is the dot product
    of X's upper triangle with a fixed vector of u and v, so the candidates' three vectors
    (rows 0·0, 0·1, 1·1 of ``J_k``) are formed once, and each call is a few matrix-vector
    products and one (K, P(P+1)/2) x (P(P+1)/2, M) product.
    """

    def __init__(self, Jc: Array) -> None:
        P = Jc.shape[-1]
        self.iu, self.ju = np.triu_indices(P)
        h = np.where(self.iu == self.ju, 0.5, 1.0)

        def form(u, v):  # uᵀ X v = form(u, v) · X[iu, ju] for symmetric X
            return (u[:, self.iu] * v[:, self.ju] + u[:, self.ju] * v[:, self.iu]) * h

        J0, J1 = Jc[:, 0], Jc[:, 1]
        self.E = np.ascontiguousarray(np.stack([form(J0, J0), form(J0, J1), form(J1, J1)]))
        # (3, K, P(P+1)/2)

    def __call__(self, B: Array, var: Array, C: Array) -> Array:
        """Mean σ over the grid (unit noise) after adding each candidate, shape (K,)."""
        Q = np.einsum("mip,miq->mpq", B, B)[:, self.iu, self.ju]
        out = np.empty(self.E.shape[1])
        _mean_sigma_after_adding(self.E, np.ascontiguousarray(C[self.iu, self.ju]),
                                 np.ascontiguousarray(Q), var, out)
        return out


# One pass over the candidates per call, compiled: NumPy's version is as fast on an idle
# machine, but its (K, M) product runs on OpenBLAS's threads, which a busy 2-core machine
# slows 10-fold.  fastmath lets the dot products vectorise; the scores only rank candidates,
# the criterion of the chosen design is computed afresh (exchange's crit).
@njit(cache=True, fastmath=True)
def _mean_sigma_after_adding(E, c, Q, var, out):
    K, L = E.shape[1], E.shape[2]
    M = Q.shape[0]
    a = np.empty(L)
    for k in range(K):
        s00 = 1.0
        s01 = 0.0
        s11 = 1.0
        for q in range(L):
            s00 += E[0, k, q] * c[q]
            s01 += E[1, k, q] * c[q]
            s11 += E[2, k, q] * c[q]
        det = s00 * s11 - s01 * s01
        for q in range(L):  # S⁻¹ applied: the form whose dot with Q_i is the variance removed
            a[q] = (s11 * E[0, k, q] - 2.0 * s01 * E[1, k, q] + s00 * E[2, k, q]) / det
        acc = 0.0
        for m in range(M):
            r = var[m]
            for q in range(L):
                r -= a[q] * Q[m, q]
            if r > 0.0:
                acc += math.sqrt(r)
        out[k] = acc / M


def _scores(B: Array, var: Array, Jc: Array, C: Array) -> Array:
    """:class:`_Scorer` of candidates ``Jc`` (K, 2, P) once: the mean σ after adding each."""
    return _Scorer(Jc)(B, var, C)


def exchange(Jc: ArrayLike, Grel: ArrayLike, start: ArrayLike, *, max_passes: int = MAX_PASSES,
             tol: float = PASS_TOLERANCE) -> tuple[NDArray[np.int64], list[float]]:
    """Exchange optimisation of a design over candidates for the mean relative σ.

    Parameters
    ----------
    Jc : array_like, shape (K, 2, P)
        The candidates' :func:`position_jacobian`.
    Grel : array_like, shape (M, 3, P)
        :func:`relative_operator` of the grid to score on.
    start : array_like of int, shape (N,)
        Distinct candidate indices of the starting design (where it does not determine the
        parameters, the covariance takes the ridge :data:`RIDGE` until the design does).
    max_passes : int
        Passes over the design's positions.
    tol : float
        A pass that lowers the criterion by less than this fraction ends the search.

    Returns
    -------
    design : ndarray of int, shape (N,)
        Candidate indices (distinct).
    history : list of float
        Mean σ (unit noise, rad) of the start and after each pass.
    """
    Jc = np.asarray(Jc, dtype=float)
    s = _scales(Jc.reshape(-1, Jc.shape[-1]))
    Jc = Jc * s
    Gs = np.asarray(Grel, dtype=float) * s
    design = np.array(start, dtype=np.int64)
    if len(np.unique(design)) != len(design):
        raise ValueError("the starting design repeats a candidate")
    eye = np.eye(2)

    def cov(d):
        Jd = Jc[d].reshape(-1, Jc.shape[-1])
        A = Jd.T @ Jd
        if not _determined(Jd):  # a start that cannot be inverted: the ridge, until it can
            A = A + RIDGE * np.eye(len(A))
        return np.linalg.inv(A)

    def crit(C):
        return float(pt.angle_sigma(Gs, C).mean())

    scorer = _Scorer(Jc)
    C = cov(design)
    history = [crit(C)]
    in_design = np.zeros(len(Jc), dtype=bool)
    in_design[design] = True
    for _ in range(max_passes):
        current = history[-1]
        for pos in range(len(design)):
            j = design[pos]
            Jj = Jc[j]
            D = eye - Jj @ C @ Jj.T
            if np.linalg.det(D) < 1e-9:  # this position holds the design together: keep it
                continue
            Cm = C + C @ Jj.T @ np.linalg.solve(D, Jj @ C)  # downdate: without position j
            B = Gs @ Cm
            var = np.einsum("mip,mip->m", B, Gs)
            score = scorer(B, var, Cm)
            score[in_design] = np.inf  # the calibration refuses a repeated position
            score[j] = current
            b = int(np.argmin(score))
            if b != j and score[b] < current * (1.0 - 1e-12):
                best = b
                Jb = Jc[best]
                C = Cm - Cm @ Jb.T @ np.linalg.solve(eye + Jb @ Cm @ Jb.T, Jb @ Cm)
                in_design[j], in_design[best] = False, True
                design[pos] = best
                current = float(score[b])
        C = cov(design)  # afresh: no drift from the rank-2 updates
        history.append(crit(C))
        if history[-1] > history[-2] * (1.0 - tol):
            break
    return design, history


@dataclass(frozen=True)
class Plan:
    """Planned turntable positions and their predicted relative pointing uncertainty.

    Attributes
    ----------
    design : str
        ``"even"`` or ``"optimal"``.
    theta1, theta2 : ndarray, shape (N,)
        Turntable angles, rad.
    targets : ndarray, shape (N, 2)
        Where the star lands at the nominal values, px.
    x_px, y_px : ndarray, shapes (nx,), (ny,)
        The map's grid.
    relative_arcsec : ndarray, shape (ny, nx)
        Predicted relative 1σ at ``sigma_px`` (rows follow ``y_px``).
    sigma_px : float
        The centroid noise of the prediction, px per axis.
    time_s : float
        Time the design took.
    history_arcsec : list of float
        The exchange's criterion (on its search grid) at the start and after each pass.
    """

    design: str
    theta1: Array
    theta2: Array
    targets: Array
    x_px: Array
    y_px: Array
    relative_arcsec: Array
    sigma_px: float
    time_s: float
    history_arcsec: list[float] = field(default_factory=list)

    @property
    def n_points(self) -> int:
        return len(self.theta1)

    @property
    def mean_arcsec(self) -> float:
        """Mean of the predicted relative map over the grid, arcsec."""
        return float(np.mean(self.relative_arcsec))

    @property
    def worst_arcsec(self) -> float:
        """Largest value of the predicted relative map over the grid, arcsec."""
        return float(np.max(self.relative_arcsec))


class Planner:
    """Designs for one sensor at one set of nominal values (what every design shares).

    Parameters
    ----------
    parameters : Parameters
        Nominal values (where the stars are aimed and the Jacobian taken) and the free
        parameters: Brown's in mm, or any camera model's lab parameters
        (:meth:`~starcal.model.parameters.Parameters.for_lab_camera`, pixel units).
    sensor : Sensor
    sigma_px : float
        Centroid noise per axis of the prediction, px.
    margin : float
        Fraction of each side of the detector kept clear of targets.
    candidates : (int, int)
        The optimal design's candidate grid (nx, ny).

    Raises
    ------
    InputError
        A margin outside [0, 0.4); nominal values that cannot aim at the detector.
    """

    def __init__(self, parameters: Parameters, sensor: Sensor, *, sigma_px: float = 0.04,
                 margin: float = DEFAULT_MARGIN, candidates: tuple[int, int] = CANDIDATES):
        if not (math.isfinite(margin) and 0.0 <= margin < 0.4):
            raise InputError(f"--margin {margin!r}: expected a fraction of the detector's side "
                             "from 0 to 0.4")
        if not (math.isfinite(sigma_px) and sigma_px > 0):
            raise InputError(f"--noise {sigma_px!r}: expected a centroid σ > 0 px")
        self.parameters = parameters
        self.sensor = sensor
        # The units of the lab problem's parameters (f in mm for Brown, in px for the others).
        self.units = dict(lab_problem(LabData(np.zeros(1), np.zeros(1), np.zeros(1),
                                              np.zeros(1)), parameters, sensor=sensor).units)
        self.sigma_px = float(sigma_px)
        self.margin = float(margin)
        self.candidate_shape = candidates
        res = sensor.resolution_px
        self.xs, self.ys = pt.map_grid(res)
        self.G_map = relative_operator(parameters, res)
        self.G_search = relative_operator(parameters, res, SEARCH_NODES)
        w, h = res
        X, Y = np.meshgrid(np.linspace(-0.5 + margin * w, w - 0.5 - margin * w, candidates[0]),
                           np.linspace(-0.5 + margin * h, h - 0.5 - margin * h, candidates[1]))
        self.grid_xy = np.column_stack([X.ravel(), Y.ravel()])
        self.grid_t1, self.grid_t2, self.grid_J = self._jacobian(self.grid_xy)

    def _jacobian(self, xy: Array) -> tuple[Array, Array, Array]:
        t1, t2 = angles_for_pixels(self.parameters, xy)
        return t1, t2, position_jacobian(self.parameters, t1, t2, self.sensor)

    def _plan(self, design: str, xy: Array, t1: Array, t2: Array, t0: float,
              history: list[float]) -> Plan:
        J = position_jacobian(self.parameters, t1, t2, self.sensor)
        rel = predicted_relative(J, self.G_map, self.sigma_px).reshape(len(self.ys),
                                                                        len(self.xs))
        scale = self.sigma_px * pt.ARCSEC_PER_RAD
        return Plan(design, t1, t2, xy, self.xs, self.ys, rel, self.sigma_px,
                    time.perf_counter() - t0, [h * scale for h in history])

    @property
    def px_per_rad(self) -> float:
        """How far an installation error moves the stars near the axis, px per rad: the
        focal length in px (``f / D`` for a focal length in mm)."""
        f = self.parameters["f"]
        return f / min(self.sensor.pixel_size_mm) if self.units["f"] == "mm" else f

    def minimum_points(self) -> int:
        """The fewest positions with more equations (2N) than free parameters."""
        return self.parameters.n_free // 2 + 1

    def even(self, n_points: int) -> Plan:
        """The even grid of ``n_points`` positions (the simulator's)."""
        t0 = time.perf_counter()
        xy = grid_targets(self.sensor, n_points, self.margin)
        t1, t2 = angles_for_pixels(self.parameters, xy)
        return self._plan("even", xy, t1, t2, t0, [])

    def optimal(self, n_points: int, *, max_passes: int = MAX_PASSES) -> Plan:
        """The exchange design of ``n_points`` positions, started at the even grid."""
        if n_points > OPTIMAL_MAX_POINTS:
            raise InputError(f"--points {n_points}: the optimal design takes at most "
                             f"{OPTIMAL_MAX_POINTS} positions (its time grows with their "
                             "number); use --design even for more")
        t0 = time.perf_counter()
        even = grid_targets(self.sensor, n_points, self.margin)
        et1, et2, eJ = self._jacobian(even)
        # The candidates: the even targets (the start) and the grid, without repeats.
        d = np.abs(self.grid_xy[None, :, :] - even[:, None, :]).max(axis=2)
        grid = ~np.any(d < 1e-6, axis=0)
        xy = np.concatenate([even, self.grid_xy[grid]])
        t1 = np.concatenate([et1, self.grid_t1[grid]])
        t2 = np.concatenate([et2, self.grid_t2[grid]])
        Jc = np.concatenate([eJ, self.grid_J[grid]])
        if n_points > len(xy):
            raise InputError(f"--points {n_points}: the optimal design chooses among "
                             f"{len(xy)} candidate positions; ask for at most that many")
        idx, history = exchange(Jc, self.G_search, np.arange(len(even)),
                                max_passes=max_passes)
        idx = np.sort(idx)
        return self._plan("optimal", xy[idx], t1[idx], t2[idx], t0, history)

    def smallest_matching(self, target_mean: float, n_max: int) -> tuple[int, Plan]:
        """The fewest positions whose optimal design is predicted no worse than
        ``target_mean`` (arcsec, the mean of the relative map), searched up to ``n_max``.

        The search assumes that the optimal mean falls with N (it does, up to the exchange's
        local optima): a first probe where σ ∝ 1/sqrt(N) puts it, steps that double away from
        it until the answer is bracketed, then bisection.

        Returns
        -------
        n : int
        plan : Plan
            Its optimal design (that of ``n_max`` where even that does not match).
        """
        top = self.optimal(n_max)
        if top.mean_arcsec > target_mean:
            return n_max, top
        lo, hi, best = self.minimum_points() - 1, n_max, top  # lo fails (by assumption), hi not

        def probe(k: int) -> bool:
            nonlocal lo, hi, best
            p = self.optimal(k)
            if p.mean_arcsec <= target_mean:
                hi, best = k, p
                return True
            lo = k
            return False

        k = min(max(math.ceil(n_max * (top.mean_arcsec / target_mean) ** 2), lo + 1), hi - 1)
        step = max(1, round(0.03 * k))
        if k > lo and probe(k):
            while hi - step > lo and probe(hi - step):
                step *= 2
        else:
            while lo + step < hi and not probe(lo + step):
                step *= 2
        while hi - lo > 1:
            probe((lo + hi) // 2)
        return hi, best


__all__ = ["CANDIDATES", "DEFAULT_MARGIN", "DESIGNS", "MAX_PASSES", "OPTIMAL_MAX_POINTS",
           "PASS_TOLERANCE", "Plan", "RANK_RTOL", "RIDGE",
           "Planner", "SEARCH_NODES", "exchange", "position_jacobian",
           "predicted_relative", "relative_operator"]
