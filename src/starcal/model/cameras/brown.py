"""``brown``: pinhole + Brown's radial (r², r⁴) and tangential distortion (MODEL.md §2–3).

The default model; in pixel units its parameters are f, u0, v0 (px), q1 (px⁻²), q2 (px⁻⁴),
p1, p2 (px⁻¹).  The NumPy reference is :mod:`starcal.model.camera` with a pixel size of 1; the
compiled kernel inlines :func:`starcal.model._kernels.project_with_partials`, the same code the
lab kernel uses, so a sky fit gives the numbers it gave before models were records.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .. import camera
from .._kernels import project_with_partials
from .record import PINHOLE_DESCRIPTIONS, PINHOLE_UNITS, CameraModel

#: A pinhole represents directions up to 90° off the axis only; beyond 80° the focal plane is
#: ill-conditioned (tan θ > 5.7).
MAX_FIELD_RAD = math.radians(80.0)


def _behind(V, limit=MAX_FIELD_RAD):
    # Directions beyond the model's field (or behind the sensor) have no pixel.
    rho = np.hypot(V[..., 0], V[..., 1])
    return ~(np.arctan2(rho, V[..., 2]) <= limit)


def project(V, theta):
    """Pixels (..., 2) of directions ``V`` (..., 3); NaN beyond 80° off the axis."""
    V = np.asarray(V, dtype=float)
    bad = _behind(V)
    if bad.any():
        V = np.where(bad[..., None], [0.0, 0.0, 1.0], V)
    x, y = camera.project(V, *theta, 1.0, 1.0)
    xy = np.stack([x, y], axis=-1)
    xy[bad] = np.nan
    return xy


def project_with_jacobian(V, theta):
    """Pixels (N, 2), d/dV (N, 2, 3) and d/dθ (N, 2, 7) of directions ``V`` (N, 3)."""
    V = np.asarray(V, dtype=float)
    pr = camera.project_with_jacobian(V, *theta, 1.0, 1.0)
    return np.stack([pr.x, pr.y], axis=-1), pr.d_dV, pr.d_dintrinsics[..., :7]


def unproject(xy, theta):
    """Unit directions (..., 3) of pixels (..., 2) and the mask of those that converged."""
    xy = np.asarray(xy, dtype=float)
    un = camera.unproject(xy[..., 0], xy[..., 1], *theta, 1.0, 1.0)
    return un.V, np.asarray(un.converged, dtype=bool) & ~_behind(un.V)


@njit(cache=True)
def rows(V, theta, cos_limit, want_jac, xy, E, D):
    """Compiled :func:`project_with_jacobian` of every row of ``V`` (N, 3) into ``xy`` (N, 2),
    ``E`` (N, 2, 3) and ``D`` (N, 2, 7) (the last two only with ``want_jac``); NaN beyond the
    angle whose cosine is ``cos_limit``."""
    f, u0, v0, q1, q2, p1, p2 = theta[0], theta[1], theta[2], theta[3], theta[4], theta[5], theta[6]
    dD = np.empty((2, 4))
    for n in range(V.shape[0]):
        V0, V1, V2 = V[n, 0], V[n, 1], V[n, 2]
        if not V2 > cos_limit * math.sqrt(V0 * V0 + V1 * V1 + V2 * V2):
            xy[n, 0] = np.nan
            xy[n, 1] = np.nan
            if want_jac:
                E[n] = 0.0
                D[n] = 0.0
            continue
        xd, yd, D0, c, D1, G0, G1, F = project_with_partials(V0, V1, V2, f, q1, q2, p1, p2,
                                                             dD, 0)
        xy[n, 0] = u0 + xd
        xy[n, 1] = v0 + yd
        if want_jac:
            E[n, 0, 0] = F * D0
            E[n, 0, 1] = F * c
            E[n, 0, 2] = -F * G0
            E[n, 1, 0] = F * c
            E[n, 1, 1] = F * D1
            E[n, 1, 2] = -F * G1
            D[n, 0, 0] = G0
            D[n, 1, 0] = G1
            D[n, 0, 1] = 1.0
            D[n, 1, 1] = 0.0
            D[n, 0, 2] = 0.0
            D[n, 1, 2] = 1.0
            for j in range(4):
                D[n, 0, 3 + j] = dD[0, j]
                D[n, 1, 3 + j] = dD[1, j]


def radial_extent(theta, diagonal_px):
    """Brown's radial variable is r in px: the full diagonal (the lab's bounds take it)."""
    return diagonal_px


def focal_from_fov(half_angle, half_width_px):
    """The pinhole's f: ``half_width / tan(half_angle)``."""
    return half_width_px / math.tan(half_angle)


MODEL = CameraModel(
    name="brown",
    title="pinhole + Brown radial (r², r⁴) and tangential distortion (the default)",
    distortion=("q1", "q2", "p1", "p2"),
    units={**PINHOLE_UNITS, "q1": "px^-2", "q2": "px^-4", "p1": "px^-1", "p2": "px^-1"},
    descriptions={**PINHOLE_DESCRIPTIONS, "q1": "radial distortion, r^2",
                  "q2": "radial distortion, r^4", "p1": "tangential distortion",
                  "p2": "tangential distortion"},
    radial=("q1", "q2"),
    max_field_rad=MAX_FIELD_RAD,
    candidates={"pinhole": (), "q1": ("q1",), "q1q2": ("q1", "q2"), "p1p2": ("p1", "p2"),
                "q1p1p2": ("q1", "p1", "p2"), "full": ("q1", "q2", "p1", "p2")},
    project_raw=project, project_with_jacobian=project_with_jacobian, unproject_raw=unproject,
    kernel=rows, radial_extent=radial_extent, focal_from_fov=focal_from_fov,
    methods=None, exports=("opencv", "fits-sip", "tetra3"),
    bound_fraction={"p1": 0.01, "p2": 0.01},
)
