"""Normal equations of block-structured least squares: the Schur-complement step of LM.

A *block problem* (:class:`~starcal.solvers.problem.BlockLayout`) has a free vector
``x = [s (p shared parameters), b_0, ..., b_{K-1} (m each)]`` and residuals of which each point's
two depend on ``s`` and on its own block ``b_k`` only (the night sky: the intrinsics, and one
attitude per image).  Then

    JᵀJ = [[A, B], [Bᵀ, D]],   A (p × p),  B = [B_0 ... B_{K-1}] (p × m each),
    D = blockdiag(D_0, ..., D_{K-1}) (m × m each),

and nothing needs the dense (2N × P) Jacobian: the problem gives each point's rows of the
shared columns ``Js`` (2N × p) and of its own block's ``Jb`` (2N × m), O(N) numbers.

:class:`BlockNormalEquations` is what :func:`starcal.solvers.lm.solve` uses for such a problem
in place of the dense ``JᵀJ``: the same Marquardt scaling (the running maximum of the column
norms, attitude columns included), the same active set (a held parameter's row and column
become the identity, its right-hand side 0) and the same damping ``+ c I`` on the scaled
diagonal; only the linear algebra of the damped step differs.  With tildes for the scaled
blocks it eliminates the blocks:

    M_k = D̃_k + c I,   S = Ã + c I − Σ_k B̃_k M_k⁻¹ B̃_kᵀ,
    S h_s = −g̃_s + Σ_k B̃_k M_k⁻¹ g̃_k,    h_k = −M_k⁻¹ (g̃_k + B̃_kᵀ h_s).

``JᵀJ + cD²`` is positive definite exactly when every ``M_k`` and ``S`` are, so a failed
Cholesky factorisation of any of them plays the part of the dense one's.  Forming the blocks
and the step costs O(N p² + K p³) per iteration, against O(N P²) and O(P³) dense (P = p + mK).

:func:`block_covariance` is the covariance rule of :mod:`starcal.solvers.covariance` from the
reduced system: the shared block of ``s² (JᵀJ)⁻¹`` is ``s² S⁻¹``, and ``S`` is the Gram matrix
of the *projected* shared Jacobian ``J̃_s = Js − Jb D_k⁻¹ B_kᵀ`` (row by row), whose SVD
(:func:`~starcal.solvers.covariance.covariance_from_jacobian`) keeps the accuracy of the dense
rule (inverting ``S`` itself would square a condition number that the principal point's
0.999 correlation with the tilts makes large); each block's marginal covariance is
``s² (D_k⁻¹ + D_k⁻¹ B_kᵀ S⁻¹ B_k D_k⁻¹)``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

from .covariance import covariance_from_jacobian

Array = NDArray[np.float64]


#: Points of the projected Jacobian formed at a time by :func:`block_covariance` (each point's
#: ``D_k⁻¹ B_kᵀ`` of all 2 million stars at once took 190 MB).
COVARIANCE_CHUNK = 1 << 16


class BlockNormalEquations:
    """``JᵀJ`` and ``Jᵀr`` of a block problem, Marquardt-scaled, and the damped step.

    The interface :func:`starcal.solvers.lm.solve` uses (its dense counterpart is
    ``lm.DenseNormalEquations``).

    Parameters
    ----------
    problem : block problem
        With ``block_layout`` (:class:`~starcal.solvers.problem.BlockLayout`) and
        ``residuals_and_blocks(x) -> (r (2N,), Js (2N, p), Jb (2N, m))``.
    """

    def __init__(self, problem):
        lay = problem.block_layout
        self.problem = problem
        p, m, K = lay.n_shared, lay.block_size, lay.n_blocks
        self.block = np.ascontiguousarray(lay.block, dtype=np.int64)
        self.A = np.empty((p, p))
        self.B = np.empty((K, p, m))
        self.D = np.empty((K, m, m))
        self.g = np.empty(p + m * K)
        self.r = np.empty(0)
        self.h = np.empty(p + m * K)

    #: A block problem never holds the dense Jacobian.
    jacobian = None

    def evaluate(self, x: Array) -> Array:
        """Residuals (2N,) at ``x``, keeping the Jacobian blocks for :meth:`scaled`."""
        # The previous blocks let go first: two sets at once were 0.5 GB at 100,000 images.
        self.Js = self.Jb = None
        self.r, self.Js, self.Jb = self.problem.residuals_and_blocks(x)
        return self.r

    def scaled(self, d: Array, scale: bool) -> Array:
        """Form the blocks, update the running column norms ``d`` and scale; returns ``g̃``."""
        _accumulate(self.r, np.ascontiguousarray(self.Js), np.ascontiguousarray(self.Jb),
                    self.block, self.A, self.B, self.D, self.g)
        _scale_blocks(self.A, self.B, self.D, self.g, d, scale)
        return self.g

    def step(self, c: float, inner, d, x, lo, hi, x_new) -> bool:
        """``x_new = clip(x + h / d)`` of the damped step; False if not positive definite."""
        if not _schur_step(self.A, self.B, self.D, self.g, c, inner, self.h):
            return False
        np.clip(x + self.h / d, lo, hi, out=x_new)
        return True

    def predicted(self, inner) -> float:
        """Predicted decrease ``−g̃·h − ½ hᵀ(J̃ᵀJ̃)h`` of the undamped step (as the dense LM's
        least-squares step; pseudo-inverses of the blocks where they are singular)."""
        A, B, D, g = self.A, self.B, self.D, self.g
        p, K, m = A.shape[0], B.shape[0], B.shape[2]
        h = np.empty(p + m * K)
        if not _schur_step(A, B, D, g, 0.0, inner, h):
            gi = np.where(inner, g, 0.0)
            ins, inb = inner[:p], inner[p:].reshape(K, m)
            Am = A * np.outer(ins, ins)
            Bm = B * ins[None, :, None] * inb[:, None, :]
            Dp = np.linalg.pinv(D * inb[:, :, None] * inb[:, None, :])
            gb = gi[p:].reshape(K, m)
            S = Am - np.einsum("kua,kab,kvb->uv", Bm, Dp, Bm)
            hs = np.linalg.pinv(S) @ (-gi[:p] + np.einsum("kua,kab,kb->u", Bm, Dp, gb))
            hb = -np.einsum("kab,kb->ka", Dp, gb + np.einsum("kua,u->ka", Bm, hs))
            h = np.concatenate([hs, hb.reshape(-1)])
        h = np.where(inner, h, 0.0)
        hs, hb = h[:p], h[p:].reshape(K, m)
        quad = (hs @ A @ hs + 2 * np.einsum("u,kua,ka->", hs, B, hb)
                + np.einsum("ka,kab,kb->", hb, D, hb))
        return float(-(np.where(inner, g, 0.0) @ h) - 0.5 * quad)


def block_covariance(r: Array, Js: Array, Jb: Array, block: NDArray[np.int64], n_blocks: int,
                     s2: float, names, warnings: list[str],
                     keep: NDArray[np.bool_] | None = None, *,
                     overwrite: bool = False) -> tuple[Array, Array]:
    """``s² (JᵀJ)⁻¹`` of a block problem from the reduced system (module docstring).

    Parameters
    ----------
    r : ndarray, shape (2N,)
        Residuals (only checked for being finite).
    Js, Jb : ndarray, shape (2N, p) and (2N, m)
        Jacobian rows of the shared parameters and of each point's own block.
    block : ndarray of int, shape (N,)
    n_blocks : int
    s2 : float
        Residual variance.
    names : sequence of str, length p
        Names of the shared parameters (for the warnings of undetermined directions).
    warnings : list of str
        Appended to.
    keep : ndarray of bool, shape (N,), optional
        The points that count (a robust fit's unflagged points); default all.
    overwrite : bool
        ``Js`` (float64, C-contiguous) may be overwritten by the projected Jacobian (the
        caller's new arrays: at 100,000 images each copy is 128 MB); the same numbers.

    Returns
    -------
    cov : ndarray, shape (p, p)
        Covariance of the shared parameters.
    block_sd : ndarray, shape (K, m)
        Standard error of each block parameter (its marginal covariance's diagonal); infinite
        where the block's own points do not determine it.
    """
    p, m = Js.shape[1], Jb.shape[1]
    K = n_blocks
    if not (np.isfinite(r).all() and np.isfinite(Js).all() and np.isfinite(Jb).all()
            and np.isfinite(s2)):
        warnings.append("the Jacobian or the residuals are not finite at the answer (stars "
                        "behind the sensor?): no stderr")
        return np.full((p, p), np.inf), np.full((K, m), np.inf)
    if keep is not None:
        rows = np.concatenate([keep, keep]).astype(float)[:, None]
        Js, Jb = Js * rows, Jb * rows
        overwrite = True  # (Js is this function's own copy now)
    Jp, Dinv, T, singular = projected_jacobian(Js, Jb, block, K, overwrite=overwrite)
    if singular.any():
        warnings.append(f"{int(singular.sum())} image(s) have too few usable stars to fix "
                        "their attitude: its stderr is infinite")
    # Jp is this function's own (or the caller's to overwrite): scaled in place.
    cov = covariance_from_jacobian(Jp, s2, list(names), warnings,
                                   overwrite=Jp.dtype == np.float64)
    return cov, block_stderr(Dinv, T, cov, s2, singular)


def projected_jacobian(Js: Array, Jb: Array, block: NDArray[np.int64], n_blocks: int, *,
                       overwrite: bool = False
                       ) -> tuple[Array, Array, Array, NDArray[np.bool_]]:
    """The projected shared Jacobian ``J̃_s = Js − Jb D_k⁻¹ B_kᵀ`` (2N, p) of
    :func:`block_covariance`, with ``D_k⁻¹`` (K, m, m; a pseudo-inverse where the block is
    singular), ``T_k = D_k⁻¹ B_kᵀ`` (K, m, p) and which blocks are singular (K,).

    Each block's rows project on their own, so a subset of the blocks (a partition of a
    distributed fit) gives its own rows of ``J̃_s``.  With ``overwrite`` (and ``Js`` float64,
    C-contiguous) ``J̃_s`` is written over ``Js``.
    """
    p, m = Js.shape[1], Jb.shape[1]
    K = n_blocks
    A = np.empty((p, p))
    B = np.empty((K, p, m))
    D = np.empty((K, m, m))
    g = np.empty(p + m * K)
    _accumulate(np.zeros(len(Js)), np.ascontiguousarray(Js), np.ascontiguousarray(Jb),
                np.ascontiguousarray(block, dtype=np.int64), A, B, D, g)
    # D_k⁻¹ by pseudo-inverse where a block is (nearly) singular: its stars cannot fix it.
    scale = np.sqrt(np.maximum(np.einsum("kaa->ka", D), 1e-300))
    Dn = D / (scale[:, :, None] * scale[:, None, :])
    sv = np.linalg.svd(Dn, compute_uv=False)
    singular = ~(sv[:, -1] > 1e-12 * sv[:, 0]) if K else np.zeros(0, bool)
    Dinv = np.empty_like(D)
    ok = ~singular
    Dinv[ok] = np.linalg.inv(Dn[ok]) / (scale[ok, :, None] * scale[ok, None, :])
    if singular.any():
        Dinv[singular] = np.linalg.pinv(D[singular])
    T = np.einsum("kab,kub->kau", Dinv, B)  # D_k⁻¹ B_kᵀ, (K, m, p)
    n = len(block)
    own = overwrite and Js.dtype == np.float64 and Js.flags.c_contiguous
    Jp = Js if own else np.empty_like(Js)
    for a in range(0, n, COVARIANCE_CHUNK):  # T per point, a chunk at a time (memory)
        b = min(a + COVARIANCE_CHUNK, n)
        Tn = T[block[a:b]]  # (chunk, m, p)
        Jp[a:b] = Js[a:b] - np.einsum("nb,nbu->nu", Jb[a:b], Tn)
        Jp[n + a:n + b] = Js[n + a:n + b] - np.einsum("nb,nbu->nu", Jb[n + a:n + b], Tn)
    return Jp, Dinv, T, singular


def block_stderr(Dinv: Array, T: Array, cov: Array, s2: float, singular) -> Array:
    """Each block parameter's standard error (K, m) from :func:`projected_jacobian`'s pieces and
    the shared covariance ``cov = s² S⁻¹``: ``s² (D_k⁻¹ + T_k S⁻¹ T_kᵀ)``'s diagonal."""
    K, m = Dinv.shape[0], Dinv.shape[1]
    with np.errstate(invalid="ignore"):
        Sinv = cov / s2 if s2 > 0 else np.full_like(cov, np.inf)
    if np.isfinite(Sinv).all():
        marg = Dinv + np.einsum("kau,uv,kbv->kab", T, Sinv, T)
        sd = np.sqrt(np.maximum(s2 * np.einsum("kaa->ka", marg), 0.0))
    else:  # an undetermined shared direction leaves every block's marginal undetermined
        sd = np.full((K, m), np.inf)
    sd[singular] = np.inf
    return sd


# -- kernels ----------------------------------------------------------------------------------
@njit(cache=True)
def _accumulate(r, Js, Jb, block, A, B, D, g):
    # A = Σ JsᵀJs, B_k = Σ_{points of k} JsᵀJb, D_k = Σ JbᵀJb, g = [Σ Jsᵀr, Σ_k Jbᵀr], unscaled.
    # A point's two rows (i, N + i) at once, upper triangles, no branches: 1.5-1.8 times
    # faster than row by row (measured at 40,000 and 200,000 stars).
    n2, p = Js.shape
    m = Jb.shape[1]
    n = n2 // 2
    B[:] = 0.0
    D[:] = 0.0
    g[:] = 0.0
    Al = np.zeros((p, p))
    gs = np.zeros(p)
    for i in range(n):
        k = block[i]
        j = n + i
        rx = r[i]
        ry = r[j]
        base = p + m * k
        for u in range(p):
            ax = Js[i, u]
            ay = Js[j, u]
            for v in range(u, p):
                Al[u, v] += ax * Js[i, v] + ay * Js[j, v]
            for v in range(m):
                B[k, u, v] += ax * Jb[i, v] + ay * Jb[j, v]
            gs[u] += ax * rx + ay * ry
        for u in range(m):
            bx = Jb[i, u]
            by = Jb[j, u]
            for v in range(u, m):
                D[k, u, v] += bx * Jb[i, v] + by * Jb[j, v]
            g[base + u] += bx * rx + by * ry
    for u in range(p):
        for v in range(u):
            Al[u, v] = Al[v, u]
    for k in range(D.shape[0]):
        for u in range(m):
            for v in range(u):
                D[k, u, v] = D[k, v, u]
    A[:, :] = Al
    g[:p] = gs


@njit(cache=True)
def running_scale(d, j, sq, scale):
    # Marquardt's running scaling of column j, whose squared norm is sq: d[j] <- max(d[j],
    # sqrt(sq)), with 1 for a zero column; all ones without scaling.
    if scale:
        nrm = math.sqrt(sq)
        if nrm > d[j]:
            d[j] = nrm
        if d[j] == 0.0:
            d[j] = 1.0
    else:
        d[j] = 1.0


@njit(cache=True)
def _scale_blocks(A, B, D, g, d, scale):
    # d <- max(d, column norms) (or 1), then A, B, D, g scaled by d in place: the running
    # maximum of lm's Marquardt scaling, block columns included.
    p = A.shape[0]
    K, _, m = B.shape
    for u in range(p):
        running_scale(d, u, A[u, u], scale)
    for k in range(K):
        for u in range(m):
            running_scale(d, p + m * k + u, D[k, u, u], scale)
    for u in range(p):
        g[u] /= d[u]
        for v in range(p):
            A[u, v] /= d[u] * d[v]
    for k in range(K):
        for u in range(m):
            ju = p + m * k + u
            g[ju] /= d[ju]
            for v in range(m):
                D[k, u, v] /= d[ju] * d[p + m * k + v]
            for v in range(p):
                B[k, v, u] /= d[v] * d[ju]


@njit(cache=True)
def cholesky(M, L):
    # L Lᵀ = M (n × n, in the lower triangle of L); False if M is not positive definite.
    n = M.shape[0]
    for a in range(n):
        for b in range(a + 1):
            s = M[a, b]
            for j in range(b):
                s -= L[a, j] * L[b, j]
            if a == b:
                if not s > 0.0:
                    return False
                L[a, a] = math.sqrt(s)
            else:
                L[a, b] = s / L[b, b]
    return True


@njit(cache=True)
def cholesky_solve(L, rhs, out):
    # out = (L Lᵀ)⁻¹ rhs for rhs (n, q).
    n, q = rhs.shape
    z = np.empty(n)
    for col in range(q):
        for a in range(n):
            s = rhs[a, col]
            for j in range(a):
                s -= L[a, j] * z[j]
            z[a] = s / L[a, a]
        for a in range(n - 1, -1, -1):
            s = z[a]
            for j in range(a + 1, n):
                s -= L[j, a] * out[j, col]
            out[a, col] = s / L[a, a]


@njit(cache=True)
def _schur_step(A, B, D, g, c, inner, h):
    # The damped step h of the scaled system by the Schur complement (module docstring);
    # held parameters (inner False) get an identity row and column and a zero right-hand
    # side, so their step is exactly 0.  False where not positive definite.
    p = A.shape[0]
    K, _, m = B.shape
    S = np.empty((p, p))
    rhs = np.empty((p, 1))
    for u in range(p):
        rhs[u, 0] = -g[u] if inner[u] else 0.0
        for v in range(p):
            if inner[u] and inner[v]:
                S[u, v] = A[u, v] + (c if u == v else 0.0)
            else:
                S[u, v] = 1.0 if u == v else 0.0
    Y = np.empty((K, m, p + 1))  # M_k⁻¹ [B̃_kᵀ, g̃_k]
    if not schur_reduce(B, D, g, c, inner, S, rhs, Y):
        return False
    hs = np.empty((p, 1))
    if p:
        Ls = np.zeros((p, p))
        if not cholesky(S, Ls):
            return False
        cholesky_solve(Ls, rhs, hs)
    for u in range(p):
        h[u] = hs[u, 0]
    schur_back(Y, hs[:, 0], h[p:])
    return True


@njit(cache=True)
def schur_reduce(B, D, g, c, inner, S, rhs, Y):
    """The blocks' part of the reduced system, in place: ``S −= Σ_k B̃_k M_k⁻¹ B̃_kᵀ``,
    ``rhs += Σ_k B̃_k M_k⁻¹ g̃_k`` (``M_k = D̃_k + c I``, held rows masked by ``inner`` as in
    :func:`_schur_step`); ``Y[k] = M_k⁻¹ [B̃_kᵀ, g̃_k]`` (K, m, p + 1) for :func:`schur_back`.

    ``g`` and ``inner`` are of a problem of these K blocks, ``p + m K`` long, so a subset of
    the blocks (a partition of a distributed fit) reduces on its own and the parts add up.
    False where some ``M_k`` is not positive definite.
    """
    p = S.shape[0]
    K, _, m = B.shape
    M = np.empty((m, m))
    L = np.zeros((m, m))
    R = np.empty((m, p + 1))
    X = np.empty((m, p + 1))
    for k in range(K):
        base = p + m * k
        for a in range(m):
            ia = inner[base + a]
            for b in range(m):
                if ia and inner[base + b]:
                    M[a, b] = D[k, a, b] + (c if a == b else 0.0)
                else:
                    M[a, b] = 1.0 if a == b else 0.0
            for u in range(p):
                R[a, u] = B[k, u, a] if (ia and inner[u]) else 0.0
            R[a, p] = g[base + a] if ia else 0.0
        if not cholesky(M, L):
            return False
        cholesky_solve(L, R, X)
        for a in range(m):
            for u in range(p + 1):
                Y[k, a, u] = X[a, u]
        # S -= B̃_k M_k⁻¹ B̃_kᵀ ; rhs += B̃_k M_k⁻¹ g̃_k
        for u in range(p):
            if not inner[u]:
                continue
            for a in range(m):
                bua = R[a, u]
                if bua == 0.0:
                    continue
                rhs[u, 0] += bua * X[a, p]
                for v in range(p):
                    S[u, v] -= bua * X[a, v]
    return True


@njit(cache=True)
def schur_back(Y, hs, hb):
    """Each block's step from the shared one: ``h_k = −M_k⁻¹ (g̃_k + B̃_kᵀ h_s)``, into
    ``hb`` (m K,), from :func:`schur_reduce`'s ``Y`` and ``hs`` (p,)."""
    K, m, q = Y.shape
    p = q - 1
    for k in range(K):
        for a in range(m):
            s = -Y[k, a, p]
            for u in range(p):
                s -= Y[k, a, u] * hs[u]
            hb[m * k + a] = s


__all__ = ["BlockNormalEquations", "block_covariance", "block_stderr", "cholesky",
           "cholesky_solve", "projected_jacobian", "running_scale", "schur_back", "schur_reduce"]
