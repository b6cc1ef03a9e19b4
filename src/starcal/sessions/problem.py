"""Several sessions of one camera in one fit: shared, per-session and thermal parameters.

Each session ``s`` is a lab problem of its own (:func:`starcal.lab.camera_problem.lab_problem`:
its data, its installation angles); the sessions problem binds them through one free vector

    ``[shared camera parameters (p_c), thermal coefficients (p_t), block_0 (m), ..., block_{S-1}]``

where each parameter of the camera is declared once as

- *shared*: one value for every session;
- *thermal* of degree ``d``: ``p(T) = p(T0) + c1 (T − T0) + ... + cd (T − T0)^d``, with
  ``p(T0)`` among the shared parameters and ``c1 .. cd`` the thermal coefficients
  (``f_dT1``, ``f_dT2``, in the parameter's unit per deg C, per deg C², ...);
- *per session*: one value in every session's block;

and the installation angles are always per session (a remount moves them).  Session ``s``'s
own free vector is linear in the free vector, ``x_s = A_s θ + B_s b_s``, so its Jacobian is
the member's times ``A_s`` and ``B_s``.  Every point depends on the shared parameters and its
session's block only: the problem declares a :class:`~starcal.solvers.problem.BlockLayout`, so
LM eliminates the session blocks by the Schur complement as the sky fit does its attitudes,
and the covariance of the shared parameters comes from the reduced system
(:func:`starcal.solvers.schur.block_covariance`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..lab.camera_problem import lab_problem
from ..model.parameters import INSTALLATION, Parameters
from ..model.sensor import Sensor
from ..solvers.problem import BlockLayout, dense_from_blocks, inf_where_nan
from ..solvers.schur import block_covariance
from .data import SessionsData, thermal_name
from .details import SessionsDetails

Array = NDArray[np.float64]


def thermal_matrix(order: Sequence[str], shared: Sequence[str], extra_names: Sequence[str],
                   thermal: Mapping[str, int], dT: float) -> Array:
    """The rows of a session's camera parameters ``order`` in the shared vector
    ``[shared, extra_names (thermal coefficients)]`` at ``dT = T − T0``: 1 at the parameter,
    ``dT^d`` at its degree-d coefficient; zero rows for names not shared (a session's own).

    Returns
    -------
    ndarray, shape (len(order), len(shared) + len(extra_names))
    """
    p_c = len(shared)
    A = np.zeros((len(order), p_c + len(extra_names)))
    for i, n in enumerate(order):
        if n not in shared:
            continue
        A[i, list(shared).index(n)] = 1.0
        for d in range(1, thermal.get(n, 0) + 1):
            A[i, p_c + list(extra_names).index(thermal_name(n, d))] = dT ** d
    return A


def thermal_terms(shared: Sequence[str], thermal: Mapping[str, int]) -> tuple[tuple[str, int], ...]:
    """Each thermal coefficient as (parameter, degree), in the shared parameters' order."""
    return tuple((n, d) for n in shared if n in thermal for d in range(1, thermal[n] + 1))


def reference_temperature(temperatures: Sequence[float | None], thermal: Mapping[str, int],
                          given: float | None = None) -> float | None:
    """``T0``: ``given``, else the sessions' mean temperature where a parameter is thermal."""
    if given is not None or not thermal:
        return None if given is None else float(given)
    return float(np.mean(temperatures))


def thermal_units(units: Mapping[str, str], terms) -> dict[str, str]:
    """The unit of each coefficient of ``terms``: the parameter's per deg C (per deg C²...)."""
    return {thermal_name(n, d): f"{units[n]}/degC" + (f"^{d}" if d > 1 else "")
            for n, d in terms}


def thermal_half_widths(terms, shared: Sequence[str], lower: Array, upper: Array,
                        temperatures: Sequence[float | None], T0: float | None) -> Array:
    """The box of each coefficient, ± this: enough to move its parameter across the camera's
    box (``lower``, ``upper`` of ``shared``) over the sessions' temperature span."""
    span = max((abs(t - T0) for t in temperatures if t is not None and T0 is not None),
               default=1.0) or 1.0
    width = dict(zip(shared, np.asarray(upper) - np.asarray(lower)))
    return np.array([width[n] / span ** d for n, d in terms], dtype=float)


class SessionsProblem:
    """Sessions of turntable data and one camera: weighted residuals ``(x̂ − x) w``, px.

    Parameters
    ----------
    data : SessionsData
    parameters : Parameters
        The camera's start values, free flags and bounds (a lab set: Brown in mm, or another
        camera model's with the angles); its free installation angles are fitted per session.
    weights : array_like, shape (N,), optional
        Per-position weights, in the sessions' order.
    sensor : Sensor, optional
    thermal : mapping of str -> int, optional
        Parameters linear (1), quadratic (2), ... in temperature; each session then needs a
        temperature.
    per_session : sequence of str, optional
        Free camera parameters fitted in every session on its own.
    reference_temperature_c : float, optional
        ``T0`` of the thermal polynomials; default the mean of the sessions' temperatures.
    """

    kind = "sessions"

    def __init__(self, data: SessionsData, parameters: Parameters,
                 weights: ArrayLike | None = None, *, sensor: Sensor | None = None,
                 thermal: Mapping[str, int] | None = None, per_session: Sequence[str] = (),
                 reference_temperature_c: float | None = None):
        self.data = data
        thermal = dict(thermal or {})
        self.thermal = thermal
        self.per_session = tuple(per_session)
        free = parameters.free_names
        self.block_names = tuple(n for n in free if n in INSTALLATION or n in self.per_session)
        shared = tuple(n for n in free if n not in self.block_names)
        # The runner reads the shared camera parameters as this Parameters' free ones.
        self.parameters = parameters.with_free(shared)
        temps = data.temperatures
        T0 = reference_temperature(temps, thermal, reference_temperature_c)
        self.reference_temperature_c = T0
        terms = thermal_terms(shared, thermal)
        self.extra_names = tuple(thermal_name(n, d) for n, d in terms)
        S = data.n_sessions
        self.n_sessions = S
        offs = data.offsets
        self.n_points = len(data)
        self.n_residuals = 2 * self.n_points
        w = np.ones(self.n_points) if weights is None else np.asarray(weights, dtype=float)
        self.weights = w
        # One member problem per session, its free vector the shared and block names.
        member_params = parameters.with_free(shared + self.block_names)
        # A member's camera is A_s θ: a thermal slope may carry it past the camera's box at a
        # far temperature; the box is the shared vector's (self.lower/upper), not theirs.
        box = member_params
        member_params = member_params.with_bounds(
            **{n: (-np.inf, np.inf) for n in member_params.names if n not in self.block_names})
        self.members = [lab_problem(s.data, member_params, w[offs[k]:offs[k + 1]],
                                    sensor=sensor)
                        for k, s in enumerate(data.sessions)]
        self.sensor = self.members[0].sensor
        units = dict(self.members[0].units)
        self.units = {**{n: u for n, u in units.items()
                         if n not in self.block_names and n not in INSTALLATION},
                      **thermal_units(units, terms)}
        self.camera_model = parameters.camera_model
        p_c, p_t, m = len(shared), len(self.extra_names), len(self.block_names)
        self.n_shared = p_c + p_t
        self.block_size = m
        self.n_free = self.n_shared + m * S
        self.free_names = shared + self.extra_names + tuple(
            f"{data.names[k]}:{n}" for k in range(S) for n in self.block_names)
        # x_s = A_s θ + B_s b_s (member free order: shared then block names, parameters' order).
        order = member_params.free_names
        self._A, self._B = [], []
        for k in range(S):
            dT = 0.0 if T0 is None or temps[k] is None else temps[k] - T0
            self._A.append(thermal_matrix(order, shared, self.extra_names, thermal, dT))
            B = np.zeros((len(order), m))
            for i, n in enumerate(order):
                if n in self.block_names:
                    B[i, self.block_names.index(n)] = 1.0
            self._B.append(B)
        # Bounds: the camera's; a thermal coefficient may move its parameter across its box
        # over the sessions' temperature span; the blocks' from the member parameters.
        lo, hi = self.parameters.free_bounds
        tlo = -thermal_half_widths(terms, shared, lo, hi, temps, T0)
        blo, bhi = box.free_bounds
        bi = [order.index(n) for n in self.block_names]
        self.lower = np.concatenate([lo, tlo, np.tile(blo[bi], S)])
        self.upper = np.concatenate([hi, -tlo, np.tile(bhi[bi], S)])
        self.scales = self.upper - self.lower
        self.positions = data.xy
        self.groups = data.session  # a session's points share its mounting
        self.block_layout = BlockLayout(self.n_shared, m, data.session, S) if m else None
        self._start_blocks = np.tile(member_params.pack()[bi], S)
        n = self.n_points
        # Member residuals are component-major per session: their place in the whole.
        self._rows = [np.concatenate([np.arange(offs[k], offs[k + 1]),
                                      n + np.arange(offs[k], offs[k + 1])]) for k in range(S)]

    # -- the free vector ---------------------------------------------------------------------
    def x0(self) -> Array:
        """Start: the camera's values, no thermal slope, each session the nominal mounting."""
        return np.concatenate([self.parameters.pack(), np.zeros(len(self.extra_names)),
                               self._start_blocks])

    def member_x(self, x: ArrayLike, k: int) -> Array:
        """Session ``k``'s own free vector (its member problem's), shape (P_k,)."""
        x = np.asarray(x, dtype=float)
        m = self.block_size
        b = x[self.n_shared + k * m: self.n_shared + (k + 1) * m]
        return self._A[k] @ x[:self.n_shared] + self._B[k] @ b

    def session_parameters(self, x: ArrayLike, k: int) -> Parameters:
        """Session ``k``'s full parameters (the camera at its temperature, its mounting)."""
        mem = self.members[k]
        return mem.parameters.with_free_values(self.member_x(x, k))

    def extra_values(self, x: ArrayLike) -> dict[str, float]:
        """The thermal coefficients."""
        x = np.asarray(x, dtype=float)
        p_c = self.parameters.n_free
        return dict(zip(self.extra_names, map(float, x[p_c:self.n_shared])))

    # -- residuals ---------------------------------------------------------------------------
    def residuals(self, x: ArrayLike) -> Array:
        """Weighted residuals (2N,); +inf where a position falls behind the sensor."""
        out = np.empty(self.n_residuals)
        for k, mem in enumerate(self.members):
            out[self._rows[k]] = mem.residuals(self.member_x(x, k))
        return inf_where_nan(out)

    def residuals_and_blocks(self, x: ArrayLike) -> tuple[Array, Array, Array]:
        """Weighted residuals (2N,) and the Jacobian rows of the shared columns (2N, p) and of
        each position's own session block (2N, m)."""
        r = np.empty(self.n_residuals)
        Js = np.empty((self.n_residuals, self.n_shared))
        Jb = np.empty((self.n_residuals, self.block_size))
        for k, mem in enumerate(self.members):
            rk, Jk = mem.residuals_and_jacobian(self.member_x(x, k))
            rows = self._rows[k]
            r[rows], Js[rows], Jb[rows] = rk, Jk @ self._A[k], Jk @ self._B[k]
        return inf_where_nan(r), Js, Jb

    def residuals_and_jacobian(self, x: ArrayLike) -> tuple[Array, Array]:
        """Weighted residuals (2N,) and the dense Jacobian (2N, P)."""
        r, Js, Jb = self.residuals_and_blocks(x)
        return r, dense_from_blocks(Js, Jb, self.data.session, self.n_sessions)

    def residuals_batch(self, X: ArrayLike) -> Array:
        """Weighted residuals of a population of free vectors: (M, P) -> (M, 2N)."""
        return np.stack([self.residuals(x) for x in np.atleast_2d(np.asarray(X, float))])

    # -- what the runner asks besides --------------------------------------------------------
    def pixel_residuals(self, x: ArrayLike) -> Array:
        """Unweighted residuals ``x̂ − x`` in px, shape (N, 2)."""
        return np.concatenate([mem.pixel_residuals(self.member_x(x, k))
                               for k, mem in enumerate(self.members)])

    def directions(self, x: ArrayLike) -> Array:
        """The beam's unit direction in the sensor frame at each position, shape (N, 3)."""
        return np.concatenate([mem.directions(self.member_x(x, k))
                               for k, mem in enumerate(self.members)])

    def angular_errors(self, x: ArrayLike) -> Array:
        """Each position's angle (arcsec) between its beam and its centroid unprojected through
        its own session's camera (at its temperature), shape (N,)."""
        from ..core.result import angular_errors

        out = []
        for k, mem in enumerate(self.members):
            xk = self.member_x(x, k)
            out.append(angular_errors(mem.data.x, mem.data.y,
                                      mem.parameters.with_free_values(xk), mem.directions(xk)))
        return np.concatenate(out)

    def covariance(self, x, s2: float, warnings: list[str], *, keep=None,
                   jac=None) -> tuple[Array, Array]:
        """``s² (JᵀJ)⁻¹`` from the reduced system: the shared parameters' block (camera,
        then thermal coefficients) and each session block's standard errors."""
        r, Js, Jb = self.residuals_and_blocks(x)
        if not self.block_size:  # nothing per session (the installation fixed)
            from ..solvers.covariance import covariance_from_jacobian

            cov = covariance_from_jacobian(Js if keep is None else
                                           Js * np.concatenate([keep, keep])[:, None], s2,
                                           self.free_names, warnings)
            return cov, np.zeros(0)
        cov, sd = block_covariance(r, Js, Jb, self.data.session, self.n_sessions, s2,
                                   self.free_names[:self.n_shared], warnings, keep=keep)
        return cov, sd.reshape(-1)

    def details(self, x, nuisance_sd, residuals, angles_arcsec) -> SessionsDetails:
        """Each session's temperature, points, RMS and mounting; the thermal reference."""
        res = np.asarray(residuals)
        S, m = self.n_sessions, self.block_size
        x = np.asarray(x, dtype=float)
        blocks = x[self.n_shared:].reshape(S, m)
        sd = np.asarray(nuisance_sd, dtype=float).reshape(S, m) if m else np.zeros((S, 0))
        rms = np.array([np.sqrt(np.mean(np.sum(res[self.data.session == k] ** 2, axis=1)))
                        for k in range(S)])
        return SessionsDetails(self.data.names, self.data.temperatures,
                               np.diff(self.data.offsets), rms, self.block_names, blocks, sd,
                               self.reference_temperature_c, dict(self.thermal),
                               self.per_session)

    def likely_causes(self, result) -> tuple[str, ...]:
        """None yet: the sessions' own checks (units, axes) are asked of one session."""
        return ()


__all__ = ["SessionsProblem", "reference_temperature", "thermal_half_widths", "thermal_matrix",
           "thermal_name", "thermal_terms", "thermal_units"]
