"""Laboratory geometry (MODEL.md §2): the collimated beam seen by a sensor on a turntable.

``V = R_mr(φ1, φ2, φ3) · R_rot(θ1, θ2) · v_s(α, β)`` with ``R_rot = Rx(θ2)ᵀ Ry(θ1)ᵀ``,
``R_mr = Rx(φ1) Ry(φ2) Rz(φ3)`` and ``v_s = Ry(α) Rx(β) e_z``.  All angles in rad.

This is the only place that knows about turntables: the camera model (:mod:`.camera`)
only sees the sensor-frame direction ``V``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .rotations import KX, KY, KZ, rx, ry, rz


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


def installation_derivatives(phi1: float, phi2: float, phi3: float) -> tuple[Array, Array, Array]:
    """d R_mr / dφ1, dφ2, dφ3 (each (3, 3)) from the generators: ``KX R``, ``Rx KY Ry Rz``, ``R KZ``."""
    Rx1, Ry2, Rz3 = rx(phi1), ry(phi2), rz(phi3)
    R = Rx1 @ Ry2 @ Rz3
    return KX @ R, Rx1 @ KY @ Ry2 @ Rz3, R @ KZ


def beam_in_sensor(R_rot: Array, phi1, phi2, phi3, alpha=0.0, beta=0.0) -> Array:
    """Beam directions in the sensor frame for precomputed turntable rotations.

    Parameters
    ----------
    R_rot : ndarray, shape (N, 3, 3)
        :func:`turntable_rotation` of each position (fixed during a fit, so computed once).
    phi1, phi2, phi3, alpha, beta : float or ndarray of shape (M,)
        Installation angles and beam angles in rad; arrays evaluate a population at once.

    Returns
    -------
    ndarray
        Unit directions, shape ``(N, 3)`` for scalar angles, ``(M, N, 3)`` for arrays.
    """
    w = np.einsum("nij,...j->...ni", R_rot, beam_direction(alpha, beta))  # moving frame
    return np.einsum("...ij,...nj->...ni", installation_rotation(phi1, phi2, phi3), w)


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
