"""``kannala-brandt``: the equidistant fisheye of Kannala & Brandt (2006), as OpenCV's fisheye.

A direction at the angle θ from the optical axis lands at the distance ``f θ_d`` from the
principal point, ``θ_d = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)``, along its azimuth; OpenCV's
``cv2.fisheye`` with ``K = [[f, 0, u0], [0, f, v0], [0, 0, 1]]`` and ``D = (k1, k2, k3, k4)``.
Unlike a pinhole it holds directions at and past 90° off the axis (all-sky cameras), here up
to :data:`MAX_FIELD_RAD`.  k1..k4 are per rad², rad⁴, rad⁶, rad⁸.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .record import PINHOLE_DESCRIPTIONS, PINHOLE_UNITS, CameraModel

#: Directions up to 120° off the axis (a 240° field).
MAX_FIELD_RAD = math.radians(120.0)
#: Below this ρ/|V| a direction is on the axis and the limits of θ/ρ are used.
_AXIS = 1e-9
#: Points at which the unprojection checks that θ_d(θ) rises from the axis to the solution.
_MONOTONIC_CHECKS = 16


def _poly(t2, k1, k2, k3, k4):
    # 1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸ and d(θ θ_d-factor)/dθ = 1 + 3k1 θ² + ... + 9k4 θ⁸.
    g = 1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))
    dg = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))
    return g, dg


def project(V, theta):
    """Pixels (..., 2) of directions ``V`` (..., 3); NaN beyond :data:`MAX_FIELD_RAD`."""
    xy, _, _ = _project(np.asarray(V, dtype=float), np.asarray(theta, dtype=float), False)
    return xy


def project_with_jacobian(V, theta):
    """Pixels (N, 2), d/dV (N, 2, 3) and d/dθ (N, 2, 7) of directions ``V`` (N, 3)."""
    return _project(np.asarray(V, dtype=float), np.asarray(theta, dtype=float), True)


def _project(V, theta, jac):
    f, u0, v0, k1, k2, k3, k4 = theta
    V0, V1, V2 = V[..., 0], V[..., 1], V[..., 2]
    rho = np.hypot(V0, V1)
    n2 = rho * rho + V2 * V2
    t = np.arctan2(rho, V2)
    t2 = t * t
    g, dg = _poly(t2, k1, k2, k3, k4)
    axis = rho <= _AXIS * np.sqrt(n2)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_rho = np.where(axis, 1.0 / np.where(axis, V2, 1.0), t / np.where(axis, 1.0, rho))
    s = t_rho * g  # θ_d / ρ
    xy = np.stack([u0 + f * s * V0, v0 + f * s * V1], axis=-1)
    bad = ~(t <= MAX_FIELD_RAD)
    xy[bad] = np.nan
    if not jac:
        return xy, None, None
    with np.errstate(divide="ignore", invalid="ignore"):
        A = np.where(axis, (2.0 * k1 - 2.0 / 3.0) / V2 ** 3,
                     (dg * V2 / n2 - s) / np.where(axis, 1.0, rho * rho))
    E = np.empty(V.shape[:-1] + (2, 3))
    E[..., 0, 0] = f * (s + V0 * V0 * A)
    E[..., 0, 1] = f * V0 * V1 * A
    E[..., 0, 2] = -f * V0 * dg / n2
    E[..., 1, 0] = E[..., 0, 1]
    E[..., 1, 1] = f * (s + V1 * V1 * A)
    E[..., 1, 2] = -f * V1 * dg / n2
    D = np.zeros(V.shape[:-1] + (2, 7))
    D[..., 0, 0] = s * V0
    D[..., 1, 0] = s * V1
    D[..., 0, 1] = 1.0
    D[..., 1, 2] = 1.0
    tp = t_rho * t2  # θ³/ρ, then θ⁵/ρ, ...
    for j in range(4):
        D[..., 0, 3 + j] = f * tp * V0
        D[..., 1, 3 + j] = f * tp * V1
        tp = tp * t2
    E[bad] = 0.0
    D[bad] = 0.0
    return xy, E, D


def unproject(xy, theta, *, tol=1e-14, max_iter=50):
    """Unit directions (..., 3) of pixels (..., 2) and the mask of those that converged.

    Newton on ``θ_d(θ) = r / f`` from ``θ = r / f``; a root is the star's direction only where
    θ_d rises all the way from the axis to it (no fold) and within :data:`MAX_FIELD_RAD`.
    """
    f, u0, v0, k1, k2, k3, k4 = (float(v) for v in theta)
    xy = np.asarray(xy, dtype=float)
    dx = xy[..., 0] - u0
    dy = xy[..., 1] - v0
    rd = np.hypot(dx, dy) / f
    t = rd.copy()
    ok = np.zeros(rd.shape, dtype=bool)
    for _ in range(max_iter):
        g, dg = _poly(t * t, k1, k2, k3, k4)
        with np.errstate(divide="ignore", invalid="ignore"):
            step = (t * g - rd) / dg
        t = t - step
        ok = np.abs(step) <= tol * (1.0 + np.abs(t))
        if ok.all():
            break
    with np.errstate(invalid="ignore"):
        ok &= np.isfinite(t) & (t >= 0) & (t <= MAX_FIELD_RAD)
        for a in np.linspace(0.0, 1.0, _MONOTONIC_CHECKS + 1)[1:]:
            ok &= _poly((a * t) ** 2, k1, k2, k3, k4)[1] > 0
    phi = np.arctan2(dy, dx)
    st = np.sin(t)
    V = np.stack([st * np.cos(phi), st * np.sin(phi), np.cos(t)], axis=-1)
    return V, ok


@njit(cache=True)
def rows(V, theta, cos_limit, want_jac, xy, E, D):
    """Compiled :func:`project_with_jacobian` of every row of ``V`` (N, 3) into ``xy`` (N, 2),
    ``E`` (N, 2, 3) and ``D`` (N, 2, 7) (the last two only with ``want_jac``); NaN beyond the
    angle whose cosine is ``cos_limit``."""
    f, u0, v0, k1, k2, k3, k4 = theta[0], theta[1], theta[2], theta[3], theta[4], theta[5], theta[6]
    for n in range(V.shape[0]):
        V0, V1, V2 = V[n, 0], V[n, 1], V[n, 2]
        rho = math.sqrt(V0 * V0 + V1 * V1)
        n2 = rho * rho + V2 * V2
        t = math.atan2(rho, V2)
        if not V2 >= cos_limit * math.sqrt(n2):
            xy[n, 0] = np.nan
            xy[n, 1] = np.nan
            if want_jac:
                E[n] = 0.0
                D[n] = 0.0
            continue
        t2 = t * t
        g = 1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))
        axis = rho <= _AXIS * math.sqrt(n2)
        t_rho = 1.0 / V2 if axis else t / rho
        s = t_rho * g
        xy[n, 0] = u0 + f * s * V0
        xy[n, 1] = v0 + f * s * V1
        if not want_jac:
            continue
        dg = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))
        A = (2.0 * k1 - 2.0 / 3.0) / V2 ** 3 if axis else (dg * V2 / n2 - s) / (rho * rho)
        E[n, 0, 0] = f * (s + V0 * V0 * A)
        E[n, 0, 1] = f * V0 * V1 * A
        E[n, 0, 2] = -f * V0 * dg / n2
        E[n, 1, 0] = f * V0 * V1 * A
        E[n, 1, 1] = f * (s + V1 * V1 * A)
        E[n, 1, 2] = -f * V1 * dg / n2
        D[n, 0, 0] = s * V0
        D[n, 1, 0] = s * V1
        D[n, 0, 1] = 1.0
        D[n, 1, 1] = 0.0
        D[n, 0, 2] = 0.0
        D[n, 1, 2] = 1.0
        tp = t_rho * t2
        for j in range(4):
            D[n, 0, 3 + j] = f * tp * V0
            D[n, 1, 3 + j] = f * tp * V1
            tp = tp * t2


def radial_extent(theta, diagonal_px):
    """The field angle at the detector's corner (equidistant), capped at the model's field."""
    return min(0.5 * diagonal_px / float(theta[0]), MAX_FIELD_RAD)


def focal_from_fov(half_angle, half_width_px):
    """The equidistant f: ``half_width / half_angle``."""
    return half_width_px / half_angle


MODEL = CameraModel(
    name="kannala-brandt",
    title="equidistant fisheye θ_d = θ(1 + k1θ² + k2θ⁴ + k3θ⁶ + k4θ⁸) (OpenCV fisheye; "
          "to 120° off the axis)",
    distortion=("k1", "k2", "k3", "k4"),
    units={**PINHOLE_UNITS, "k1": "rad^-2", "k2": "rad^-4", "k3": "rad^-6", "k4": "rad^-8"},
    descriptions={**PINHOLE_DESCRIPTIONS, "k1": "fisheye radial term, theta^3",
                  "k2": "fisheye radial term, theta^5", "k3": "fisheye radial term, theta^7",
                  "k4": "fisheye radial term, theta^9"},
    radial=("k1", "k2", "k3", "k4"),
    max_field_rad=MAX_FIELD_RAD,
    candidates={"equidistant": (), "k1": ("k1",), "k1k2": ("k1", "k2"),
                "k1k2k3": ("k1", "k2", "k3"), "full": ("k1", "k2", "k3", "k4")},
    project_raw=project, project_with_jacobian=project_with_jacobian, unproject_raw=unproject,
    kernel=rows, radial_extent=radial_extent, focal_from_fov=focal_from_fov,
    methods=("lm", "woa", "woa-lm"), exports=("opencv",),
    bound_fraction={"k1": 0.5, "k2": 0.5, "k3": 0.5, "k4": 0.5},
)
