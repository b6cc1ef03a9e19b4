"""The record of a camera model, and what every model shares.

A camera model maps a direction ``V`` in the sensor frame (x along columns, y along rows, z the
optical axis; need not be unit) to a pixel, and back.  Its parameters are in *pixel units*:
``f``, ``u0``, ``v0`` in px and each distortion coefficient in the unit its model declares (a
Brown coefficient of r² in px⁻², a Kannala-Brandt one of θ³ in rad⁻²).  A lab calibration with
a physical pixel size converts at its edge (:mod:`starcal.model.camera` keeps the mm form of
Brown).

Each model is a :class:`CameraModel`: its parameter names, units, descriptions and groups
declared once; paired NumPy functions (the reference) ``project`` / ``project_with_jacobian``
/ ``unproject``; a compiled kernel ``rows`` with the same numbers for the hot loops; the valid
field angle; which methods and exports accept it.  A model is one module and one line in
:data:`starcal.model.cameras.CAMERA_MODELS`; ``tests/unit/test_cameras.py`` runs one suite over
every registered model.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...errors import InputError

Array = NDArray[np.float64]

#: Every model's first three parameters: the focal length and the principal point.
PINHOLE = ("f", "u0", "v0")
PINHOLE_UNITS = {"f": "px", "u0": "px", "v0": "px"}
PINHOLE_DESCRIPTIONS = {"f": "focal length", "u0": "principal point, column",
                        "v0": "principal point, row"}


@dataclass(frozen=True, eq=False)
class CameraModel:
    """A lens model: names, units and groups of its parameters and its paired functions.

    Attributes
    ----------
    name : str
        Registry key (``--camera-model NAME``; the calibration file's ``"camera_model"``).
    title : str
        One line for listings.
    distortion : tuple of str
        The distortion parameters' names, in order; the model's parameters are
        ``("f", "u0", "v0") + distortion``.
    units, descriptions : mapping of str to str
        Of every parameter.
    radial : tuple of str
        The radial terms among ``distortion``, lowest order first (model selection frees them
        in this order).
    max_field_rad : float
        Largest angle from the optical axis the model represents, rad (a pinhole: below π/2).
    candidates : mapping of str to tuple of str
        Named subsets of ``distortion`` that model selection (``--model auto``) compares.
    methods : tuple of str or None
        The methods that accept the model (None: every method that fits the sky or the lab).
    exports : tuple of str
        The ``export --to`` targets that represent the model exactly.
    project_raw : callable
        ``project_raw(V, theta) -> xy``: ``V`` (..., 3), ``theta`` (P,); ``xy`` (..., 2) px, NaN
        where a direction lies beyond :attr:`max_field_rad` (:meth:`project` adds a fold).
    project_with_jacobian : callable
        ``(V (N, 3), theta) -> (xy (N, 2), d_dV (N, 2, 3), d_dtheta (N, 2, P))``.
    unproject_raw : callable
        ``(xy (..., 2), theta) -> (V (..., 3) unit, converged (...) bool)``; not converged
        where the inverse failed or lies beyond a fold of the distortion
        (:meth:`unproject` adds :meth:`valid_angle`).
    kernel : callable
        Compiled ``kernel(V (N, 3), theta (P,), cos_limit, want_jac, xy (N, 2), E (N, 2, 3),
        D (N, 2, P))``: ``project_with_jacobian`` into preallocated arrays (``E``, ``D`` only
        with ``want_jac``), NaN pixels beyond the angle whose cosine is ``cos_limit``.
    radial_extent : callable
        ``radial_extent(theta, diagonal_px) -> float``: the scale of the model's radial
        variable on a detector of that diagonal (r in px for Brown: the full diagonal, as the
        lab's bounds take it; the field angle θ at the corner in rad for Kannala-Brandt), for
        the default bounds.
    focal_from_fov : callable
        ``focal_from_fov(half_angle_rad, half_width_px) -> f`` px of the undistorted model.
    """

    name: str
    title: str
    distortion: tuple[str, ...]
    units: Mapping[str, str]
    descriptions: Mapping[str, str]
    radial: tuple[str, ...]
    max_field_rad: float
    candidates: Mapping[str, tuple[str, ...]]
    project_raw: Callable
    project_with_jacobian: Callable
    unproject_raw: Callable
    kernel: Callable
    radial_extent: Callable
    focal_from_fov: Callable
    methods: tuple[str, ...] | None = None
    exports: tuple[str, ...] = ()
    bound_fraction: Mapping[str, float] = field(default_factory=dict)

    def valid_angle(self, theta: ArrayLike) -> float:
        """The largest angle off the axis (rad) up to which the model is one-to-one: its
        :attr:`max_field_rad`, or less where the distortion folds over before it (the distance
        from the principal point stops growing along one of 8 azimuths, sampled every
        :data:`VALID_ANGLE_STEP_RAD`).  ``project`` gives NaN beyond it, so a fit never places
        a star past a fold.  Remembered per parameter vector: a fit asks at every evaluation,
        and most evaluations (attitudes, refraction) keep the camera's parameters."""
        t = np.ascontiguousarray(theta, dtype=float)
        if not np.any(t[3:]):
            return self.max_field_rad  # no distortion: the undistorted model, one-to-one
        return _valid_angle(self, t.tobytes())

    def _scan_valid_angle(self, t: Array) -> float:
        n = int(math.ceil(self.max_field_rad / VALID_ANGLE_STEP_RAD)) + 1
        a = np.linspace(0.0, self.max_field_rad, n)[1:]
        az = np.arange(8) * (np.pi / 4)
        V = np.stack([np.sin(a)[:, None] * np.cos(az), np.sin(a)[:, None] * np.sin(az),
                      np.broadcast_to(np.cos(a)[:, None], (a.size, az.size))], axis=-1)
        xy = self.project_raw(V.reshape(-1, 3), t).reshape(a.size, az.size, 2)
        d = np.hypot(xy[..., 0] - t[1], xy[..., 1] - t[2])
        with np.errstate(invalid="ignore"):
            grows = np.all(np.diff(d, axis=0) > 0, axis=1) & np.all(np.isfinite(d[1:]), axis=1)
        if grows.all():
            return self.max_field_rad
        return float(a[int(np.argmin(grows))])

    def project(self, V: ArrayLike, theta: ArrayLike) -> Array:
        """Pixels (..., 2) of directions ``V`` (..., 3); NaN beyond :meth:`valid_angle`."""
        V = np.asarray(V, dtype=float)
        xy = self.project_raw(V, theta)
        lim = self.valid_angle(theta)
        if lim < self.max_field_rad:
            with np.errstate(invalid="ignore"):
                xy[~(np.arctan2(np.hypot(V[..., 0], V[..., 1]), V[..., 2]) <= lim)] = np.nan
        return xy

    def unproject(self, xy: ArrayLike, theta: ArrayLike) -> tuple[Array, NDArray[np.bool_]]:
        """Unit directions (..., 3) of pixels (..., 2) and the mask (...) of those that
        converged within :meth:`valid_angle` (the star's direction, not a root beyond a fold)."""
        V, ok = self.unproject_raw(xy, theta)
        lim = self.valid_angle(theta)
        if lim < self.max_field_rad:
            with np.errstate(invalid="ignore"):
                ok = ok & (V[..., 2] >= math.cos(lim))
        return V, ok

    def rows(self, V, theta, want_jac, xy, E, D) -> None:
        """The compiled kernel (:attr:`kernel`) with the model's :meth:`valid_angle`."""
        self.kernel(V, theta, math.cos(self.valid_angle(theta)), want_jac, xy, E, D)

    @property
    def names(self) -> tuple[str, ...]:
        """All parameters: ``f, u0, v0`` and the distortion terms."""
        return PINHOLE + self.distortion

    @property
    def n_params(self) -> int:
        return len(self.names)

    @property
    def groups(self) -> dict[str, tuple[str, ...]]:
        """The parameter groups: focal length, principal point, distortion."""
        return {"focal": ("f",), "principal_point": ("u0", "v0"), "distortion": self.distortion}

    def accepts_method(self, method: str) -> bool:
        return self.methods is None or method in self.methods

    # -- values --------------------------------------------------------------------------
    def theta(self, values: Mapping[str, float]) -> Array:
        """The parameter vector (P,) from values by name (distortion absent: zero)."""
        missing = [n for n in PINHOLE if n not in values]
        if missing:
            raise InputError(f"camera model {self.name}: missing {', '.join(missing)}")
        unknown = [n for n in values if n not in self.names]
        if unknown:
            raise InputError(f"camera model {self.name} has no parameter "
                             f"{', '.join(map(repr, unknown))}; its parameters are "
                             f"{', '.join(self.names)}")
        return np.array([float(values.get(n, 0.0)) for n in self.names])

    def check_theta(self, theta: ArrayLike) -> Array:
        """``theta`` as an array (P,), or an :class:`InputError` saying what is wrong."""
        t = np.asarray(theta, dtype=float)
        if t.shape != (self.n_params,):
            raise InputError(f"camera model {self.name} takes {self.n_params} parameters "
                             f"({', '.join(self.names)}), got shape {t.shape}")
        bad = [n for n, v in zip(self.names, t) if not math.isfinite(v)]
        if bad:
            raise InputError(f"camera model {self.name}: {', '.join(bad)} not finite")
        if not t[0] > 0:
            raise InputError(f"camera model {self.name}: focal length f = {t[0]:g} px must be "
                             "positive")
        return t

    def default_bounds(self, f: float, resolution: tuple[int, int]) -> dict[str, tuple]:
        """Bounds of a fit: f within a factor 2, the principal point on the detector, each
        distortion term so that at :attr:`radial_extent` it moves a point by at most its
        :attr:`bound_fraction` (default 5 %) of the radius (Brown's as
        :func:`starcal.model.parameters.default_bounds` gives them in px)."""
        w, h = resolution
        theta0 = self.theta({"f": f, "u0": (w - 1) / 2, "v0": (h - 1) / 2})
        ext = self.radial_extent(theta0, math.hypot(w, h))
        b = {"f": (0.5 * f, 2.0 * f), "u0": (-0.5, w - 0.5), "v0": (-0.5, h - 0.5)}
        for n in self.distortion:
            order = _order(self.units[n])
            frac = self.bound_fraction.get(n, 0.05)
            lim = frac / ext ** order if order else frac
            b[n] = (-lim, lim)
        return b

    # -- the fold-over guard ---------------------------------------------------------------
    def fold_over(self, theta: ArrayLike, resolution: tuple[int, int],
                  n: int = 33) -> str | None:
        """Where the model folds over inside the detector, as one sentence; None if nowhere.

        A distortion that is not monotonic maps two directions to one pixel (OpenCV's
        documentation requires monotonic models); the check unprojects an ``n`` × ``n`` grid
        over the detector and requires every pixel to converge on the near side of any fold,
        and the projection's local Jacobian (pixels per radian across the ray) to keep the sign
        it has at the principal point.
        """
        t = self.check_theta(theta)
        w, h = resolution
        gx, gy = np.meshgrid(np.linspace(-0.5, w - 0.5, n), np.linspace(-0.5, h - 0.5, n))
        xy = np.column_stack([gx.ravel(), gy.ravel()])
        V, ok = self.unproject(xy, t)
        good = ok & np.all(np.isfinite(V), axis=1)
        det = np.full(len(xy), np.nan)
        if good.any():
            Vg = V[good]
            _, E, _ = self.project_with_jacobian(Vg, t)
            a = np.cross(Vg, [0.0, 1.0, 0.0])
            a[np.linalg.norm(a, axis=1) < 1e-9] = [1.0, 0.0, 0.0]
            a /= np.linalg.norm(a, axis=1, keepdims=True)
            b = np.cross(Vg, a)
            Ja = np.einsum("nij,nj->ni", E, a)
            Jb = np.einsum("nij,nj->ni", E, b)
            det[good] = Ja[:, 0] * Jb[:, 1] - Ja[:, 1] * Jb[:, 0]
        _, E0, _ = self.project_with_jacobian(np.array([[0.0, 0.0, 1.0]]), t)
        a0 = np.array([-1.0, 0.0, 0.0])  # cross((0,0,1), (0,1,0))
        b0 = np.cross([0.0, 0.0, 1.0], a0)
        J0a, J0b = E0[0] @ a0, E0[0] @ b0
        sign0 = np.sign(J0a[0] * J0b[1] - J0a[1] * J0b[0])
        with np.errstate(invalid="ignore"):
            bad = ~good | ~(det * sign0 > 0)
        if not bad.any():
            return None
        i = int(np.flatnonzero(bad)[0])
        return (f"camera model {self.name} folds over inside the detector (at pixel "
                f"({xy[i, 0]:.0f}, {xy[i, 1]:.0f}) two directions meet): the distortion is "
                "not monotonic there")


#: The sampling of :meth:`CameraModel.valid_angle`: a fold is found to within this, rad
#: (0.25°; a fold is a region of the field, not a line).
VALID_ANGLE_STEP_RAD = math.radians(0.25)


@functools.lru_cache(maxsize=256)
def _valid_angle(model: CameraModel, theta_bytes: bytes) -> float:
    return model._scan_valid_angle(np.frombuffer(theta_bytes, dtype=float))


def _order(unit: str) -> int:
    """The power of the radial variable a coefficient multiplies, from its unit
    (``px^-2`` -> 2, ``rad^-4`` -> 4, ``px^-1`` -> 1)."""
    if "^-" not in unit:
        return 0
    return int(unit.split("^-")[1])

