"""Fleet-scale sky fits on Dask: the joint fit of :class:`~starcal.sky.problem.SkyProblem`
(shared intrinsics, one attitude per image) as a map-reduce over Parquet partitions.

The sky fit's Levenberg-Marquardt step is solved by the Schur complement
(:mod:`starcal.solvers.schur`): each image's blocks ``B_k``, ``D_k``, ``g_k`` reduce into a
p × p system.  Here every partition (a row group of the Parquet matches,
:func:`starcal.io.matches_parquet.partitions`; whole images each) is one Dask task per step:

- *on the workers*, per partition: read the rows from Parquet (kept decoded, as the
  partition's problem, where the worker's cache budget holds it, else read again at every
  evaluation: memory is bounded by the budget and a partition, not by the data set;
  :mod:`starcal.workflows.partition_cache`), the residuals and Jacobian blocks of
  :class:`SkyProblem`, the blocks' sums (:func:`~starcal.solvers.schur._accumulate`), the
  partition's part of the reduced system (:func:`~starcal.solvers.schur.schur_reduce`), the
  back-substituted attitude steps (:func:`~starcal.solvers.schur.schur_back`) and, at the
  end, the R factor of the partition's projected shared Jacobian
  (:func:`~starcal.solvers.schur.projected_jacobian`).  The attitudes, their scales and
  blocks stay on the workers (about 0.6 kB per image), as Dask futures;
- *on the client*: the sums of the partitions' p × p parts, gradient and cost, the shared
  step (Cholesky of the reduced system), the damping, the stopping rules, and the covariance
  from the stacked R factors (their QR: the SVD rule of
  :func:`~starcal.solvers.covariance.covariance_from_jacobian` on a p × p matrix with the
  projected Jacobian's singular values).

The iteration is :func:`starcal.solvers.lm.solve`'s, step for step (the same damping, Marquardt
scaling, active set over every parameter, ftol / xtol / gtol, statuses), so it reaches the
one-process fit's answer (tests: to 1e-9 relative); only the sums' order differs.  One
difference: where no damped step decreases the cost (``c > 1e16``), the predicted decrease of
the undamped step is computed where it is positive definite; where it is not (the one-process
LM then takes pseudo-inverses) the fit ends "not converged".

What is *not* distributed (``--dask`` refuses it or says so): a robust loss (its scale is a
median of all residuals, its outlier flags a global threshold), the model selection and the
cross-validation (the terms are named: ``--model TERMS``), the runner's diagnosis (whiteness,
the robust refit), apparent places and refraction, other camera models than Brown's pinhole
start, and the per-image table (the attitudes stay on the workers; :meth:`FleetFit.attitudes`
gathers them where they are few).  The start is per partition: each partition's images'
pinhole fits (:func:`starcal.sky.init.initialise`; its star-pair focal length from the
partition's own pairs), the joint f the median of every image's (gathered: one number per
image).  The data checks are each partition's (:func:`starcal.sky.fit.check_sky_data`; the
σ-spread check within a partition), with an image in two partitions and partitions of
different image sizes refused.
"""

from __future__ import annotations

import hashlib
import math
import time
import uuid
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from typing import Any, Callable

import numpy as np

from ..errors import InputError

Array = np.ndarray


# -- the worker side: one partition's state and its tasks --------------------------------------
@dataclass(frozen=True)
class FleetSpec:
    """What every task of one fit knows: the detector, the start f, the free intrinsics."""

    resolution: tuple[int, int]
    free: tuple[str, ...]
    f: float = 0.0
    camera_model: str = "brown"

    def parameters(self):
        from ..sky.init import sky_parameters

        return sky_parameters(self.resolution, self.f, free=self.free,
                              camera_model=self.camera_model)


@dataclass(frozen=True)
class Part:
    """A partition's per-image state, kept on its worker (a Dask future); never mutated.

    Attributes
    ----------
    where : (str, int, int)
        File, row group, rows before it (:func:`~starcal.io.matches_parquet.partitions`).
    R0 : ndarray, shape (K, 3, 3)
        Starting rotations.
    w : ndarray, shape (K, 3)
        Attitude rotation vectors relative to ``R0``, rad.
    d : ndarray, shape (K, 3)
        Marquardt's running column norms of the attitude columns.
    B, D, g : ndarray, shapes (K, p, 3), (K, 3, 3), (K, 3)
        The blocks at ``w`` (unscaled).
    Y, inner : ndarray, shapes (K, 3, p + 1), (K, 3)
        Of the last reduction (:func:`~starcal.solvers.schur.schur_reduce`) and its active set.
    info : dict or None
        The start's figures (:func:`open_part`), then the covariance's pieces
        (:func:`covariance_part`).
    fit_id : str
        The fit's own token: the key of its partitions in the workers' caches
        (:mod:`starcal.workflows.partition_cache`).
    """

    where: tuple[str, int, int]
    R0: Array
    w: Array
    d: Array
    fit_id: str = ""
    B: Array | None = None
    D: Array | None = None
    g: Array | None = None
    Y: Array | None = None
    inner: Array | None = None
    info: dict | None = None


@contextmanager
def _problem(part: Part, spec: FleetSpec, x_s: Array):
    # The partition's SkyProblem and free vector: from this worker's cache where it is there,
    # else read from Parquet again (only the columns the fit needs); kept after use where the
    # cache's budget holds it (:mod:`.partition_cache`).
    from .partition_cache import CACHE

    key = (part.where, spec)
    prob = CACHE.take(key, part.fit_id) if part.fit_id else None
    if prob is None:
        from ..core.checks import default_weights
        from ..io.matches_parquet import read_partition
        from ..sky.fit import sky_sensor
        from ..sky.problem import SkyProblem

        m = read_partition(*part.where, check=False)
        w, _ = default_weights(m, None)
        prob = SkyProblem(m, spec.parameters(), part.R0, w,
                          sensor=sky_sensor(spec.resolution, spec.f))
    yield prob, np.concatenate([x_s, part.w.reshape(-1)])
    if part.fit_id:
        CACHE.give(key, part.fit_id, prob)


def _evaluate(part: Part, spec: FleetSpec, x_s: Array):
    # The residuals and blocks at (x_s, part.w): the partition's A, gradient and Σ r².
    from ..solvers.schur import _accumulate

    with _problem(part, spec, x_s) as (prob, x):
        r, Js, Jb = prob.residuals_and_blocks(x)
    p, K = Js.shape[1], prob.n_images
    A, B, D, g = np.empty((p, p)), np.empty((K, p, 3)), np.empty((K, 3, 3)), np.empty(p + 3 * K)
    _accumulate(r, np.ascontiguousarray(Js), np.ascontiguousarray(Jb), prob._img, A, B, D, g)
    out = replace(part, B=B, D=D, g=g[p:].reshape(K, 3).copy(), Y=None, inner=None, info=None)
    return out, (float(np.sum(r * r)), A, g[:p].copy())


def open_part(where, spec: FleetSpec, n_intrinsic: int, fov_deg, seed, fit_id: str = ""):
    """Task: read a partition with every check, its pinhole start; a :class:`Part` whose
    ``info`` holds its figures (stars, names' hashes, per-image f, image size, notes)."""
    from ..io.matches_parquet import read_partition
    from ..sky.fit import check_sky_data
    from ..sky.init import initialise

    m = read_partition(*where)
    if m.resolution_px is None and spec.resolution is None:
        raise InputError(f"{where[0]}: the file gives no image size; pass --resolution WxH")
    res = spec.resolution or m.resolution_px
    check_sky_data(m, res, n_intrinsic)
    start = initialise(m, res, fov_deg, seed=seed, camera_model="brown")
    hashes = np.array([int.from_bytes(hashlib.blake2b(n.encode(), digest_size=8).digest(),
                                      "little") for n in m.names], dtype=np.uint64)
    K = m.n_images
    info = dict(n_stars=len(m), n_images=K, hashes=hashes, f_images=start.f_images,
                resolution=m.resolution_px, notes=list(start.notes)[:3],
                n_notes=len(start.notes), first_name=m.names[0], weighted=m.sigma is not None)
    return Part(tuple(where), start.R0, np.zeros((K, 3)), np.zeros((K, 3)), info=info,
                fit_id=fit_id)


def part_info(part: Part) -> dict:
    """Task: a part's ``info`` (small, gathered)."""
    return part.info


def evaluate_part(part: Part, spec: FleetSpec, x_s: Array):
    """Task: the part with its blocks at ``x_s`` and its own attitudes, and (Σ r², A, gs)."""
    return _evaluate(part, spec, x_s)


def reduce_part(part: Part, d_s: Array, c: float, inner_s: Array, first: bool,
                bound: float):
    """Task: the partition's part of the reduced system at damping ``c``.

    ``first`` (the first step from this point) updates the running attitude scales and the
    active set as :func:`starcal.solvers.lm.solve` does after ``scaled``.  Returns the part
    (with ``Y``) and (S part, rhs part, positive definite, max |g̃| over the active attitudes,
    number of active attitude parameters).
    """
    from ..solvers.schur import schur_reduce

    d = part.d
    if first:
        d = np.maximum(d, np.sqrt(np.einsum("kaa->ka", part.D)))
        d[d == 0.0] = 1.0
    K, p = part.B.shape[0], part.B.shape[1]
    gb = part.g / d
    Ds = part.D / (d[:, :, None] * d[:, None, :])
    Bs = part.B / (d_s[None, :, None] * d[:, None, :])
    inner = part.inner
    if first:
        w = part.w
        inner = ~(((w <= -bound) & (gb > 0)) | ((w >= bound) & (gb < 0)))
    S = np.zeros((p, p))
    rhs = np.zeros((p, 1))
    Y = np.empty((K, 3, p + 1))
    g = np.concatenate([np.zeros(p), gb.reshape(-1)])
    ok = schur_reduce(Bs, Ds, g, c, np.concatenate([inner_s, inner.reshape(-1)]), S, rhs, Y)
    gmax = float(np.max(np.abs(gb[inner]), initial=0.0))
    return (replace(part, d=d, Y=Y, inner=inner),
            (S, rhs[:, 0], bool(ok), gmax, int(inner.sum())))


def first_of(pair):
    """Task: the part of a (part, sums) pair (stays on its worker)."""
    return pair[0]


def second_of(pair):
    """Task: the sums of a (part, sums) pair (small: gathered)."""
    return pair[1]


def trial_part(part: Part, spec: FleetSpec, hs: Array, x_s_new: Array, bound: float):
    """Task: the attitude steps back-substituted from the shared step ``hs``, the trial point
    clipped to the bounds, its residuals and blocks.  Returns the trial part and (Σ r², A, gs,
    max |Δw| d, max |w| d)."""
    from ..solvers.schur import schur_back

    K = part.w.shape[0]
    hb = np.empty(3 * K)
    schur_back(part.Y, hs, hb)
    w_new = np.clip(part.w + hb.reshape(K, 3) / part.d, -bound, bound)
    new, sums = _evaluate(replace(part, w=w_new), spec, x_s_new)
    step = float(np.max(np.abs(w_new - part.w) * part.d, initial=0.0))
    size = float(np.max(np.abs(w_new) * part.d, initial=0.0))
    return new, (*sums, step, size)


def predicted_part(part: Part, hs: Array, d_s: Array) -> float:
    """Task: the partition's share of the undamped step's predicted decrease,
    ``−g̃_b·h_b − ½ (2 h_sᵀ B̃ h_b + h_bᵀ D̃ h_b)`` (after :func:`reduce_part` at c = 0)."""
    from ..solvers.schur import schur_back

    K = part.w.shape[0]
    hb = np.empty(3 * K)
    schur_back(part.Y, hs, hb)
    hb = np.where(part.inner.reshape(-1), hb, 0.0).reshape(K, 3)
    d = part.d
    gb = part.g / d
    Ds = part.D / (d[:, :, None] * d[:, None, :])
    Bs = part.B / (d_s[None, :, None] * d[:, None, :])
    quad = 2 * np.einsum("u,kua,ka->", hs, Bs, hb) + np.einsum("ka,kab,kb->", hb, Ds, hb)
    return float(-np.sum(gb * hb) - 0.5 * quad)


def covariance_part(part: Part, spec: FleetSpec, x_s: Array):
    """Task: at the answer, the R factor (p, p) of the partition's projected shared Jacobian
    (:func:`~starcal.solvers.schur.projected_jacobian`), its Σ r², Σ pixel residual², stars,
    images whose attitude is undetermined; and the part with ``D⁻¹``, ``T`` kept (in
    ``info``) for the attitudes' stderr."""
    from ..solvers.schur import projected_jacobian

    with _problem(part, spec, x_s) as (prob, x):
        r, Js, Jb = prob.residuals_and_blocks(x)
        finite = bool(np.isfinite(r).all() and np.isfinite(Js).all() and np.isfinite(Jb).all())
        if not finite:
            return part, (None, float(np.sum(r * r)), math.inf, prob.n_points, 0, False)
        px = prob.pixel_residuals(x)
    Jp, Dinv, T, singular = projected_jacobian(Js, Jb, prob._img, prob.n_images)
    R = np.linalg.qr(Jp, mode="r")
    return (replace(part, info=dict(Dinv=Dinv, T=T, singular=singular)),
            (R, float(np.sum(r * r)), float(np.sum(px * px)), prob.n_points,
             int(singular.sum()), True))


def attitudes_part(part: Part, cov: Array | None, s2: float, start: bool = False):
    """Task: the partition's attitudes (K, 3, 3) and their stderr (K, 3) rad (infinite where
    undetermined; NaN before the covariance); ``start``: the starting rotations."""
    from ..model.rotations import rotation_from_vector
    from ..solvers.schur import block_stderr

    R = part.R0 if start else rotation_from_vector(part.w) @ part.R0
    if start or cov is None or part.info is None or "T" not in part.info:
        return R, np.full(part.w.shape, np.nan)
    i = part.info
    return R, block_stderr(i["Dinv"], i["T"], cov, s2, i["singular"])


# -- the client side ---------------------------------------------------------------------------
@dataclass
class FleetFit:
    """A distributed sky fit: the shared intrinsics on the client, the attitudes on the
    workers (:attr:`parts`, Dask futures, until :meth:`release`).

    Attributes
    ----------
    parameters : Parameters
        The camera model's parameters at the answer (pixel units).
    x : ndarray, shape (p,)
        The free intrinsics.
    free_names : tuple of str
    covariance : ndarray, shape (p, p)
        ``s² S⁻¹`` (infinite where undetermined).
    stderr : dict of str -> float
    cost : float
        ``½ Σ r²`` (weighted residuals).
    s2 : float
        ``Σ r² / (2N − P)``, P = p + 3K.
    rms_px : float
        RMS of the pixel residuals (per star, both axes).
    n_images, n_stars, n_partitions : int
    status : int
        :data:`starcal.solvers.result.STATUS` code; ``success`` where positive.
    message : str
    nit, nfev, njev : int
    f_start : float
    timings : dict of str -> float
        Wall time of the start, the solve and the covariance, s.
    warnings, notes : list of str
    """

    parameters: Any
    x: Array
    free_names: tuple[str, ...]
    covariance: Array
    stderr: dict
    cost: float
    s2: float
    rms_px: float
    n_images: int
    n_stars: int
    n_partitions: int
    status: int
    message: str
    nit: int
    nfev: int
    njev: int
    f_start: float
    resolution: tuple[int, int]
    weighted: bool
    timings: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    client: Any = field(default=None, repr=False)
    parts: list = field(default_factory=list, repr=False)

    @property
    def success(self) -> bool:
        return self.status > 0

    def attitudes(self, start: bool = False) -> tuple[Array, Array]:
        """Gather every image's attitude (K, 3, 3) and its stderr (K, 3), rad, in partition
        order (small data sets and tests: K × 12 numbers come to the client); ``start``: the
        starting rotations (stderr NaN)."""
        futs = self.client.map(attitudes_part, self.parts, cov=self.covariance, s2=self.s2,
                               start=start, pure=False)
        got = self.client.gather(futs)
        return np.concatenate([a for a, _ in got]), np.concatenate([s for _, s in got])

    def release(self) -> None:
        """Free the workers' per-image state."""
        for f in self.parts:
            f.release()
        self.parts = []


#: How long the fit waits with no worker on the cluster before it gives up, s.
NO_WORKERS_S = 30.0


def _gather(client, futures, what: str):
    # One clear line where the cluster fails (a worker dies, a task raises a non-input error).
    # Dask recomputes a lost worker's state from its lineage on the others; with none left
    # the tasks would wait for ever, so that is an error after NO_WORKERS_S.
    from distributed import wait

    try:
        alone = None
        while True:
            try:
                wait(futures, timeout=2.0)
                break
            except TimeoutError:
                if client.scheduler_info().get("workers"):
                    alone = None
                elif alone is None:
                    alone = time.monotonic()
                elif time.monotonic() - alone > NO_WORKERS_S:
                    raise InputError(f"--dask: no worker left on the cluster while {what} "
                                     f"(for {NO_WORKERS_S:g} s)") from None
        return client.gather(futures)
    except InputError:
        raise
    except Exception as e:  # distributed's KilledWorker, CommClosedError, CancelledError...
        raise InputError(f"--dask: the cluster failed while {what} "
                         f"({type(e).__name__}: {e})") from None


def fit_fleet(paths, free: tuple[str, ...], *, resolution: tuple[int, int] | None = None,
              client=None, address: str | None = None, fov_deg: float | None = None,
              seed: int | None = None, camera_model: str = "brown", ftol: float = 1e-12,
              xtol: float = 1e-12, gtol: float = 1e-12, max_iter: int = 200,
              growth: float = 10.0, covariance: bool = True, timeout_s: float = 10.0,
              progress: Callable[[str], None] | None = None) -> FleetFit:
    """Fit shared intrinsics and every image's attitude to Parquet matches on a Dask cluster.

    Parameters
    ----------
    paths : path or list of paths
        Parquet files or folders (:func:`~starcal.io.matches_parquet.partitions`); every worker
        must see them at the same paths.
    free : tuple of str
        The free intrinsics (:func:`starcal.sky.fit.model_free`).
    resolution : (int, int), optional
        Detector (width, height), px; default the files' ``width_px``, ``height_px``.
    client : distributed.Client, optional
        An existing client; else one is made for ``address`` (closed here where the fit fails;
        after a fit it is ``result.client``, holding the attitudes: close it when done).
    fov_deg, seed, camera_model
        Of the start (:func:`starcal.sky.init.initialise`); Brown only.
    ftol, xtol, gtol, max_iter, growth
        As :func:`starcal.solvers.lm.solve`.
    covariance : bool
        Compute the intrinsics' covariance (one more pass over the data).
    timeout_s : float
        How long to try to reach the scheduler at ``address``.
    progress : callable, optional
        Called with a short line after each stage and iteration.

    Returns
    -------
    FleetFit

    Raises
    ------
    InputError
        Bad input (as the one-process reader and checks, naming the file and row); an image in
        two partitions; partitions of different image sizes; no scheduler at ``address``; the
        cluster failing during the fit.
    """
    from ..io.matches_parquet import partitions
    from ..model.cameras import get_camera_model

    if get_camera_model(camera_model).name != "brown":
        raise InputError(f"--dask fits the brown camera model only (its pinhole start); not "
                         f"{camera_model}")
    say = progress or (lambda s: None)
    if isinstance(paths, (str, bytes)) or not hasattr(paths, "__iter__"):
        paths = [paths]
    where = partitions(list(paths))
    own = client is None
    if own:
        from ..experiments.runner import dask_client

        client = dask_client(address, timeout_s)
    try:
        return _fit(client, where, tuple(free), resolution, fov_deg, seed, camera_model,
                    ftol, xtol, gtol, max_iter, growth, covariance, say)
    except BaseException:
        if own:
            client.close()
        raise


def _fit(client, where, free, resolution, fov_deg, seed, camera_model, ftol, xtol, gtol,
         max_iter, growth, want_cov, say) -> FleetFit:
    # lm.solve's iteration over the partitions (module docstring); the names are lm's.
    from ..core.checks import resolve_seed
    from ..sky.problem import ATTITUDE_BOUND_RAD as bound, LM_DAMPING as c1
    from ..solvers.covariance import covariance_from_jacobian
    from ..solvers.result import STATUS
    from ..solvers.schur import cholesky, cholesky_solve, running_scale

    t0 = time.perf_counter()
    seed = resolve_seed(seed)
    spec0 = FleetSpec(resolution, free, 0.0, camera_model)
    parts = client.map(open_part, where, spec=spec0, n_intrinsic=len(free), fov_deg=fov_deg,
                       seed=seed, fit_id=uuid.uuid4().hex, pure=False)
    infos = _gather(client, client.map(part_info, parts, pure=False), "reading the partitions")
    hashes = np.concatenate([i["hashes"] for i in infos])
    if np.unique(hashes).size != hashes.size:
        _, first, counts = np.unique(hashes, return_index=True, return_counts=True)
        owner = np.repeat(np.arange(len(infos)), [i["n_images"] for i in infos])
        h = hashes[first[np.argmax(counts > 1)]]
        two = sorted({int(owner[j]) for j in np.flatnonzero(hashes == h)})[:2]
        raise InputError(f"{where[two[1]][0]} (row group {where[two[1]][1]}): an image is also "
                         f"in {where[two[0]][0]} (row group {where[two[0]][1]}); each image's "
                         "rows must lie in one row group (write them with "
                         "starcal.io.matches_parquet.write_matches_parquet)")
    sizes = {i["resolution"] for i in infos}
    if resolution is None:
        if None in sizes or len(sizes) != 1:
            raise InputError(f"{where[0][0]}: the partitions give no one image size; pass "
                             "--resolution WxH")
        resolution = sizes.pop()
    resolution = tuple(int(v) for v in resolution)
    f_images = np.concatenate([i["f_images"] for i in infos])
    f = float(np.median(f_images))
    spec = FleetSpec(resolution, free, f, camera_model)
    K = int(sum(i["n_images"] for i in infos))
    N = int(sum(i["n_stars"] for i in infos))
    notes = [n for i in infos for n in i["notes"]]
    n_notes = sum(i["n_notes"] for i in infos)
    if n_notes > len(notes):
        notes.append(f"... {n_notes - len(notes)} more notes of the start")
    t_start = time.perf_counter() - t0
    say(f"start: {K} images, {N} stars in {len(where)} partitions, f {f:.3f} px "
        f"({t_start:.1f} s)")

    params = spec.parameters()
    p = params.n_free
    lo, hi = params.free_bounds
    x = np.minimum(np.maximum(params.pack(), lo), hi)
    t1 = time.perf_counter()
    pairs = client.map(evaluate_part, parts, spec=spec, x_s=x, pure=False)
    state = client.map(first_of, pairs, pure=False)
    sums = _gather(client, client.map(second_of, pairs, pure=False), "evaluating")
    del pairs, parts
    nfev = njev = 1
    cost = 0.5 * sum(s[0] for s in sums)
    if not np.isfinite(cost):
        raise InputError(f"{where[0][0]}: the start puts stars behind the sensor or gives "
                         "non-finite residuals")
    A_raw = sum(s[1] for s in sums)
    gs_raw = sum(s[2] for s in sums)
    d_s = np.zeros(p)
    c = c1
    status = -1
    nit = 0
    while True:
        # lm.solve's scaled(): the shared columns' running norms from the summed A.
        for u in range(p):
            running_scale(d_s, u, A_raw[u, u], True)
        A = A_raw / np.outer(d_s, d_s)
        g_s = gs_raw / d_s
        if cost == 0.0:
            status = 4
            break
        inner_s = ~(((x <= lo) & (g_s > 0)) | ((x >= hi) & (g_s < 0)))
        first = True
        accepted = False
        stop = False
        while True:
            if nit >= max_iter and not first:
                break
            red = client.map(reduce_part, state, d_s=d_s, c=c, inner_s=inner_s, first=first,
                             bound=bound, pure=False)
            rs = _gather(client, client.map(second_of, red, pure=False), "reducing")
            if first:
                state = client.map(first_of, red, pure=False)
                gmax = max([float(np.max(np.abs(g_s[inner_s]), initial=0.0))]
                           + [r[3] for r in rs])
                if not (inner_s.any() or any(r[4] for r in rs)):
                    status, stop = 1, True
                    break
                if gtol > 0 and gmax <= gtol * (2 * cost) ** 0.5:
                    status, stop = 1, True
                    break
                if nit >= max_iter:
                    stop = True
                    break
                first = False
            else:
                state = client.map(first_of, red, pure=False)
            del red
            nit += 1
            S = np.where(np.outer(inner_s, inner_s), A + c * np.eye(p), np.eye(p))
            S = S + sum(r[0] for r in rs)
            rhs = np.where(inner_s, -g_s, 0.0) + sum(r[1] for r in rs)
            hs = np.zeros((p, 1))
            ok = all(r[2] for r in rs)
            if ok and p:
                L = np.zeros((p, p))
                ok = cholesky(S, L)
                if ok:
                    cholesky_solve(L, rhs[:, None], hs)
            if not ok:
                c *= growth  # not positive definite at this damping
                if nit >= max_iter:
                    break
                continue
            hs = hs[:, 0]
            x_new = np.clip(x + hs / d_s, lo, hi)
            tr = client.map(trial_part, state, spec=spec, hs=hs, x_s_new=x_new, bound=bound,
                            pure=False)
            ts = _gather(client, client.map(second_of, tr, pure=False), "trying a step")
            nfev += 1
            cost_new = 0.5 * sum(t[0] for t in ts)
            if cost_new < cost:
                accepted = True
                break
            del tr
            c *= growth
            if c > 1e16:
                status = _round_off(client, state, d_s, inner_s, A, g_s, ftol, cost, N,
                                    bound)
                stop = True
                break
            if nit >= max_iter:
                break
        if stop or not accepted:
            break
        step = max([float(np.max(np.abs(x_new - x) * d_s, initial=0.0))] + [t[3] for t in ts])
        size = max([float(np.max(np.abs(x_new) * d_s, initial=0.0))] + [t[4] for t in ts])
        rel_change = (cost - cost_new) / cost
        state = client.map(first_of, tr, pure=False)
        del tr
        x, cost = x_new, cost_new
        A_raw = sum(t[1] for t in ts)
        gs_raw = sum(t[2] for t in ts)
        njev += 1
        nfev += 1
        c = max(c / growth, 1e-15)
        say(f"iteration {nit}: cost {cost:.10g}")
        if cost == 0.0:
            status = 4
            break
        if rel_change < ftol:
            status = 2
            break
        if step <= xtol * (size + xtol):
            status = 3
            break
    t_solve = time.perf_counter() - t1
    names = params.free_names
    n_free = p + 3 * K
    warnings: list[str] = []
    cov = np.full((p, p), np.nan)
    s2 = rms = math.nan
    t2 = time.perf_counter()
    if want_cov:
        cv = client.map(covariance_part, state, spec=spec, x_s=x, pure=False)
        out = _gather(client, client.map(second_of, cv, pure=False), "the covariance")
        state = client.map(first_of, cv, pure=False)
        del cv
        ssq = sum(o[1] for o in out)
        s2 = ssq / (2 * N - n_free) if 2 * N > n_free else math.inf
        rms = math.sqrt(sum(o[2] for o in out) / N)
        singular = sum(o[4] for o in out)
        if singular:
            warnings.append(f"{singular} image(s) have too few usable stars to fix their "
                            "attitude: its stderr is infinite")
        if not all(o[5] for o in out):
            warnings.append("the Jacobian or the residuals are not finite at the answer (stars "
                            "behind the sensor?): no stderr")
            cov = np.full((p, p), np.inf)
        else:
            R = np.linalg.qr(np.vstack([o[0] for o in out]), mode="r")
            cov = covariance_from_jacobian(R, s2, list(names), warnings)
    t_cov = time.perf_counter() - t2
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0)) if want_cov else np.full(p, np.nan)
    fitted = params.replace(**{n: float(v) for n, v in zip(names, x)})
    fit = FleetFit(fitted, x, tuple(names), cov, dict(zip(names, map(float, sd))), cost, s2,
                   rms, K, N, len(where), status, STATUS[status], nit, nfev, njev, f,
                   resolution, bool(all(i["weighted"] for i in infos)),
                   dict(start_s=t_start, solve_s=t_solve, covariance_s=t_cov),
                   warnings, notes, client, list(state))
    return fit


def _round_off(client, state, d_s, inner_s, A, g_s, ftol, cost, N, bound) -> int:
    # lm.solve's end where no damped step decreases the cost: accept the point when the
    # undamped step predicts less than ftol of relative decrease (module docstring).
    from ..solvers.schur import cholesky, cholesky_solve

    p = len(g_s)
    red = client.map(reduce_part, state, d_s=d_s, c=0.0, inner_s=inner_s, first=False,
                     bound=bound, pure=False)
    rs = _gather(client, client.map(second_of, red, pure=False), "reducing")
    S = np.where(np.outer(inner_s, inner_s), A, np.eye(p)) + sum(r[0] for r in rs)
    rhs = np.where(inner_s, -g_s, 0.0) + sum(r[1] for r in rs)
    L = np.zeros((p, p))
    if not (all(r[2] for r in rs) and cholesky(S, L)):
        return 0
    hs = np.empty((p, 1))
    cholesky_solve(L, rhs[:, None], hs)
    hs = np.where(inner_s, hs[:, 0], 0.0)
    parts = client.map(first_of, red, pure=False)
    shares = _gather(client, client.map(predicted_part, parts, hs=hs, d_s=d_s, pure=False),
                     "predicting")
    predicted = float(-(np.where(inner_s, g_s, 0.0) @ hs) - 0.5 * (hs @ A @ hs)) + sum(shares)
    return 2 if predicted <= max(ftol, 1e-14) * cost + 1e-24 * 2 * N else 0


__all__ = ["FleetFit", "FleetSpec", "Part", "fit_fleet"]
