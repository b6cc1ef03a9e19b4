"""``--refraction fit``: atmospheric refraction as unknowns of the sky fit (no times or site).

A star of unit direction ``s`` (catalogue J2000, or GCRS-apparent where the date is known) is
seen displaced towards the zenith ``Z`` (a unit vector in the same frame, shared by the images
of one group, i.e. taken together) by the angle ``δ`` with

    tan δ = R tan z,     cos z = c = s·Z,

the first term of the usual refraction law ``δ = A tan z + B tan³ z``.  The displaced direction
is, exactly,

    V = s + R t,    t = Z / c − s,

because ``t`` is perpendicular to ``s`` with length ``tan z`` in the plane of ``s`` and ``Z``
(``V`` is not unit; the projection divides by ``V3``).  ``R`` is in rad inside (reported in
arcsec); ``Z = (cos δz cos αz, cos δz sin αz, sin δz)``, where ``αz`` is the local sidereal
time and ``δz`` the site's latitude (in the axes of the directions).  Each image's attitude
then maps ``V`` to the sensor as for the plain problem.

Why only ``R``: over altitudes 25–70° the two-term law with ERFA's coefficients (A = 58.2″,
B = −0.065″ at 1013 hPa, 10 °C) differs from ``R tan z`` with a fitted ``R`` by 0.006 px on the
real camera's 5114 px focal length, while ``B`` free is undetermined (stderr 7″ on simulated
ground images, 50″ for R on the five real images); measured in the research prototype.

Jacobian: ``dV/dR = t``; ``dV/dZ = R (I / c − Z sᵀ / c²)``; ``dZ/dαz = (−cos δz sin αz,
cos δz cos αz, 0)``, ``dZ/dδz = (−sin δz cos αz, −sin δz sin αz, cos δz)``.  A star within
:data:`MIN_COS_Z` of the horizon or below it has no direction (its residual is infinite).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..metrics import ARCSEC_PER_RAD
from .data import radec_to_vector

Array = NDArray[np.float64]

#: Smallest cos z accepted (zenith distance below 87.1°): closer to the horizon ``R tan z``
#: is far from any real refraction law.
MIN_COS_Z = 0.05
#: Bound on the refraction constant, rad (600 arcsec: ten times the standard atmosphere's).
MAX_CONSTANT_RAD = 600.0 / ARCSEC_PER_RAD
#: The start of R in a search for the zenith, rad (about the standard atmosphere's 58″).
START_CONSTANT_RAD = 60.0 / ARCSEC_PER_RAD
#: :meth:`Refraction.undo` answers with directions whose refracted direction is within this
#: angle of the given one, rad (2e-7 arcsec) ...
UNDO_TOLERANCE_RAD = 1e-12
#: ... in at most this many Newton steps (3 suffice for the standard atmosphere).
UNDO_MAX_ITER = 20


#: The zenith's unit vector (..., 3) of its right ascension and declination (rad).
zenith_vector = radec_to_vector


@dataclass(frozen=True)
class Refraction:
    """Refraction towards a zenith, per group of images: the extra unknowns of a sky fit.

    Attributes
    ----------
    constant_rad : float
        R, rad (the refraction at 45° zenith distance).
    zenith : ndarray, shape (G, 2)
        Right ascension and declination (rad) of each group's zenith, in the frame of the
        star directions.
    group : ndarray of int, shape (K,)
        Each image's group.
    free : bool
        Fitted (the extra parameters of the problem) or held at these values (predicting
        held-out images with a trained refraction).
    """

    constant_rad: float
    zenith: Array
    group: NDArray[np.int64]
    free: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "zenith", np.asarray(self.zenith, dtype=float).reshape(-1, 2))
        object.__setattr__(self, "group", np.asarray(self.group, dtype=np.int64))

    @property
    def n_groups(self) -> int:
        return self.zenith.shape[0]

    @property
    def n_free(self) -> int:
        """Extra free parameters: R and two per zenith (0 when held)."""
        return 1 + 2 * self.n_groups if self.free else 0

    def names(self) -> tuple[str, ...]:
        """Names of the extra parameters (as reported)."""
        if not self.free:
            return ()
        z = (("zenith_ra", "zenith_dec") if self.n_groups == 1 else
             tuple(n for g in range(self.n_groups) for n in (f"zenith_ra_{g}", f"zenith_dec_{g}")))
        return ("refraction",) + z

    @staticmethod
    def units(names) -> dict[str, str]:
        """The reported unit of each extra parameter."""
        return {n: "arcsec" if n == "refraction" else "deg" for n in names}

    def pack(self) -> Array:
        """The extra free vector ``[R, αz_0, δz_0, ...]`` (rad)."""
        return np.concatenate([[self.constant_rad], self.zenith.reshape(-1)]) if self.free \
            else np.zeros(0)

    def with_values(self, q: ArrayLike) -> "Refraction":
        """A copy with the extra free vector ``q`` (rad)."""
        if not self.free:
            return self
        q = np.asarray(q, dtype=float)
        return replace(self, constant_rad=float(q[0]), zenith=q[1:].reshape(-1, 2))

    def held(self) -> "Refraction":
        """The same values, not fitted."""
        return replace(self, free=False)

    def as_start(self) -> "Refraction":
        """The same values as the start of a fit (free)."""
        return replace(self, free=True)

    def for_images(self, images: ArrayLike) -> "Refraction":
        """The refraction of a subset of the images (their indices, in order)."""
        return replace(self, group=self.group[np.asarray(images, dtype=np.int64)])

    def bounds(self) -> tuple[Array, Array]:
        """Bounds of the extra free vector: R within ±600″; αz over ±2 turns (no wrap in a
        fit), δz within ±90°."""
        G = self.n_groups
        lo = np.concatenate([[-MAX_CONSTANT_RAD], np.tile([-4 * math.pi, -math.pi / 2], G)])
        hi = np.concatenate([[MAX_CONSTANT_RAD], np.tile([4 * math.pi, math.pi / 2], G)])
        return lo, hi

    def reported(self) -> dict[str, float]:
        """Values by :meth:`names`, in arcsec and deg (RA in [0, 360))."""
        if not self.free:
            return {}
        out = {"refraction": self.constant_rad * ARCSEC_PER_RAD}
        for n, (a, d) in zip(self.names()[1::2], self.zenith):
            out[n] = math.degrees(a) % 360.0
            out[n.replace("_ra", "_dec")] = math.degrees(d)
        return out

    def factors(self) -> Array:
        """Reported unit per internal unit of each extra parameter (arcsec/rad, deg/rad)."""
        return np.concatenate([[ARCSEC_PER_RAD], np.full(2 * self.n_groups, 180.0 / math.pi)]) \
            if self.free else np.zeros(0)

    def directions(self, s: Array, image: NDArray[np.int64],
                   want_jac: bool) -> tuple[Array, Array | None]:
        """Refracted directions ``V`` (N, 3) of unit directions ``s`` and, with ``want_jac``,
        their derivatives (N, 3, 1 + 2G) with respect to ``[R, αz_0, δz_0, ...]``.

        A star too near the horizon (``cos z <= MIN_COS_Z``) gets ``V = 0`` (no direction).
        """
        za, zd = self.zenith[:, 0], self.zenith[:, 1]
        Zg = zenith_vector(za, zd)
        gi = self.group[image]
        Z = Zg[gi]
        c = np.einsum("ij,ij->i", s, Z)
        bad = ~(c > MIN_COS_Z)
        c = np.where(bad, 1.0, c)
        t = Z / c[:, None] - s
        R = self.constant_rad
        V = s + R * t
        V[bad] = 0.0
        if not want_jac:
            return V, None
        n, G = len(s), self.n_groups
        dS = np.zeros((n, 3, 1 + 2 * G))
        dS[:, :, 0] = t
        # dV/dZ = R (I / c − Z sᵀ / c²), applied to dZ/dαz and dZ/dδz of the star's group.
        dZa = np.stack([-np.cos(zd) * np.sin(za), np.cos(zd) * np.cos(za), np.zeros(G)], -1)[gi]
        dZd = np.stack([-np.sin(zd) * np.cos(za), -np.sin(zd) * np.sin(za), np.cos(zd)], -1)[gi]
        rows = np.arange(n)
        for col, dZ in ((1 + 2 * gi, dZa), (2 + 2 * gi, dZd)):
            sd = np.einsum("ij,ij->i", s, dZ)
            dS[rows, :, col] = R * (dZ / c[:, None] - Z * (sd / (c * c))[:, None])
        dS[bad] = 0.0
        return V, dS

    def undo(self, d: ArrayLike, image: ArrayLike, *, tol: float = UNDO_TOLERANCE_RAD,
             max_iter: int = UNDO_MAX_ITER) -> Array:
        """The unrefracted unit directions ``s`` whose refracted direction is along ``d``.

        The inverse of :meth:`directions`: ``s`` lies in the plane of ``d`` and the zenith
        ``Z``, ``s = cos z Z + sin z ĥ`` (``ĥ`` the unit horizontal part of ``d``), with ``z``
        the root of ``z − atan(R tan z) = z'`` (``z'`` the zenith distance of ``d``), found
        by Newton's method from ``z = z'`` (quadratic: 3 steps for the standard atmosphere).
        The answer is then checked against :meth:`directions` itself: its refracted
        direction lies within ``tol`` (rad) of ``d``.

        Parameters
        ----------
        d : array_like, shape (N, 3)
            Refracted (observed) directions, in the frame of the star directions; any length.
        image : array_like of int, shape (N,)
            Each direction's image (for its group's zenith).
        tol : float
            Largest angle (rad) between ``d`` and the refracted direction of the answer.
        max_iter : int
            Newton steps at most.

        Returns
        -------
        ndarray, shape (N, 3)
            Unit vectors.

        Raises
        ------
        ValueError
            A direction whose unrefracted one lies within :data:`MIN_COS_Z` of its zenith's
            horizon or below it (the model does not hold there), or no convergence.
        """
        d = np.asarray(d, dtype=float)
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        image = np.asarray(image, dtype=np.int64)
        Z = zenith_vector(self.zenith[:, 0], self.zenith[:, 1])[self.group[image]]
        c = np.clip(np.einsum("ij,ij->i", d, Z), -1.0, 1.0)
        low = ("a direction lies less than "
               f"{90 - math.degrees(math.acos(MIN_COS_Z)):.1f} deg above the fitted zenith's "
               "horizon (or below it), where the refraction model R tan z does not hold")
        if not np.all(c > MIN_COS_Z):
            raise ValueError(low)
        h = d - c[:, None] * Z
        hn = np.linalg.norm(h, axis=1)
        h = np.divide(h, hn[:, None], out=np.zeros_like(h), where=hn[:, None] > 0)
        zp = np.arctan2(hn, c)
        R = self.constant_rad
        z = zp.copy()
        for _ in range(max_iter):
            tz = np.tan(z)
            step = (z - np.arctan(R * tz) - zp) / (1.0 - R * (1 + tz * tz) / (1 + (R * tz) ** 2))
            z = np.clip(z - step, 0.0, math.pi / 2)
            if np.all(np.abs(step) < 0.01 * tol):
                break
        s = np.cos(z)[:, None] * Z + np.sin(z)[:, None] * np.where(hn[:, None] > 0, h, 0.0)
        s /= np.linalg.norm(s, axis=1, keepdims=True)
        V, _ = self.directions(s, image, False)
        norm = np.linalg.norm(V, axis=1, keepdims=True)
        if not np.all(norm > 0):
            raise ValueError(low)
        worst = float(np.linalg.norm(d - V / norm, axis=1).max())
        if not worst < tol:
            raise ValueError(f"undoing the refraction did not converge in {max_iter} Newton "
                             f"steps ({worst:.2g} rad left)")
        return s


def fibonacci_sphere(n: int) -> Array:
    """``n`` nearly uniform unit vectors, shape (n, 3): the zenith search's candidates."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = math.pi * (3 - math.sqrt(5)) * i
    r = np.sqrt(1 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


__all__ = ["MIN_COS_Z", "Refraction", "UNDO_MAX_ITER", "UNDO_TOLERANCE_RAD", "fibonacci_sphere",
           "zenith_vector"]
