"""Laboratory geometry (MODEL.md §2): the collimated beam seen by a sensor on a turntable.

``V = R_mr(φ1, φ2, φ3) · R_rot(θ1, θ2) · v_s(α, β)`` with ``R_rot = Rx(θ2)ᵀ Ry(θ1)ᵀ``,
``R_mr = Rx(φ1) Ry(φ2) Rz(φ3)`` and ``v_s = Ry(α) Rx(β) e_z``.  All angles in rad.

This is the only place that knows about turntables: the camera model (:mod:`.camera`)
only sees the sensor-frame direction ``V``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .rotations import KX, KY, KZ, rx, ry, rz

#: Order of the extrinsic parameters in the last axis of :attr:`Beam.d_dangles`.
EXTRINSIC_NAMES = ("phi1", "phi2", "phi3", "alpha", "beta")

Array = NDArray[np.float64]
_EZ = np.array([0.0, 0.0, 1.0])


def turntable_rotation(theta1: ArrayLike, theta2: ArrayLike) -> Array:
    """``R_rot = Rx(θ2)ᵀ Ry(θ1)ᵀ``: zero frame -> moving frame; shape ``(..., 3, 3)``."""
    return np.swapaxes(rx(theta2), -1, -2) @ np.swapaxes(ry(theta1), -1, -2)


def installation_rotation(phi1, phi2, phi3) -> Array:
    """``R_mr = Rx(φ1) Ry(φ2) Rz(φ3)``: moving frame -> sensor frame; shape ``(..., 3, 3)``."""
    return rx(phi1) @ ry(phi2) @ rz(phi3)


def beam_direction(alpha, beta) -> Array:
    """Starlight in the turntable's zero frame, ``Ry(α) Rx(β) e_z``; shape ``(..., 3)``."""
    return (ry(alpha) @ rx(beta) @ _EZ)


def installation_with_derivatives(phi1: float, phi2: float, phi3: float, *,
                                  derivatives: bool = True
                                  ) -> tuple[Array, tuple[Array, Array, Array] | None]:
    """``R_mr`` (3, 3) and its derivatives d R_mr / dφ1, dφ2, dφ3 (each 3, 3), for scalars.

    Scalar arithmetic: this sits on the hot path of every solver step.
    """
    c1, s1 = math.cos(phi1), math.sin(phi1)
    c2, s2 = math.cos(phi2), math.sin(phi2)
    c3, s3 = math.cos(phi3), math.sin(phi3)
    Rx1 = np.array([[1.0, 0.0, 0.0], [0.0, c1, -s1], [0.0, s1, c1]])
    Ry2 = np.array([[c2, 0.0, s2], [0.0, 1.0, 0.0], [-s2, 0.0, c2]])
    Rz3 = np.array([[c3, -s3, 0.0], [s3, c3, 0.0], [0.0, 0.0, 1.0]])
    R = Rx1 @ Ry2 @ Rz3
    if not derivatives:
        return R, None
    return R, (KX @ R, Rx1 @ (KY @ Ry2) @ Rz3, R @ KZ)


class Beam(NamedTuple):
    """The beam in the sensor frame and its derivatives.

    Attributes
    ----------
    V : ndarray, shape (..., N, 3)
        Unit beam directions in the sensor frame.
    d_dangles : ndarray, shape (..., N, 3, 5) or None
        dV / d(φ1, φ2, φ3, α, β).
    """

    V: Array
    d_dangles: Array | None


def beam_in_sensor(R_rot: Array, phi1, phi2, phi3, alpha=0.0, beta=0.0, *,
                   jacobian: bool = False) -> Beam:
    """Beam directions in the sensor frame for precomputed turntable rotations.

    Parameters
    ----------
    R_rot : ndarray, shape (N, 3, 3)
        :func:`turntable_rotation` of each position (fixed during a fit, so computed once).
    phi1, phi2, phi3, alpha, beta : float or ndarray of shape (M,)
        Installation angles and beam angles in rad; arrays evaluate a population at once.
    jacobian : bool
        Also return dV / d(φ1, φ2, φ3, α, β) (scalar angles only).

    Returns
    -------
    Beam
        ``V`` of shape ``(N, 3)`` for scalar angles, ``(M, N, 3)`` for arrays.
    """
    Rx1, Ry2, Rz3 = rx(phi1), ry(phi2), rz(phi3)
    R_mr = Rx1 @ Ry2 @ Rz3
    Ra, Rb = ry(alpha), rx(beta)
    vs = Ra @ Rb @ _EZ  # (..., 3)
    w = np.einsum("nij,...j->...ni", R_rot, vs)  # beam in the moving frame
    V = np.einsum("...ij,...nj->...ni", R_mr, w)
    if not jacobian:
        return Beam(V, None)
    if np.ndim(phi1) or np.ndim(alpha):
        raise ValueError("the Jacobian is available for scalar angles only")
    dR = (KX @ R_mr, Rx1 @ KY @ Ry2 @ Rz3, R_mr @ KZ)
    dvs = (KY @ vs, Ra @ KX @ Rb @ _EZ)
    J = np.empty(V.shape + (5,))
    for i, D in enumerate(dR):
        J[..., i] = w @ D.T
    for i, dv in enumerate(dvs):
        J[..., 3 + i] = (R_rot @ dv) @ R_mr.T
    return Beam(V, J)


def angles_for_direction(w: ArrayLike, alpha: float = 0.0, beta: float = 0.0) -> tuple[Array, Array]:
    """Turntable angles (θ1, θ2) that bring the beam to the moving-frame direction ``w``.

    Solves ``Rx(θ2)ᵀ Ry(θ1)ᵀ v_s = w`` in closed form, taking the solution nearest the zero
    position.  Used by the simulator to aim stars at chosen pixels.

    Parameters
    ----------
    w : array_like, shape (..., 3)
        Unit directions in the turntable's moving frame.
    alpha, beta : float
        Beam angles in rad.

    Returns
    -------
    theta1, theta2 : ndarray, shape (...)
        In rad.
    """
    w = np.asarray(w, dtype=float)
    vs = beam_direction(alpha, beta)
    # y row of Ry(θ1)ᵀ v_s = Rx(θ2) w: vs_y = w2 cos θ2 − w3 sin θ2.
    R = np.hypot(w[..., 1], w[..., 2])
    psi = np.arctan2(w[..., 2], w[..., 1])
    c = np.arccos(np.clip(vs[1] / R, -1.0, 1.0))
    t_a, t_b = _wrap(c - psi), _wrap(-c - psi)
    theta2 = np.where(np.abs(t_a) <= np.abs(t_b), t_a, t_b)
    u = np.einsum("...ij,...j->...i", rx(theta2), w)
    theta1 = _wrap(np.arctan2(vs[0], vs[2]) - np.arctan2(u[..., 0], u[..., 2]))
    return theta1, theta2


def _wrap(a: ArrayLike) -> Array:
    """Angle wrapped to [-π, π)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi
