"""Parameters as data (MODEL.md §4): names, units, values, free flags and bounds.

The order of :data:`PARAMETER_NAMES` is declared here once; every full parameter vector in
starcal uses it.  Solvers only ever see the *free* vector: :meth:`Parameters.pack` and
:meth:`Parameters.unpack` are the one place that maps between the two.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Iterable, Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError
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
INTRINSIC = PINHOLE + DISTORTION + PIXEL_SIZE
INSTALLATION = ("phi1", "phi2", "phi3")
BEAM = ("alpha", "beta")
EXTRINSIC = INSTALLATION + BEAM

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Parameters:
    """A full parameter set: values, free flags and bounds, in :data:`PARAMETER_NAMES` order.

    Attributes
    ----------
    values : ndarray, shape (14,)
        Values in the units of :data:`UNITS`.
    free : ndarray of bool, shape (14,)
        Which parameters a fit estimates.
    lower, upper : ndarray, shape (14,)
        Bounds (used as the search box of global methods and enforced by every solver).
    """

    values: Array
    free: NDArray[np.bool_]
    lower: Array
    upper: Array
    names: tuple[str, ...] = field(default=PARAMETER_NAMES, init=False)

    def __post_init__(self) -> None:
        for a in ("values", "lower", "upper"):
            arr = np.array(getattr(self, a), dtype=float)
            arr.setflags(write=False)
            object.__setattr__(self, a, arr)
        free = np.array(self.free, dtype=bool)
        free.setflags(write=False)
        object.__setattr__(self, "free", free)
        bad = ~(self.lower <= self.values) | ~(self.values <= self.upper)
        if bad.any():
            n = PARAMETER_NAMES[int(np.flatnonzero(bad)[0])]
            i = INDEX[n]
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
        p = cls(v, _mask(free), lo, hi)
        return p.replace(**values) if values else p

    @classmethod
    def from_dict(cls, sensor: Sensor, values: Mapping[str, float],
                  free: Iterable[str] = DEFAULT_FREE) -> "Parameters":
        """Nominal parameters of ``sensor`` with ``values`` (MODEL.md names) set; bounds widen
        to hold the given values."""
        p = cls.nominal(sensor, free)
        lo, hi, v = p.lower.copy(), p.upper.copy(), p.values.copy()
        for n, x in values.items():
            i = _index(n)
            v[i] = float(x)
            lo[i], hi[i] = min(lo[i], v[i]), max(hi[i], v[i])
        return cls(v, p.free, lo, hi)

    def replace(self, **values: float) -> "Parameters":
        """A copy with some values changed (by MODEL.md name)."""
        v = self.values.copy()
        for n, x in values.items():
            v[_index(n)] = float(x)
        return replace(self, values=v)

    def with_free(self, free: Iterable[str]) -> "Parameters":
        """A copy in which exactly the named parameters are free."""
        return replace(self, free=_mask(free))

    def with_bounds(self, **bounds: tuple[float, float]) -> "Parameters":
        """A copy with new ``(lower, upper)`` bounds for the named parameters."""
        lo, hi = self.lower.copy(), self.upper.copy()
        for n, (a, b) in bounds.items():
            i = _index(n)
            if not a < b:
                raise InputError(f"bounds of {n}: lower {a!r} must be below upper {b!r}")
            lo[i], hi[i] = a, b
        return replace(self, lower=lo, upper=hi)

    # -- the free vector --------------------------------------------------------------------
    @property
    def free_names(self) -> tuple[str, ...]:
        """Names of the free parameters, in order."""
        return tuple(n for n, f in zip(PARAMETER_NAMES, self.free) if f)

    @property
    def n_free(self) -> int:
        return int(self.free.sum())

    def pack(self, values: ArrayLike | None = None) -> Array:
        """Free vector (shape ``(P,)``, or ``(..., P)`` for a stack of full vectors)."""
        v = self.values if values is None else np.asarray(values, dtype=float)
        return v[..., self.free].copy()

    def unpack(self, x: ArrayLike) -> Array:
        """Full vector(s) ``(..., 14)`` from free vector(s) ``(..., P)``; fixed values filled in."""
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
        return {n: float(v) for n, v in zip(PARAMETER_NAMES, self.values)}

    def __getitem__(self, name: str) -> float:
        return float(self.values[_index(name)])

    def intrinsics(self) -> tuple[float, ...]:
        """The camera model's arguments ``f, u0, v0, q1, q2, p1, p2, Dx, Dy`` (:data:`INTRINSIC`)."""
        return tuple(float(self.values[INDEX[n]]) for n in INTRINSIC)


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


def _index(name: str) -> int:
    try:
        return INDEX[name]
    except KeyError:
        raise InputError(f"unknown parameter {name!r}; expected one of "
                         f"{', '.join(PARAMETER_NAMES)}") from None


def as_names(names: str | Iterable[str]) -> tuple[str, ...]:
    """Parameter names from an iterable of them or one string ("q1", or "f,u0,v0"): a string
    is a comma-separated list, not a sequence of one-letter names."""
    if isinstance(names, str):
        return tuple(n.strip() for n in names.split(",") if n.strip())
    return tuple(names)


def _mask(names: Iterable[str]) -> NDArray[np.bool_]:
    m = np.zeros(len(PARAMETER_NAMES), dtype=bool)
    for n in as_names(names):
        m[_index(n)] = True
    return m
