"""The laboratory problem for a camera model taken by name (``--camera-model NAME``).

:class:`~starcal.lab.problem.LabProblem` keeps the lab's own Brown model in mm (its kernels and
numbers unchanged); :class:`CameraLabProblem` fits any other
:data:`~starcal.model.cameras.CAMERA_MODELS` model on the same turntable geometry.  Its
parameters are the model's, in pixel units, then ``phi1, phi2, phi3, alpha, beta`` (rad):
:meth:`~starcal.model.parameters.Parameters.for_lab_camera`.

One evaluation is three passes, as on the sky (:meth:`starcal.sky.problem.SkyProblem._eval`):
the beam in the sensor frame ``V = R_mr R_rot v_s`` (MODEL.md §2, exactly as
:meth:`LabProblem.sensor_frame`), the camera model's compiled kernel
(:meth:`~starcal.model.cameras.CameraModel.rows`: pixels, ``E = d(x, y)/dV`` and
``D = d(x, y)/dθ``), then one generic compiled pass (:func:`lab_camera_rows`) that weights them
and chains the angles through ``V``: ``d(x, y)/dφk = E dR_k w`` and
``d(x, y)/d(α, β) = E R_mr d(R_rot v_s)``.

:func:`lab_problem` picks the class by the parameters' camera model.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from ..solvers.covariance import dense_covariance_at
from ..solvers.problem import inf_where_nan
from ..model import turntable
from ..model._kernels import _rotation
from ..model.cameras import get_camera_model
from ..model.parameters import BEAM, EXTRINSIC, UNITS, Parameters
from ..model.rotations import KX, KY, rx, ry
from ..model.sensor import Sensor
from .data import LabData
from .problem import LabProblem, angular_spread, axes_hint

Array = NDArray[np.float64]
_EZ = np.array([0.0, 0.0, 1.0])


@njit(cache=True)
def sensor_directions(R, wc, V):
    """``V[i] = R wc[:, i]``: the beam in the sensor frame (N, 3) from the installation
    rotation ``R`` (3, 3) and the beam in the turntable's moving frame ``wc`` (3, N)."""
    for i in range(wc.shape[1]):
        w0, w1, w2 = wc[0, i], wc[1, i], wc[2, i]
        for j in range(3):
            V[i, j] = R[j, 0] * w0 + R[j, 1] * w1 + R[j, 2] * w2


@njit(cache=True)
def lab_camera_rows(xy, E, D, cam_cols, ang_cols, R, dR, wc, dwc, obs, wt, want_jac, r, J):
    """Weighted residuals and Jacobian of a lab problem from its camera model's projection.

    Parameters
    ----------
    xy : ndarray, shape (N, 2)
        Model pixels (NaN: beyond the model's field).
    E : ndarray, shape (N, 2, 3)
        d(x, y)/dV (read with ``want_jac``).
    D : ndarray, shape (N, 2, M)
        d(x, y)/d(camera parameters), pixel units (read with ``want_jac``).
    cam_cols : ndarray of int, shape (p,)
        The free camera parameters' indices into the model's: the first ``p`` columns.
    ang_cols : ndarray of int, shape (q,)
        The free angles' indices into ``EXTRINSIC`` (0-2: φ1..φ3, 3-4: α, β): the next ``q``.
    R : ndarray, shape (3, 3)
        ``R_mr``.
    dR : ndarray, shape (3, 3, 3)
        dR_mr/dφk.
    wc : ndarray, shape (3, N)
        The beam in the moving frame, ``R_rot v_s``.
    dwc : ndarray, shape (2, 3, N)
        Its derivatives by α, β (read only where they are free).
    obs : ndarray, shape (2, N)
        Observed centroids, px (zeros: the outputs are the model's pixels).
    wt : ndarray, shape (N,)
    want_jac : bool
    r : ndarray, shape (2N,)
        Out: weighted residuals, component-major; NaN where a point has no pixel.
    J : ndarray, shape (2N, p + q)
        Out (``want_jac``): zero rows where a point has no pixel.
    """
    n = xy.shape[0]
    p = cam_cols.size
    q = ang_cols.size
    dV = np.empty(3)
    for i in range(n):
        w = wt[i]
        r[i] = (xy[i, 0] - obs[0, i]) * w
        r[n + i] = (xy[i, 1] - obs[1, i]) * w
        if not want_jac:
            continue
        if not (xy[i, 0] == xy[i, 0]):  # NaN: no pixel, no derivatives
            for k in range(p + q):
                J[i, k] = 0.0
                J[n + i, k] = 0.0
            continue
        for k in range(p):
            J[i, k] = D[i, 0, cam_cols[k]] * w
            J[n + i, k] = D[i, 1, cam_cols[k]] * w
        w0, w1, w2 = wc[0, i], wc[1, i], wc[2, i]
        for k in range(q):
            a = ang_cols[k]
            for j in range(3):
                if a < 3:  # dV/dφa = dR_a w
                    dV[j] = dR[a, j, 0] * w0 + dR[a, j, 1] * w1 + dR[a, j, 2] * w2
                else:  # dV/dα, dβ = R d(R_rot v_s)
                    dV[j] = (R[j, 0] * dwc[a - 3, 0, i] + R[j, 1] * dwc[a - 3, 1, i]
                             + R[j, 2] * dwc[a - 3, 2, i])
            J[i, p + k] = w * (E[i, 0, 0] * dV[0] + E[i, 0, 1] * dV[1] + E[i, 0, 2] * dV[2])
            J[n + i, p + k] = w * (E[i, 1, 0] * dV[0] + E[i, 1, 1] * dV[1]
                                   + E[i, 1, 2] * dV[2])


class CameraLabProblem:
    """Turntable data and a pixel-unit camera model: weighted residuals ``(x̂ − x) w`` in px.

    The same interface as :class:`~starcal.lab.problem.LabProblem`
    (:class:`~starcal.core.problem.CalibrationProblem`); full vectors are in the order of
    ``parameters.names``: the model's parameters, then :data:`EXTRINSIC`.

    Parameters
    ----------
    data : LabData
    parameters : Parameters
        Of :meth:`Parameters.for_lab_camera` (pixel units, angles in rad).
    weights : array_like, shape (N,), optional
        Per-position weights multiplying both residuals of a position (1/σ for known σ).
    sensor : Sensor, optional
        The detector (for the result and the hints; the residuals need only the parameters);
        default the paper's sensor.
    """

    kind = "lab"
    groups = None
    extra_names: tuple[str, ...] = ()

    def __init__(self, data: LabData, parameters: Parameters, weights: ArrayLike | None = None,
                 *, sensor: Sensor | None = None, rotations: Array | None = None):
        model = get_camera_model(parameters.camera_model)
        if tuple(parameters.names) != model.names + EXTRINSIC:
            raise ValueError(f"a lab {model.name} problem takes the parameters "
                             f"{', '.join(model.names + EXTRINSIC)} (Parameters.for_lab_camera),"
                             f" not {', '.join(parameters.names)}")
        self.camera = model
        self.data = data
        self.parameters = parameters
        self.sensor = sensor or Sensor()
        self.units = {**{n: model.units[n] for n in model.names},
                      **{n: UNITS[n] for n in EXTRINSIC}}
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
        self._m = model.n_params
        self._beam_fixed = not (set(BEAM) & set(self.free_names))
        v = parameters.values
        vs = turntable.beam_direction(v[self._m + 3], v[self._m + 4])
        self._wc = np.ascontiguousarray((self.R_rot @ vs).T)  # (3, N), used when fixed
        self._no_dwc = np.zeros((2, 3, n))
        free = np.flatnonzero(parameters.free)
        self._cam_cols = free[free < self._m].astype(np.int64)
        self._ang_cols = (free[free >= self._m] - self._m).astype(np.int64)
        # Scratch reused between evaluations (fresh arrays cost their page faults each step).
        self._V, self._xy = np.empty((n, 3)), np.empty((n, 2))
        self._E, self._D = np.empty((n, 2, 3)), np.empty((n, 2, self._m))

    def x0(self) -> Array:
        """The free vector of the start values."""
        return self.parameters.pack()

    # -- the model of one full vector ----------------------------------------------------------
    def _moving_frame_beam(self, alpha: float, beta: float) -> tuple[Array, Array]:
        """``R_rot v_s`` (3, N) and its derivatives by α, β (2, 3, N; zeros when fixed)."""
        if self._beam_fixed:
            return self._wc, self._no_dwc
        vs = turntable.beam_direction(alpha, beta)
        dvs = np.stack([KY @ vs, ry(alpha) @ KX @ rx(beta) @ _EZ])
        return (np.ascontiguousarray((self.R_rot @ vs).T),
                np.ascontiguousarray(np.einsum("nij,kj->kin", self.R_rot, dvs)))

    def _eval(self, full: Array, want_jac: bool, weights: Array | None = None,
              obs: Array | None = None) -> tuple[Array, Array]:
        # Three passes: directions, the camera model's kernel, the generic chain rule.
        m = self._m
        theta = np.ascontiguousarray(full[:m])
        R = np.empty((3, 3))
        dR = np.empty((3, 3, 3))
        _rotation(full[m], full[m + 1], full[m + 2], R, dR)
        wc, dwc = self._moving_frame_beam(full[m + 3], full[m + 4])
        sensor_directions(R, wc, self._V)
        self.camera.rows(self._V, theta, want_jac, self._xy, self._E, self._D)
        r = np.empty(self.n_residuals)
        J = np.empty((self.n_residuals, self.n_free) if want_jac else (0, 0))
        lab_camera_rows(self._xy, self._E, self._D, self._cam_cols, self._ang_cols, R, dR, wc,
                        dwc, self._obs if obs is None else obs,
                        self.weights if weights is None else weights, want_jac, r, J)
        return r, J

    def sensor_frame(self, full: ArrayLike) -> Array:
        """The beam in the sensor frame ``(3, N)`` (unit vectors) for one full vector."""
        full = np.asarray(full, dtype=float)
        m = self._m
        wc = self._moving_frame_beam(full[m + 3], full[m + 4])[0]
        return turntable.installation_rotation(*full[m:m + 3]) @ wc

    def predict(self, full: ArrayLike) -> Array:
        """Model pixels ``(2, N)`` for one full vector, ``(K, 2, N)`` for a stack (K, M).

        Points beyond the model's field (behind the sensor) come out as NaN.
        """
        full = np.asarray(full, dtype=float)
        if full.ndim > 1:
            return np.stack([self.predict(f) for f in full])
        ones, zeros = np.ones(self.n_points), np.zeros((2, self.n_points))
        return self._eval(full, False, ones, zeros)[0].reshape(2, -1)

    def predict_with_jacobian(self, full: ArrayLike) -> tuple[Array, Array]:
        """Model pixels ``(2, N)`` and d(pixels)/d(free vector) ``(2, P, N)``, component-major."""
        full = np.asarray(full, dtype=float)
        r, J = self._eval(full, True, np.ones(self.n_points), np.zeros((2, self.n_points)))
        n = self.n_points
        return r.reshape(2, n), np.stack([J[:n].T, J[n:].T])

    # -- free-vector interface for solvers ----------------------------------------------------
    def residuals(self, x: ArrayLike) -> Array:
        """Weighted residuals ``(2N,)``; +inf where a point has no pixel."""
        return inf_where_nan(self._eval(self.parameters.unpack(x), False)[0])

    def residuals_and_jacobian(self, x: ArrayLike) -> tuple[Array, Array]:
        """Weighted residuals ``(2N,)`` and their Jacobian ``(2N, P)`` w.r.t. the free vector."""
        r, J = self._eval(self.parameters.unpack(x), True)
        return inf_where_nan(r), J

    def residuals_batch(self, X: ArrayLike) -> Array:
        """Weighted residuals of a population of free vectors: ``(K, P)`` -> ``(K, 2N)``."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        return np.stack([self.residuals(x) for x in X])

    # -- what the runner asks besides -----------------------------------------------------------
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
        axes (as :meth:`LabProblem.likely_causes`)."""
        beam = self.directions(self.x0())
        V, ok = self.parameters.unproject(self.data.x, self.data.y)
        a, b = angular_spread(beam), angular_spread(V[ok])
        if a > 0 and b > 0 and not 1 / 3 < a / b < 3:
            return (f"the turntable angles turn the star through {a:.3g} deg but its centroids "
                    f"span {b:.3g} deg at the nominal focal length and pixel size: are the angles "
                    "in radians (the columns are theta1_deg, theta2_deg)?  Or the focal length or "
                    "pixel size wrong?",)
        return axes_hint(self, result.rms_px)


def lab_problem(data: LabData, parameters: Parameters, weights: ArrayLike | None = None, *,
                sensor: Sensor | None = None, rotations: Array | None = None):
    """The lab problem of ``parameters``' camera model: :class:`LabProblem` for Brown (the
    lab's own mm parameters, :data:`~starcal.model.parameters.PARAMETER_NAMES`),
    :class:`CameraLabProblem` for the others.  ``rotations``: the turntable rotations of
    ``data`` (N, 3, 3) where already computed (:func:`~starcal.lab.fit.check_lab_data`)."""
    cls = LabProblem if parameters.camera_model == "brown" else CameraLabProblem
    return cls(data, parameters, weights, sensor=sensor, rotations=rotations)


__all__ = ["CameraLabProblem", "lab_camera_rows", "lab_problem", "sensor_directions"]
