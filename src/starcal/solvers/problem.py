"""What a solver may ask of a problem: the contract every method in :mod:`starcal.solvers` is
written against.

A problem is the model bound to measurements, seen through the *free vector* ``x``: the free
calibration parameters first, then any nuisance parameters the kind of data needs (one attitude
per night-sky image).  Where the star directions come from (a turntable and collimator, or star
catalogues and per-image attitudes) is the problem's business: solvers see only this interface.

Residual vectors are component-major and weighted, ``(w (x̂ − x))_0 … _{N−1}, (w (ŷ − y))_0 …``,
so a point's two residuals are ``r[i]`` and ``r[N + i]``.

:class:`LeastSquaresProblem` is all a solver uses (residuals, Jacobian, a batched evaluation
for population methods, bounds) and what the noise test of the hybrid reads (the detector
positions of the residuals and which of them share a systematic error).  A problem may declare
a block structure (:class:`BlockLayout`: shared parameters, then one independent block of
parameters per group of points, the night sky's attitude per image) and give its Jacobian in
blocks (``residuals_and_blocks``).  LM then never forms the dense (2N × P) Jacobian
(:mod:`starcal.solvers.schur`).

The runner's wider contract, :class:`starcal.core.problem.CalibrationProblem`, extends this one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class BlockLayout:
    """The block structure of a free vector ``[shared (p), block 0 (m), block 1 (m), ...]``.

    Point ``i``'s two residuals depend on the shared parameters and on block ``block[i]``
    only.

    Attributes
    ----------
    n_shared : int
        p, the shared parameters at the head of the free vector.
    block_size : int
        m, parameters per block.
    block : ndarray of int, shape (N,)
        Each point's block, 0 .. K-1.
    n_blocks : int
        K.
    """

    n_shared: int
    block_size: int
    block: NDArray[np.int64]
    n_blocks: int


class LeastSquaresProblem(Protocol):
    """What a solver may ask of a problem.  ``x`` is always the free vector, shape ``(P,)``.

    Attributes
    ----------
    n_free : int
        P, the length of the free vector.
    n_residuals : int
        ``2 N``.
    lower, upper : ndarray, shape (P,)
        Bounds of the free vector (the search box of global methods).
    free_names : tuple of str, length P
        A name per entry of the free vector.
    scales : ndarray, shape (P,)
        A typical magnitude of each free parameter's variation (the box's width): the unit in
        which a step counts as large.
    positions : ndarray, shape (N, 2)
        Where on the detector each point's residuals are (px): residual fields of a wrong model
        are smooth over the detector, noise is not.
    groups : ndarray of int, shape (N,), or None
        Points that share a systematic error beyond their detector position (the stars of one
        image share its attitude); None: all points form one group.
    block_layout : BlockLayout or None, optional
        The block structure, where the problem has one and gives ``residuals_and_blocks(x) ->
        (r (2N,), Js (2N, p), Jb (2N, m))``, the Jacobian's rows of the shared parameters and
        of each point's own block.  Absent (or None) for a dense problem.
    lm_damping : float, optional
        The initial LM damping the problem's start warrants (:func:`starcal.solvers.lm.solve`
        without ``c1``); absent: the paper's 0.01.
    """

    n_free: int
    n_residuals: int
    lower: Array
    upper: Array
    free_names: tuple[str, ...]
    scales: Array
    positions: Array
    groups: NDArray[np.int64] | None

    def residuals(self, x: Array) -> Array:
        """Weighted residuals, shape ``(2N,)``; +inf where a point has no pixel."""
        ...

    def residuals_and_jacobian(self, x: Array) -> tuple[Array, Array]:
        """Weighted residuals ``(2N,)`` and their Jacobian ``(2N, P)`` (a block problem may
        refuse where that would not fit in memory)."""
        ...

    def residuals_batch(self, X: Array) -> Array:
        """Weighted residuals of a population ``(M, P)`` -> ``(M, 2N)``."""
        ...


def dense_from_blocks(Js: Array, Jb: Array, block: NDArray[np.int64],
                      n_blocks: int) -> Array:
    """The dense Jacobian ``[Js | block 0 | block 1 | ...]`` (2N, p + m K) of a block
    problem's rows: the shared columns ``Js`` (2N, p) and each point's own block ``Jb``
    (2N, m), point ``i``'s block ``block[i]`` (its two rows ``i`` and ``N + i``)."""
    n2, p = Js.shape
    m = Jb.shape[1]
    J = np.zeros((n2, p + m * n_blocks))
    J[:, :p] = Js
    cols = p + m * np.concatenate([block, block])[:, None] + np.arange(m)
    J[np.arange(n2)[:, None], cols] = Jb
    return J


def inf_where_nan(r: Array) -> Array:
    """``r`` with NaN replaced by +inf, in place: a point with no pixel (behind the sensor)
    makes the objective infinite, so that no solver accepts it."""
    if not np.isfinite(r).all():
        r[np.isnan(r)] = np.inf
    return r


__all__ = ["BlockLayout", "CalibrationProblem", "LeastSquaresProblem", "dense_from_blocks",
           "inf_where_nan"]
