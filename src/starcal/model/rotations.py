"""Right-handed active rotation matrices (MODEL.md §2), vectorised over any leading shape.

``rx(a)`` with ``a`` of shape ``S`` returns shape ``S + (3, 3)``.  The generators ``KX``, ``KY``,
``KZ`` give the derivatives: ``d rx(a) / da = KX @ rx(a) = rx(a) @ KX`` and likewise for y, z.
Rotation vectors (the night sky's per-image attitude corrections) map to matrices by
:func:`rotation_from_vector`, with :func:`left_jacobian` for their derivatives.

This is the NumPy path; :mod:`._kernels` has compiled copies of R_mr for the hot loops, and
the tests hold the two to each other.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

KX = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
KY = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
KZ = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])


def _rot(a: ArrayLike, i: int, j: int) -> NDArray[np.float64]:
    # Rotation in the (i, j) plane: R[i,i]=R[j,j]=cos, R[i,j]=-sin, R[j,i]=sin.
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    k = 3 - i - j
    out[..., k, k] = 1.0
    out[..., i, i] = c
    out[..., j, j] = c
    out[..., i, j] = -s
    out[..., j, i] = s
    return out


def rx(a: ArrayLike) -> NDArray[np.float64]:
    """Rotation about x by ``a`` rad; shape ``a.shape + (3, 3)``."""
    return _rot(a, 1, 2)


def ry(a: ArrayLike) -> NDArray[np.float64]:
    """Rotation about y by ``a`` rad; shape ``a.shape + (3, 3)``."""
    return _rot(a, 2, 0)


def rz(a: ArrayLike) -> NDArray[np.float64]:
    """Rotation about z by ``a`` rad; shape ``a.shape + (3, 3)``."""
    return _rot(a, 0, 1)


def skew(v: ArrayLike) -> NDArray[np.float64]:
    """Cross-product matrices ``[v]×`` of vectors ``v`` (..., 3); shape (..., 3, 3)."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _series(w: ArrayLike, first: int) -> NDArray[np.float64]:
    """``I + c_first K + c_(first+1) K²`` with ``K = [w]×``, ``t = |w|`` and the coefficients
    ``c0 = sin t / t``, ``c1 = (1 − cos t) / t²``, ``c2 = (t − sin t) / t³`` (series where t is
    tiny: no 0/0)."""
    w = np.asarray(w, dtype=float)
    t2 = np.sum(w * w, axis=-1)
    t = np.sqrt(t2)
    small = t < 1e-4
    ts = np.where(small, 1.0, t)
    c = (np.where(small, 1.0 - t2 / 6.0, np.sin(ts) / ts),
         np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(ts)) / ts**2),
         np.where(small, 1.0 / 6.0 - t2 / 120.0, (ts - np.sin(ts)) / ts**3))
    K = skew(w)
    return np.eye(3) + c[first][..., None, None] * K + c[first + 1][..., None, None] * (K @ K)


def rotation_from_vector(w: ArrayLike) -> NDArray[np.float64]:
    """Rodrigues: ``Exp(w) = I + (sin t / t) K + ((1 − cos t) / t²) K²`` of rotation vectors ``w``
    (..., 3), rad; shape (..., 3, 3)."""
    return _series(w, 0)


def vector_from_rotation(R: ArrayLike) -> NDArray[np.float64]:
    """The rotation vectors ``w`` (..., 3), rad, of rotations ``R`` (..., 3, 3): the inverse of
    :func:`rotation_from_vector` for angles below π (``|w| = arccos((tr R − 1) / 2)`` along the
    antisymmetric part; a series where the angle is tiny).  Near π the axis is ill-determined
    from the antisymmetric part: meant for small offsets (an attitude against its start)."""
    R = np.asarray(R, dtype=float)
    a = 0.5 * np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                        R[..., 1, 0] - R[..., 0, 1]], axis=-1)  # sin t · axis
    c = np.clip(0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0), -1.0, 1.0)  # cos t
    s = np.linalg.norm(a, axis=-1)
    t = np.arctan2(s, c)
    small = s < 1e-4
    k = np.where(small, 1.0 + t * t / 6.0, t / np.where(small, 1.0, s))  # t / sin t
    return a * k[..., None]


def left_jacobian(w: ArrayLike) -> NDArray[np.float64]:
    """``J_l(w) = I + ((1 − cos t) / t²) K + ((t − sin t) / t³) K²``, shape (..., 3, 3), with
    ``Exp(w + δ) ≈ Exp(J_l δ) Exp(w)``, so ``d(Exp(w) u)/dw = −[Exp(w) u]× J_l``."""
    return _series(w, 1)


def random_rotations(rng: np.random.Generator, n: int) -> NDArray[np.float64]:
    """``n`` rotations uniform over SO(3) (from uniform unit quaternions), shape (n, 3, 3)."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], axis=1)


def kabsch(s: ArrayLike, c: ArrayLike, weights: ArrayLike | None = None) -> NDArray[np.float64]:
    """The rotation ``R`` (det +1) minimising ``Σ w |R s_i − c_i|²`` (Wahba's problem).

    Parameters
    ----------
    s, c : array_like, shape (N, 3)
        Unit vectors in the source (celestial) and target (sensor) frames; N >= 2, not all
        parallel.
    weights : array_like, shape (N,), optional

    Returns
    -------
    ndarray, shape (3, 3)
    """
    s = np.asarray(s, dtype=float)
    c = np.asarray(c, dtype=float)
    w = np.ones(len(s)) if weights is None else np.asarray(weights, dtype=float)
    B = (c * w[:, None]).T @ s  # Σ w c sᵀ
    U, _, Vt = np.linalg.svd(B)
    d = np.sign(np.linalg.det(U @ Vt)) or 1.0
    return U @ np.diag([1.0, 1.0, d]) @ Vt


def batched_kabsch(s: ArrayLike, c: ArrayLike, image: ArrayLike,
                   n_images: int) -> NDArray[np.float64]:
    """:func:`kabsch` of every image at once: rotations (K, 3, 3) minimising
    ``Σ_{stars of k} |R_k s_i − c_i|²``.

    Parameters
    ----------
    s, c : array_like, shape (N, 3)
        Source (reference frame) and target (sensor) unit vectors.
    image : array_like of int, shape (N,)
    n_images : int
    """
    s = np.asarray(s, dtype=float)
    c = np.asarray(c, dtype=float)
    img = np.asarray(image, dtype=np.int64)
    outer = (c[:, :, None] * s[:, None, :]).reshape(-1, 9)  # c sᵀ per star
    B = np.stack([np.bincount(img, outer[:, j], n_images) for j in range(9)], -1)
    U, _, Vt = np.linalg.svd(B.reshape(-1, 3, 3))
    d = np.sign(np.linalg.det(U @ Vt))
    d[d == 0] = 1.0
    U[:, :, 2] *= d[:, None]
    return U @ Vt
