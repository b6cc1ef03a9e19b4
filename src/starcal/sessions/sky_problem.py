"""Night-sky sessions: one camera on several nights (each a set of images, optionally at a
known temperature), its parameters shared or polynomial in temperature.

One :class:`~starcal.sky.problem.SkyProblem` per session (its matches, its attitudes) is bound
through one free vector ``[shared intrinsics, thermal coefficients, w_0, ..., w_{K-1}]`` (the
attitudes of every image, session after session): session ``s``'s intrinsics are
``A_s θ`` (:func:`~starcal.sessions.problem.thermal_matrix`), its attitudes its own.  Every
star depends on the shared parameters and its image's attitude only, so the block layout is
the sky's (one block of 3 per image) and LM eliminates the attitudes as in one night's fit.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError
from ..model.parameters import Parameters
from ..model.sensor import Sensor
from ..sky.data import SkyMatches
from ..sky.details import SkyDetails
from ..sky.problem import LM_DAMPING, SkyProblem
from ..solvers.problem import BlockLayout, dense_from_blocks, inf_where_nan
from ..solvers.schur import block_covariance
from .details import SessionsDetails, SkySessionsDetails
from .problem import (reference_temperature, thermal_half_widths, thermal_matrix,
                      thermal_terms, thermal_units)
from .data import thermal_name

Array = NDArray[np.float64]


@dataclass(frozen=True)
class SkySession:
    """One night of one camera: its matches (apparent places applied, where known) and the
    camera's temperature, deg C (None where unknown)."""

    name: str
    matches: SkyMatches
    temperature_c: float | None = None


def combined_matches(sessions: Sequence[SkySession]) -> SkyMatches:
    """Every session's stars in one :class:`SkyMatches` (images named ``session/image``, in
    session order; catalogue places: each session keeps its apparent ones)."""
    cat = lambda a: (None if any(getattr(s.matches, a) is None for s in sessions)  # noqa: E731
                     else np.concatenate([getattr(s.matches, a) for s in sessions]))
    offs = np.cumsum([0] + [s.matches.n_images for s in sessions])
    names = tuple(f"{s.name}/{n}" for s in sessions for n in s.matches.names)
    times = (None if any(s.matches.time_utc is None for s in sessions)
             else tuple(t for s in sessions for t in s.matches.time_utc))
    files = tuple(f for s in sessions
                  for f in (s.matches.files or (s.matches.source,) * s.matches.n_images))
    res = {s.matches.resolution_px for s in sessions} - {None}
    return SkyMatches(np.concatenate([s.matches.image + offs[k] for k, s in enumerate(sessions)]),
                      names, cat("x"), cat("y"), cat("ra"), cat("dec"), cat("mag"),
                      res.pop() if len(res) == 1 else None,
                      ", ".join(s.matches.source for s in sessions), cat("rows"), cat("sigma"),
                      cat("match_weight"), files, times)


class SkySessionsProblem:
    """Night-sky sessions of one camera: weighted residuals ``(x̂ − x) w``, px.

    Parameters
    ----------
    sessions : sequence of SkySession
    parameters : Parameters
        The camera model's (pixel units) start, free flags and bounds.
    R0 : array_like, shape (K, 3, 3)
        Every image's starting attitude, in session order.
    weights : array_like, shape (N,), optional
    sensor : Sensor
    thermal : mapping of str -> int, optional
    reference_temperature_c : float, optional
        Default the mean of the sessions' temperatures.
    """

    kind = "sessions"

    def __init__(self, sessions: Sequence[SkySession], parameters: Parameters, R0: ArrayLike,
                 weights: ArrayLike | None = None, *, sensor: Sensor,
                 thermal: Mapping[str, int] | None = None,
                 reference_temperature_c: float | None = None):
        sessions = tuple(sessions)
        frames = {s.matches.frame for s in sessions}
        if len(frames) > 1:
            raise InputError("the sessions' star places are in different frames ("
                             + ", ".join(sorted(frames)) + "): give every session times and "
                             "the site, or none")
        self.sessions = sessions
        self.thermal = dict(thermal or {})
        temps = [s.temperature_c for s in sessions]
        T0 = reference_temperature(temps, self.thermal, reference_temperature_c)
        self.reference_temperature_c = T0
        self.data = combined_matches(sessions)
        self.parameters = parameters
        shared = parameters.free_names
        terms = thermal_terms(shared, self.thermal)
        self.extra_names = tuple(thermal_name(n, d) for n, d in terms)
        self.n_shared = len(shared) + len(self.extra_names)
        n = len(self.data)
        self.n_points, self.n_residuals = n, 2 * n
        w = np.ones(n) if weights is None else np.asarray(weights, dtype=float)
        self.weights = w
        R0 = np.asarray(R0, dtype=float).reshape(-1, 3, 3)
        ks = np.cumsum([0] + [s.matches.n_images for s in sessions])
        ns = np.cumsum([0] + [len(s.matches) for s in sessions])
        self._k, self._n = ks, ns
        # A member's intrinsics are A_s θ: a thermal slope may carry one past the camera's box
        # at a far temperature; the box is the shared vector's (self.lower/upper), not theirs.
        free_box = parameters.with_bounds(**{n: (-np.inf, np.inf) for n in parameters.names})
        self.members = [SkyProblem(s.matches, free_box, R0[ks[j]:ks[j + 1]],
                                   w[ns[j]:ns[j + 1]], sensor=sensor)
                        for j, s in enumerate(sessions)]
        self.sensor = sensor
        m0 = self.members[0]
        units = dict(m0.units)
        self.units = {**units, **thermal_units(units, terms)}
        self._A = [thermal_matrix(shared, shared, self.extra_names, self.thermal,
                                  0.0 if T0 is None or t is None else t - T0) for t in temps]
        K = int(ks[-1])
        self.n_images = K
        self.n_free = self.n_shared + 3 * K
        self.free_names = shared + self.extra_names + tuple(
            f"w{k}_{a}" for k in range(K) for a in "xyz")
        lo, hi = parameters.free_bounds
        tlo = -thermal_half_widths(terms, shared, lo, hi, temps, T0)
        att = np.concatenate([mem.lower[mem.n_calibration:] for mem in self.members])
        self.lower = np.concatenate([lo, tlo, att])
        self.upper = np.concatenate([hi, -tlo, -att])
        self.scales = self.upper - self.lower
        self.positions = self.data.xy
        self.groups = self.data.image
        self.block_layout = BlockLayout(self.n_shared, 3, self.data.image, K)
        self.lm_damping = LM_DAMPING
        self._rows = [np.concatenate([np.arange(ns[j], ns[j + 1]),
                                      n + np.arange(ns[j], ns[j + 1])])
                      for j in range(len(sessions))]

    def x0(self) -> Array:
        return np.concatenate([self.parameters.pack(), np.zeros(len(self.extra_names)),
                               np.zeros(3 * self.n_images)])

    def member_x(self, x: ArrayLike, j: int) -> Array:
        """Session ``j``'s own free vector: its intrinsics at its temperature, its attitudes."""
        x = np.asarray(x, dtype=float)
        k0, k1 = self._k[j], self._k[j + 1]
        return np.concatenate([self._A[j] @ x[:self.n_shared],
                               x[self.n_shared + 3 * k0: self.n_shared + 3 * k1]])

    def extra_values(self, x: ArrayLike) -> dict[str, float]:
        p_c = self.parameters.n_free
        return dict(zip(self.extra_names, map(float, np.asarray(x)[p_c:self.n_shared])))

    def residuals(self, x: ArrayLike) -> Array:
        out = np.empty(self.n_residuals)
        for j, mem in enumerate(self.members):
            out[self._rows[j]] = mem.residuals(self.member_x(x, j))
        return inf_where_nan(out)

    def residuals_and_blocks(self, x: ArrayLike) -> tuple[Array, Array, Array]:
        r = np.empty(self.n_residuals)
        Js = np.empty((self.n_residuals, self.n_shared))
        Jb = np.empty((self.n_residuals, 3))
        for j, mem in enumerate(self.members):
            rj, Jsj, Jbj = mem.residuals_and_blocks(self.member_x(x, j))
            rows = self._rows[j]
            r[rows], Js[rows], Jb[rows] = rj, Jsj @ self._A[j], Jbj
        return inf_where_nan(r), Js, Jb

    def residuals_and_jacobian(self, x: ArrayLike) -> tuple[Array, Array]:
        r, Js, Jb = self.residuals_and_blocks(x)
        return r, dense_from_blocks(Js, Jb, self.data.image, self.n_images)

    def residuals_batch(self, X: ArrayLike) -> Array:
        return np.stack([self.residuals(x) for x in np.atleast_2d(np.asarray(X, float))])

    def pixel_residuals(self, x: ArrayLike) -> Array:
        return np.concatenate([mem.pixel_residuals(self.member_x(x, j))
                               for j, mem in enumerate(self.members)])

    def directions(self, x: ArrayLike) -> Array:
        return np.concatenate([mem.directions(self.member_x(x, j))
                               for j, mem in enumerate(self.members)])

    def angular_errors(self, x: ArrayLike) -> Array:
        """Each star's angle (arcsec) between its model direction and its centroid unprojected
        through its own night's camera (at its temperature), shape (N,)."""
        from ..core.result import angular_errors

        out = []
        for j, mem in enumerate(self.members):
            xj = self.member_x(x, j)
            cam = mem.parameters.with_free_values(xj[:mem.n_intrinsic])
            out.append(angular_errors(mem.data.x, mem.data.y, cam, mem.directions(xj)))
        return np.concatenate(out)

    def covariance(self, x, s2: float, warnings: list[str], *, keep=None,
                   jac=None) -> tuple[Array, Array]:
        """From the reduced system: the shared block (intrinsics, thermal coefficients) and
        the attitudes' standard errors (rad)."""
        r, Js, Jb = self.residuals_and_blocks(x)
        cov, sd = block_covariance(r, Js, Jb, self.data.image, self.n_images, s2,
                                   self.free_names[:self.n_shared], warnings, keep=keep)
        return cov, sd.reshape(-1)

    def details(self, x, nuisance_sd, residuals, angles_arcsec) -> SkySessionsDetails:
        """Every image's attitude and figures (one SkyDetails over all sessions), and each
        session's temperature, images, stars and RMS."""
        parts = []
        for j, mem in enumerate(self.members):
            n0, n1, k0, k1 = self._n[j], self._n[j + 1], self._k[j], self._k[j + 1]
            parts.append(mem.details(self.member_x(x, j), nuisance_sd[3 * k0:3 * k1],
                                     residuals[n0:n1], angles_arcsec[n0:n1]))
        cat = lambda a: (None if any(getattr(p, a) is None for p in parts)  # noqa: E731
                         else np.concatenate([getattr(p, a) for p in parts]))
        sky = SkyDetails(self.data.names, cat("stars_per_image"), cat("attitudes"),
                         cat("attitude_stderr_arcsec"), cat("image_rms_px"),
                         cat("image_rms_arcsec"), parts[0].frame, cat("boresight_radec"),
                         cat("boresight_altaz"), parts[0].apparent, None)
        res = np.asarray(residuals)
        S = len(self.sessions)
        rms = np.array([np.sqrt(np.mean(np.sum(res[self._n[j]:self._n[j + 1]] ** 2, axis=1)))
                        for j in range(S)])
        ses = SessionsDetails(tuple(s.name for s in self.sessions),
                              tuple(s.temperature_c for s in self.sessions),
                              np.diff(self._n), rms, (), np.zeros((S, 0)), np.zeros((S, 0)),
                              self.reference_temperature_c, dict(self.thermal))
        return SkySessionsDetails(sky, ses, tuple(np.diff(self._k)))

    def likely_causes(self, result) -> tuple[str, ...]:
        return ()


__all__ = ["SkySession", "SkySessionsProblem", "combined_matches"]
