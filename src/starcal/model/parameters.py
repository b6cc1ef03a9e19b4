"""Parameters as data (MODEL.md §4): names, units, values, free flags and bounds.

Each problem owns its parameters: a :class:`Parameters` holds its own ``names`` and the
``camera_model`` they belong to.  A lab problem's are :data:`PARAMETER_NAMES` (Brown in mm,
the pixel size, the installation and beam angles, declared here once); a sky problem's are its
camera model's (:mod:`starcal.model.cameras`, pixel units); a lab problem of another camera
model's are that model's followed by the angles (:meth:`Parameters.for_lab_camera`).  Solvers
only ever see the *free* vector: :meth:`Parameters.pack` and :meth:`Parameters.unpack` are the
one place that maps between the two.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Iterable, Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError
from . import camera
from .sensor import Sensor

PARAMETER_NAMES = ("f", "u0", "v0", "q1", "q2", "p1", "p2",
                   "phi1", "phi2", "phi3", "Dx", "Dy", "alpha", "beta")
UNITS = {"f": "mm", "u0": "px", "v0": "px", "q1": "mm^-2", "q2": "mm^-4", "p1": "mm^-1",
         "p2": "mm^-1", "phi1": "rad", "phi2": "rad", "phi3": "rad", "Dx": "mm/px",
         "Dy": "mm/px", "alpha": "rad", "beta": "rad"}
DESCRIPTIONS = {"f": "focal length", "u0": "principal point, column", "v0": "principal point, row",
                "q1": "radial distortion, r^2", "q2": "radial distortion, r^4",
                "p1": "tangential distortion", "p2": "tangential distortion",
                "phi1": "installation angle about x", "phi2": "installation angle about y",
                "phi3": "installation angle about z", "Dx": "pixel width", "Dy": "pixel height",
                "alpha": "beam azimuth", "beta": "beam inclination"}
INDEX = {n: i for i, n in enumerate(PARAMETER_NAMES)}
#: Estimated unless the user says otherwise (MODEL.md §4): the data fix only f/Dx and f/Dy,
#: and the beam angles are strongly correlated with the installation angles (weakly determined).
DEFAULT_FREE = ("f", "u0", "v0", "q1", "q2", "p1", "p2", "phi1", "phi2", "phi3")
#: Index groups, declared here once.  PINHOLE + DISTORTION is what a night-sky fit can estimate
#: (the pixel size only scales f); INTRINSIC is the camera model's argument order
#: (:mod:`.camera`); EXTRINSIC is the turntable set-up's (:mod:`.turntable`).
PINHOLE = ("f", "u0", "v0")
DISTORTION = ("q1", "q2", "p1", "p2")
PIXEL_SIZE = ("Dx", "Dy")
INTRINSIC = camera.INTRINSIC_NAMES  # PINHOLE + DISTORTION + PIXEL_SIZE, beside its kernel
INSTALLATION = ("phi1", "phi2", "phi3")
BEAM = ("alpha", "beta")
EXTRINSIC = INSTALLATION + BEAM

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Parameters:
    """A full parameter set: values, free flags and bounds, in the order of ``names``.

    Attributes
    ----------
    values : ndarray, shape (M,)
        Values in the units of :data:`UNITS` (lab) or of the camera model (sky).
    free : ndarray of bool, shape (M,)
        Which parameters a fit estimates.
    lower, upper : ndarray, shape (M,)
        Bounds (used as the search box of global methods and enforced by every solver).
    names : tuple of str, shape (M,)
        Default :data:`PARAMETER_NAMES` (the lab's 14); a sky problem's: its camera model's; a
        lab problem of another camera model: the model's then :data:`EXTRINSIC`
        (:meth:`for_lab_camera`).
    camera_model : str
        The :mod:`starcal.model.cameras` model whose parameters these are (with the lab's
        names: Brown in mm).
    """

    values: Array
    free: NDArray[np.bool_]
    lower: Array
    upper: Array
    names: tuple[str, ...] = PARAMETER_NAMES
    camera_model: str = "brown"

    def __post_init__(self) -> None:
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "_index_of", {n: i for i, n in enumerate(self.names)})
        for a in ("values", "lower", "upper"):
            arr = np.array(getattr(self, a), dtype=float)
            arr.setflags(write=False)
            object.__setattr__(self, a, arr)
        free = np.array(self.free, dtype=bool)
        free.setflags(write=False)
        object.__setattr__(self, "free", free)
        bad = ~(self.lower <= self.values) | ~(self.values <= self.upper)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            n = self.names[i]
            raise InputError(f"parameter {n} = {self.values[i]:.10g} lies outside its bounds "
                             f"[{self.lower[i]:.10g}, {self.upper[i]:.10g}]")

    # -- construction ---------------------------------------------------------------------
    @classmethod
    def nominal(cls, sensor: Sensor, free: Iterable[str] = DEFAULT_FREE,
                **values: float) -> "Parameters":
        """Design values of ``sensor``: nominal f, principal point at the detector's centre,
        distortion and angles zero; default bounds (see :func:`default_bounds`)."""
        v = np.zeros(len(PARAMETER_NAMES))
        v[INDEX["f"]] = sensor.focal_length_mm
        v[INDEX["u0"]], v[INDEX["v0"]] = sensor.centre_px
        v[INDEX["Dx"]], v[INDEX["Dy"]] = sensor.pixel_size_mm
        lo, hi = default_bounds(sensor)
        p = cls(v, np.zeros(len(v), bool), lo, hi).with_free(free)
        return p.replace(**values) if values else p

    @classmethod
    def for_camera(cls, model, values: Mapping[str, float], bounds: Mapping[str, tuple],
                   free: Iterable[str] = ("f", "u0", "v0")) -> "Parameters":
        """A camera model's parameters (pixel units): ``values`` by name (distortion absent:
        zero), ``bounds`` (lower, upper) of every parameter, the named ones free."""
        theta = model.theta(values)
        lo = np.array([bounds[n][0] for n in model.names], dtype=float)
        hi = np.array([bounds[n][1] for n in model.names], dtype=float)
        p = cls(theta, np.zeros(len(theta), bool), lo, hi, model.names, model.name)
        return p.with_free(free)

    @classmethod
    def for_lab_camera(cls, model, sensor: Sensor, values: Mapping[str, float] | None = None,
                       free: Iterable[str] | None = None) -> "Parameters":
        """A lab problem's parameters for a pixel-unit camera model: the model's names, then
        :data:`EXTRINSIC` (``phi1, phi2, phi3, alpha, beta``, rad).

        Parameters
        ----------
        model : str or CameraModel
            A :data:`starcal.model.cameras.CAMERA_MODELS` model.
        sensor : Sensor
            Nominal values: ``f = focal_length_mm / pixel size`` px (square pixels required),
            the principal point at the detector's centre, distortion and angles 0.
        values : mapping of str to float, optional
            Values by name (the model's pixel units, angles in rad) replacing the nominal
            ones; bounds widen to hold them (as :meth:`from_dict`).
        free : iterable of str, optional
            The free parameters; default the model's and the installation angles (the beam
            angles fixed, as :data:`DEFAULT_FREE`).

        Returns
        -------
        Parameters
            Bounds: the model's :meth:`~starcal.model.cameras.CameraModel.default_bounds` at
            the nominal f for the camera part, :func:`default_bounds` for the angles.

        Raises
        ------
        InputError
            Pixels that are not square; an unknown name.
        """
        from .cameras import get_camera_model

        model = get_camera_model(model)
        dx, dy = sensor.pixel_size_mm
        if dx != dy:
            raise InputError(f"the {model.name} camera model is in pixel units and needs square "
                             f"pixels, but the sensor's are {dx:g} x {dy:g} mm")
        f_px = sensor.focal_length_mm / dx
        cx, cy = sensor.centre_px
        names = model.names + EXTRINSIC
        cam = model.default_bounds(f_px, sensor.resolution_px)
        lo_l, hi_l = default_bounds(sensor)
        lo = np.array([cam[n][0] for n in model.names] + [lo_l[INDEX[n]] for n in EXTRINSIC])
        hi = np.array([cam[n][1] for n in model.names] + [hi_l[INDEX[n]] for n in EXTRINSIC])
        v = np.concatenate([model.theta({"f": f_px, "u0": cx, "v0": cy}),
                            np.zeros(len(EXTRINSIC))])
        index = {n: i for i, n in enumerate(names)}
        for n, x in (values or {}).items():
            if n not in index:
                raise InputError(f"unknown parameter {n!r} of a lab {model.name} calibration; "
                                 f"expected one of {', '.join(names)}")
            i = index[n]
            v[i] = float(x)
            lo[i], hi[i] = min(lo[i], v[i]), max(hi[i], v[i])
        p = cls(v, np.zeros(len(v), bool), lo, hi, names, model.name)
        return p.with_free(model.names + INSTALLATION if free is None else free)

    @classmethod
    def from_dict(cls, sensor: Sensor, values: Mapping[str, float],
                  free: Iterable[str] = DEFAULT_FREE) -> "Parameters":
        """Nominal parameters of ``sensor`` with ``values`` (MODEL.md names) set; bounds widen
        to hold the given values."""
        p = cls.nominal(sensor, free)
        lo, hi, v = p.lower.copy(), p.upper.copy(), p.values.copy()
        for n, x in values.items():
            i = p._index(n)
            v[i] = float(x)
            lo[i], hi[i] = min(lo[i], v[i]), max(hi[i], v[i])
        return cls(v, p.free, lo, hi)

    def replace(self, **values: float) -> "Parameters":
        """A copy with some values changed (by MODEL.md name)."""
        v = self.values.copy()
        for n, x in values.items():
            v[self._index(n)] = float(x)
        return replace(self, values=v)

    def with_free(self, free: Iterable[str]) -> "Parameters":
        """A copy in which exactly the named parameters are free."""
        return replace(self, free=self._mask(free))

    def with_bounds(self, **bounds: tuple[float, float]) -> "Parameters":
        """A copy with new ``(lower, upper)`` bounds for the named parameters."""
        lo, hi = self.lower.copy(), self.upper.copy()
        for n, (a, b) in bounds.items():
            i = self._index(n)
            if not a < b:
                raise InputError(f"bounds of {n}: lower {a!r} must be below upper {b!r}")
            lo[i], hi[i] = a, b
        return replace(self, lower=lo, upper=hi)

    # -- the free vector --------------------------------------------------------------------
    @property
    def free_names(self) -> tuple[str, ...]:
        """Names of the free parameters, in order."""
        return tuple(n for n, f in zip(self.names, self.free) if f)

    @property
    def n_free(self) -> int:
        return int(self.free.sum())

    def pack(self, values: ArrayLike | None = None) -> Array:
        """Free vector (shape ``(P,)``, or ``(..., P)`` for a stack of full vectors)."""
        v = self.values if values is None else np.asarray(values, dtype=float)
        return v[..., self.free].copy()

    def unpack(self, x: ArrayLike) -> Array:
        """Full vector(s) ``(..., M)`` from free vector(s) ``(..., P)``; fixed values filled in."""
        x = np.asarray(x, dtype=float)
        if x.ndim == 1:  # the hot path of every solver step
            full = self.values.copy()
        else:
            full = np.broadcast_to(self.values, x.shape[:-1] + self.values.shape).copy()
        full[..., self.free] = x
        return full

    def with_free_values(self, x: ArrayLike) -> "Parameters":
        """A copy whose free values are ``x``."""
        return replace(self, values=self.unpack(x))

    @property
    def free_bounds(self) -> tuple[Array, Array]:
        """Bounds of the free vector, each shape ``(P,)``."""
        return self.lower[self.free], self.upper[self.free]

    def as_dict(self) -> dict[str, float]:
        """Values by MODEL.md name."""
        return {n: float(v) for n, v in zip(self.names, self.values)}

    def __getitem__(self, name: str) -> float:
        return float(self.values[self._index(name)])

    def __contains__(self, name: object) -> bool:
        return name in self._index_of

    def intrinsics(self) -> tuple[float, ...]:
        """The lab camera model's arguments ``f, u0, v0, q1, q2, p1, p2, Dx, Dy``
        (:data:`INTRINSIC`; a sky parameter set has a pixel size of 1)."""
        if self.camera_model != "brown":
            raise InputError(f"intrinsics() is Brown's; these parameters are of the "
                             f"{self.camera_model} model (use camera() instead)")
        d = {"Dx": 1.0, "Dy": 1.0, **self.as_dict()}
        return tuple(float(d[n]) for n in INTRINSIC)

    def camera(self):
        """The camera model record and its parameter vector in pixel units ``(model, theta)``
        (a lab parameter set in mm: its Brown terms taken to px through its pixel size, which
        must be square)."""
        from .cameras import get_camera_model
        model = get_camera_model(self.camera_model)
        if self.names == model.names:
            return model, self.values.copy()
        if self.names == model.names + EXTRINSIC:  # a lab problem's (for_lab_camera)
            return model, self.values[:model.n_params].copy()
        d = self.as_dict()
        dx, dy = d.get("Dx", 1.0), d.get("Dy", 1.0)
        if dx != dy:
            raise InputError(f"pixels of {dx:g} x {dy:g} mm are not square: the pixel-unit "
                             "camera model needs square pixels")
        scale = {"f": 1 / dx, "u0": 1.0, "v0": 1.0, "q1": dx ** 2, "q2": dx ** 4, "p1": dx,
                 "p2": dx}
        return model, np.array([d[n] * scale[n] for n in model.names])

    def unproject(self, x: ArrayLike, y: ArrayLike) -> tuple[Array, NDArray[np.bool_]]:
        """Unit sensor-frame directions (..., 3) of pixels and the mask of those that
        converged, through these parameters' camera model (Brown: :func:`.camera.unproject`
        with the pixel size, exactly as before models were records)."""
        if self.camera_model == "brown":
            un = camera.unproject(x, y, *self.intrinsics())
            return un.V, np.asarray(un.converged, dtype=bool)
        model, theta = self.camera()
        return model.unproject(np.stack(np.broadcast_arrays(np.asarray(x, float),
                                                            np.asarray(y, float)), -1), theta)

    def project(self, V: ArrayLike) -> tuple[Array, Array]:
        """Pixels ``(x, y)`` of sensor-frame directions ``V`` (..., 3) through the camera
        model (Brown: :func:`.camera.project`; the caller keeps V3 > 0)."""
        if self.camera_model == "brown":
            return camera.project(V, *self.intrinsics())
        model, theta = self.camera()
        xy = model.project(V, theta)
        return xy[..., 0], xy[..., 1]

    # -- names -----------------------------------------------------------------------------
    def _index(self, name: str) -> int:
        try:
            return self._index_of[name]
        except KeyError:
            raise InputError(f"unknown parameter {name!r}; expected one of "
                             f"{', '.join(self.names)}") from None

    def _mask(self, names: Iterable[str]) -> NDArray[np.bool_]:
        m = np.zeros(len(self.names), dtype=bool)
        for n in as_names(names):
            m[self._index(n)] = True
        return m


def default_bounds(sensor: Sensor) -> tuple[Array, Array]:
    """Bounds a user would accept for an unknown sensor.

    f within ±20 % of nominal; the principal point anywhere on the detector; φ1, φ2 within
    ±0.05 rad (about 3°), φ3 over the full circle; the beam angles within the half field of
    view; distortion so that at the detector's full diagonal the radial terms move a point by at
    most 5 % of its radius and the tangential terms by at most 1 % (about 20 times the paper's
    values); the pixel size within ±20 %.
    """
    w, h = sensor.resolution_px
    dx, dy = sensor.pixel_size_mm
    f = sensor.focal_length_mm
    r = sensor.diagonal_mm
    fov = sensor.half_fov_rad
    b = {"f": (0.8 * f, 1.2 * f), "u0": (-0.5, w - 0.5), "v0": (-0.5, h - 0.5),
         "q1": (-0.05 / r**2, 0.05 / r**2), "q2": (-0.05 / r**4, 0.05 / r**4),
         "p1": (-0.01 / r, 0.01 / r), "p2": (-0.01 / r, 0.01 / r),
         "phi1": (-0.05, 0.05), "phi2": (-0.05, 0.05), "phi3": (-math.pi, math.pi),
         "Dx": (0.8 * dx, 1.2 * dx), "Dy": (0.8 * dy, 1.2 * dy),
         "alpha": (-fov, fov), "beta": (-fov, fov)}
    lo = np.array([b[n][0] for n in PARAMETER_NAMES])
    hi = np.array([b[n][1] for n in PARAMETER_NAMES])
    return lo, hi


def as_names(names: str | Iterable[str]) -> tuple[str, ...]:
    """Parameter names from an iterable of them or one string ("q1", or "f,u0,v0"): a string
    is a comma-separated list, not a sequence of one-letter names."""
    if isinstance(names, str):
        return tuple(n.strip() for n in names.split(",") if n.strip())
    return tuple(names)
