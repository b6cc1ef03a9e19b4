"""The laboratory calibration problem: turntable data bound to the model, seen through the free vector.

Implements :class:`~starcal.core.problem.CalibrationProblem`: the collimated beam, turned by the
turntable and the installation rotation into the sensor frame (:mod:`starcal.model.turntable`),
projected by the camera model (:mod:`starcal.model.camera`).  The free vector is the free
parameters in :data:`~starcal.model.parameters.PARAMETER_NAMES` order; there are no nuisance
parameters.  Residual vectors are component-major: ``(x̂_0 − x_0, …, x̂_{N−1} − x_{N−1}, ŷ_0 − y_0, …)``,
times the per-position weights.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..solvers.problem import inf_where_nan
from ..solvers.covariance import dense_covariance_at
from ..model import _kernels, camera, turntable
from ..model.parameters import EXTRINSIC, INDEX, INTRINSIC, UNITS, Parameters
from ..model.rotations import KX, KY, rx, ry
from ..model.sensor import Sensor
from .data import LabData

Array = NDArray[np.float64]

_INTR = [INDEX[n] for n in INTRINSIC]
_EXTR = [INDEX[n] for n in EXTRINSIC]
_EZ = np.array([0.0, 0.0, 1.0])


class LabProblem:
    """Turntable data and a parameter set: weighted residuals ``(x̂ − x) w`` in px.

    Parameters
    ----------
    data : LabData
        The measurements.
    parameters : Parameters
        Start values, free flags and bounds; fixed parameters keep their values here.
    weights : array_like, shape (N,), optional
        Per-position weights multiplying both residuals of a position (1/σ for known σ).
    sensor : Sensor, optional
        The detector (for the result; the residuals need only the parameters); default the
        paper's sensor with the parameters' pixel size and focal length.
    """

    kind = "lab"
    units = UNITS
    #: Positions share no systematic error beyond their place on the detector.
    groups = None
    #: Every free parameter is a MODEL.md parameter.
    extra_names: tuple[str, ...] = ()
    #: The focal-plane form Li's and the two-step method need: Brown in mm, observed points
    #: ``data.x``, ``data.y`` (:mod:`starcal.solvers.twostep`).
    focal_plane_brown = True

    def __init__(self, data: LabData, parameters: Parameters, weights: ArrayLike | None = None,
                 *, sensor: Sensor | None = None, rotations: Array | None = None):
        self.data = data
        self.parameters = parameters
        if sensor is None:
            sensor = Sensor((parameters["Dx"], parameters["Dy"]), Sensor().resolution_px,
                            parameters["f"])
        self.sensor = sensor
        n = len(data)
        self.n_points = n
        self.n_residuals = 2 * n
        self.n_free = parameters.n_free
        self.free_names = parameters.free_names
        self.lower, self.upper = parameters.free_bounds
        self.scales = self.upper - self.lower
        self.weights = np.ones(n) if weights is None else np.asarray(weights, dtype=float)
        self.positions = data.xy
        # Fixed: once (or as the data checks computed them, ``rotations``, shape (N, 3, 3)).
        self.R_rot = (turntable.turntable_rotation(data.theta1, data.theta2) if rotations is None
                      else rotations)
        self._obs = np.stack([data.x, data.y])  # (2, N)
        self._beam_fixed = not ({"alpha", "beta"} & set(self.free_names))
        if self._beam_fixed:
            v = parameters.values
            vs = turntable.beam_direction(v[INDEX["alpha"]], v[INDEX["beta"]])
            self._wc = np.ascontiguousarray((self.R_rot @ vs).T)  # beam in the moving frame
        self._no_dwc = np.zeros((2, 3, n))
        self._last_frame: tuple[bytes, Array] | None = None
        self._free = np.flatnonzero(parameters.free)
        # Where each free column comes from: (0, index in INTRINSIC) or (1, index in EXTRINSIC).
        self._columns = [(0, INTRINSIC.index(n)) if n in INTRINSIC else (1, EXTRINSIC.index(n))
                         for n in self.free_names]

    def x0(self) -> Array:
        """The free vector of the start values."""
        return self.parameters.pack()

    def with_parameters(self, parameters: Parameters) -> "LabProblem":
        """The same data, weights and sensor with other parameters (values, free flags, bounds)."""
        return LabProblem(self.data, parameters, self.weights, sensor=self.sensor)

    # -- full-vector model (NumPy; the reference the compiled kernels are tested against) --
    def sensor_frame(self, full: ArrayLike) -> Array:
        """The beam in the sensor frame ``(3, N)`` (unit vectors) for one full vector (14,)."""
        full = np.asarray(full, dtype=float)
        # The runner asks twice at the answer (the outlier flags' residuals, the angular
        # errors): the last one is kept, by value (read-only, so no caller can change it).
        key = full.tobytes()
        last = self._last_frame
        if last is not None and last[0] == key:
            return last[1]
        phi1, phi2, phi3, alpha, beta = (float(full[i]) for i in _EXTR)
        wc = self._wc if self._beam_fixed else self._moving_frame_beam(alpha, beta)[0]
        V = turntable.installation_rotation(phi1, phi2, phi3) @ wc
        V.flags.writeable = False
        self._last_frame = (key, V)
        return V

    def predict(self, full: ArrayLike) -> Array:
        """Model pixels ``(2, N)`` for one full vector (14,), ``(M, 2, N)`` for a stack (M, 14).

        Points behind the sensor (V3 <= 0) come out as NaN.
        """
        full = np.asarray(full, dtype=float)
        if full.ndim == 1:
            return camera.project_columns(self.sensor_frame(full), full[_INTR])
        phi1, phi2, phi3, alpha, beta = (full[:, i] for i in _EXTR)
        V = turntable.beam_in_sensor(self.R_rot, phi1, phi2, phi3, alpha, beta)
        Vc = np.moveaxis(V, -1, 0)  # (3, M, N)
        return np.moveaxis(camera.project_columns(Vc, full.T[_INTR][..., None]), 0, 1)

    def predict_with_jacobian(self, full: ArrayLike) -> tuple[Array, Array]:
        """Model pixels ``(2, N)`` and d(pixels)/d(free vector) ``(2, P, N)``, component-major.

        Points behind the sensor (V3 <= 0) come out as NaN.
        """
        full = np.asarray(full, dtype=float)
        phi1, phi2, phi3, alpha, beta = (float(full[i]) for i in _EXTR)
        R = turntable.installation_rotation(phi1, phi2, phi3)
        dR = turntable.installation_derivatives(phi1, phi2, phi3)
        wc, dwc = self._moving_frame_beam(alpha, beta)
        xy, dpix_dV, dpix_dintr = camera.project_columns_with_jacobian(R @ wc, full[_INTR])
        J = np.empty((2, self.n_free, self.n_points))
        for col, (kind, k) in enumerate(self._columns):
            if kind == 0:
                J[:, col] = dpix_dintr[:, k]
            else:
                # dV/dφk = dR_k w; dV/dα, dV/dβ = R_mr (R_rot dv_s).
                dVk = dR[k] @ wc if k < 3 else R @ dwc[k - 3]  # (3, N)
                J[:, col] = (dpix_dV * dVk).sum(axis=1)
        return xy, J

    def _moving_frame_beam(self, alpha: float, beta: float) -> tuple[Array, Array | None]:
        """``R_rot v_s`` as (3, N) and, if α or β is free, its derivatives (2, 3, N)."""
        if self._beam_fixed:
            return self._wc, None
        vs = turntable.beam_direction(alpha, beta)
        dvs = np.stack([KY @ vs, ry(alpha) @ KX @ rx(beta) @ _EZ])
        return (self.R_rot @ vs).T, np.einsum("nij,kj->kin", self.R_rot, dvs)

    # -- free-vector interface for solvers (compiled kernels) -------------------------------
    def _unpack(self, x: ArrayLike) -> Array:
        # Parameters.unpack of one free vector (or a stack, WOA's population) by the free
        # indices: a boolean mask costs 3-4x as much, and LM unpacks twice a step.
        v = self.parameters.values
        if np.ndim(x) == 1:
            full = v.copy()
        else:
            full = np.empty(np.shape(x)[:-1] + v.shape)
            full[...] = v
        full[..., self._free] = x
        return full

    def residuals(self, x: ArrayLike) -> Array:
        """Weighted residuals ``(2N,)``; +inf where a point falls behind the sensor."""
        full = self._unpack(x)
        wc = self._wc if self._beam_fixed else self._moving_frame_beam(full[12], full[13])[0]
        out = np.empty(self.n_residuals)
        _kernels.lab_residuals(full, wc, self._obs, self.weights, out)
        return out

    def residuals_and_jacobian(self, x: ArrayLike) -> tuple[Array, Array]:
        """Weighted residuals ``(2N,)`` and their Jacobian ``(2N, P)`` w.r.t. the free vector."""
        full = self._unpack(x)
        wc, dwc = self._moving_frame_beam(full[12], full[13])
        if dwc is None:
            dwc = self._no_dwc
        r = np.empty(self.n_residuals)
        J = np.empty((self.n_residuals, self.n_free))
        _kernels.lab_residuals_and_jacobian(full, wc, dwc, self._obs, self.weights, self._free,
                                            r, J)
        return r, J

    def residuals_batch(self, X: ArrayLike) -> Array:
        """Weighted residuals of a population of free vectors: ``(M, P)`` -> ``(M, 2N)``."""
        full = self._unpack(np.atleast_2d(X))
        if not self._beam_fixed:
            r = (self.predict(full) - self._obs) * self.weights
            return inf_where_nan(r.reshape(full.shape[0], -1))
        out = np.empty((full.shape[0], self.n_residuals))
        _kernels.lab_residuals_batch(full, self._wc, self._obs, self.weights, out)
        return out

    def compiled_batch_inputs(self) -> tuple | None:
        """What a solver's compiled loop needs to evaluate populations itself, or None.

        ``(values (14,), free indices (P,), beam in the moving frame (3, N), observed px
        (2, N), weights (N,))``: the arguments of
        :func:`starcal.model._kernels.lab_residuals_batch` around full vectors made from the
        free ones (:func:`starcal.solvers.woa.solve` runs its whole loop compiled on them).
        None where α or β is free (the beam then moves; :meth:`residuals_batch` is NumPy).
        """
        if not self._beam_fixed:
            return None
        return (np.asarray(self.parameters.values, dtype=float), self._free.astype(np.int64),
                self._wc, np.ascontiguousarray(self._obs), np.ascontiguousarray(self.weights))

    # -- what the runner asks besides ---------------------------------------------------------
    def pixel_residuals(self, x: ArrayLike) -> Array:
        """Unweighted residuals ``x̂ − x`` in px, shape (N, 2)."""
        return (self.predict(self.parameters.unpack(x)) - self._obs).T

    def directions(self, x: ArrayLike) -> Array:
        """The beam's unit direction in the sensor frame at each position, shape (N, 3)."""
        return self.sensor_frame(self.parameters.unpack(x)).T

    def covariance(self, x, s2: float, warnings: list[str], *, keep=None,
                   jac=None) -> tuple[Array, Array]:
        """``s² (JᵀJ)⁻¹`` over the rows of ``keep``; no nuisance parameters."""
        return dense_covariance_at(self, x, s2, self.parameters.n_free, warnings, keep=keep,
                                   jac=jac)

    def extra_values(self, x) -> dict[str, float]:
        """No parameters beyond the camera model and the installation."""
        return {}

    def details(self, x, nuisance_sd, residuals, angles_arcsec) -> None:
        """The lab has no part of its own in the result."""
        return None

    def likely_causes(self, result) -> tuple[str, ...]:
        """Units (the turntable's angular span against the centroids' at the start values) and
        axes (the centroids mirrored or x and y swapped fit far better)."""
        beam = self.directions(self.x0())
        un = camera.unproject(self.data.x, self.data.y, *self.parameters.intrinsics())
        a, b = angular_spread(beam), angular_spread(un.V[un.converged])
        if a > 0 and b > 0 and not 1 / 3 < a / b < 3:
            return (f"the turntable angles turn the star through {a:.3g} deg but its centroids "
                    f"span {b:.3g} deg at the nominal focal length and pixel size: are the angles "
                    "in radians (the columns are theta1_deg, theta2_deg)?  Or the focal length or "
                    "pixel size wrong?",)
        return self._axes_hint(result.rms_px)

    def _axes_hint(self, rms_px: float) -> tuple[str, ...]:
        return axes_hint(self, rms_px)


def axes_hint(problem, rms_px: float) -> tuple[str, ...]:
    """The sentence of a lab problem (of any camera model) whose centroids look mirrored or
    swapped, or nothing.

    LM from the start on the centroids with an axis flipped or x and y swapped: ten times
    better means the axes, not the model, are wrong.
    """
    best = _axes_tries(problem)
    if best is not None and best[1] * 10 < rms_px:
        return (f"the centroids look mirrored: with {best[0]} they fit {rms_px / best[1]:.0f} "
                "times better (a mirror and a rotation are one, and the installation angle "
                "takes the rotation); check the axes: x the column, y the row from the top, "
                "not swapped",)
    return ()


def _axes_tries(problem) -> tuple[str, float] | None:
    """The best of LM from the start on the centroids mirrored or swapped: (what, RMS px)."""
    from ..solvers import lm

    w, h = problem.sensor.resolution_px
    d = problem.data
    tries = {"y flipped (row 0 at the bottom?)": (d.x, (h - 1) - d.y),
             "x flipped": ((w - 1) - d.x, d.y), "x and y swapped": (d.y, d.x)}
    best = None
    for what, (x, y) in tries.items():
        # (The same turntable angles: the same rotations.)
        p = type(problem)(dataclasses.replace(d, x=x, y=y), problem.parameters,
                          problem.weights, sensor=problem.sensor, rotations=problem.R_rot)
        r = lm.solve(p, p.x0())
        val = math.sqrt(2 * r.cost / p.n_points) if np.isfinite(r.cost) else math.inf
        if best is None or val < best[1]:
            best = (what, val)
    return best


def angular_spread(V: Array) -> float:
    """RMS angle (deg) of unit directions ``V`` (N, 3) from their mean direction."""
    if len(V) < 2:
        return 0.0
    m = V.mean(axis=0)
    m = m / np.linalg.norm(m)
    c = np.clip(V @ m, -1.0, 1.0)
    return float(np.degrees(np.sqrt(np.mean(np.arccos(c) ** 2))))

