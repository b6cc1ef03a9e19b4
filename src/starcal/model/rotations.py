"""Right-handed active rotation matrices (MODEL.md §2), vectorised over any leading shape.

``rx(a)`` with ``a`` of shape ``S`` returns shape ``S + (3, 3)``.  The generators ``KX``, ``KY``,
``KZ`` give the derivatives: ``d rx(a) / da = KX @ rx(a) = rx(a) @ KX`` and likewise for y, z.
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
