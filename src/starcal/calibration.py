"""A calibration as downstream code uses it: load the JSON file, map pixels <-> directions.

The file format ``starcal.calibration/1`` (MODEL.md §8) is read and written by
:mod:`starcal.io.calibration_json`, the same for lab and night-sky calibrations.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .core.pointing import PointingMap, correction_note, covariance_from_file, pointing_sigma
from .core.checks import pixel_arrays
from .errors import ConvergenceError, InputError, InputTypeError
from .io import calibration_json
from .model import camera
from .model.parameters import INSTALLATION, PARAMETER_NAMES
from .model.sensor import Sensor

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Calibration:
    """A calibrated sensor: intrinsics (and, for lab calibrations, the installation).

    Attributes
    ----------
    sensor : Sensor
    parameters : dict[str, float]
        By MODEL.md name and unit.
    stderr : dict[str, float or None]
        Of the free parameters; None where the data did not determine it.
    fit : dict
        How it was obtained (method, rms_px, n_points, converged, ...).
    extra : dict
        Other top-level keys of the file, kept as read.
    source : str
        Where it came from (the file name), for messages.
    camera_model : str
        The :mod:`starcal.model.cameras` model of :attr:`parameters` (a file without the key:
        ``"brown"``).

    A file's ``"correction"`` (:attr:`correction`, :mod:`starcal.model.correction`) acts in
    every mapping: pixel -> direction removes it before the camera model's unproject,
    direction -> pixel adds it after the camera model's project.
    """

    sensor: Sensor
    parameters: dict[str, float]
    stderr: dict[str, float | None] = field(default_factory=dict)
    fit: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
    source: str = field(default="<calibration>", compare=False)
    camera_model: str = "brown"

    # -- conversions ----------------------------------------------------------------------
    @cached_property
    def correction(self):
        """The :class:`~starcal.model.correction.Correction` on top of the camera model, or
        None (a file with ``"correction": null`` or without the key)."""
        from .model.correction import Correction

        return Correction.from_json(self.extra.get("correction"), self.source)

    def ideal_pixels(self, x: ArrayLike, y: ArrayLike) -> tuple[Array, Array]:
        """The camera model's pixels of measured pixels: the correction removed (unchanged
        without one)."""
        c = self.correction
        if c is None:
            return x, y
        p = c.inverse(np.stack(np.broadcast_arrays(np.asarray(x, float),
                                                   np.asarray(y, float)), -1))
        return p[..., 0], p[..., 1]

    def intrinsics(self) -> list[float]:
        """The camera model's nine arguments ``f, u0, v0, q1, q2, p1, p2, Dx, Dy``
        (:data:`~starcal.model.parameters.INTRINSIC` order; the pixel size from the sensor)."""
        return self._intrinsics()

    def _intrinsics(self) -> list[float]:
        if self.camera_model != "brown":
            raise InputError(f"{self.source}: a {self.camera_model} calibration has no Brown "
                             "intrinsics")
        p = dict(self.parameters)
        p.setdefault("Dx", self.sensor.pixel_size_mm[0])
        p.setdefault("Dy", self.sensor.pixel_size_mm[1])
        return [p[n] for n in camera.INTRINSIC_NAMES]

    def unproject(self, x: ArrayLike, y: ArrayLike) -> tuple[Array, NDArray[np.bool_]]:
        """Unit directions ``(..., 3)`` of pixels and the mask ``(...)`` of those that converged.

        Unlike :meth:`pixel_to_vector` this never raises, so a caller can name the bad pixels.
        A solution beyond a fold of the distortion (where the mapping ideal -> distorted has a
        non-positive Jacobian determinant, or mirrors the point) is a root of the polynomial but
        not the star's direction: it counts as not converged.
        """
        self._at_one_temperature("unproject")
        x, y = pixel_arrays(x, y, "unproject(x, y)")
        # A pixel far off (1e300, inf) overflows on the way: it is reported as not converged,
        # not as numpy's RuntimeWarning with a path into starcal.
        with np.errstate(all="ignore"):
            x, y = self.ideal_pixels(x, y)
            if self.camera_model != "brown":
                model, theta = self.camera()
                return model.unproject(np.stack([x, y], -1), theta)
            un = camera.unproject(x, y, *self._intrinsics())  # excludes roots beyond a fold
        return un.V, np.asarray(un.converged, dtype=bool)

    def camera(self):
        """The camera model record and its parameter vector in pixel units ``(model, theta)``."""
        from .model.cameras import get_camera_model
        model = get_camera_model(self.camera_model)
        if self.camera_model == "brown":
            from .model.parameters import Parameters
            p = Parameters.from_dict(self.sensor, {k: v for k, v in self.parameters.items()
                                                   if k in PARAMETER_NAMES}, ())
            return p.camera()
        return model, model.theta({k: v for k, v in self.parameters.items()
                                   if k in model.names})

    @property
    def has_installation(self) -> bool:
        """Whether the file holds the installation angles (a lab calibration)."""
        return all(n in self.parameters for n in INSTALLATION)

    def lab_parameters(self, free: Any = None):
        """The full :class:`~starcal.model.parameters.Parameters` of a lab calibration.

        ``free`` defaults to the parameters that have a stderr in the file (those the fit
        estimated).  A calibration of another camera model than Brown gives that model's
        parameters (pixel units) and the angles
        (:meth:`~starcal.model.parameters.Parameters.for_lab_camera`).  Raises
        :class:`InputError` when the installation angles are missing.
        """
        from .model.parameters import Parameters

        if not self.has_installation:
            raise InputError(f"{self.source}: a {self.kind} calibration, without the "
                             "installation angles (phi1, phi2, phi3): it cannot predict "
                             "turntable data")
        if self.camera_model != "brown":
            # Its camera model's pixel-unit parameters and the angles (for_lab_camera).
            from .model.cameras import get_camera_model
            from .model.parameters import EXTRINSIC
            names = get_camera_model(self.camera_model).names + EXTRINSIC
            if free is None:
                free = [n for n in names if n in self.stderr]
            return Parameters.for_lab_camera(
                self.camera_model, self.sensor,
                {k: v for k, v in self.parameters.items() if k in names}, free)
        values = {k: v for k, v in self.parameters.items() if k in PARAMETER_NAMES}
        values.setdefault("Dx", self.sensor.pixel_size_mm[0])
        values.setdefault("Dy", self.sensor.pixel_size_mm[1])
        if free is None:
            free = [n for n in PARAMETER_NAMES if n in self.stderr]
        return Parameters.from_dict(self.sensor, values, free)

    def _at_one_temperature(self, what: str) -> None:
        # A thermal calibration's parameters hold at T0 only: using them is a silent error.
        th = self.thermal
        if th is not None:
            raise InputError(f"{self.source}: a thermal calibration (reference temperature "
                             f"{th.get('reference_temperature_c')} deg C): {what} needs the "
                             "sensor's temperature; use .at(temperature_c) first")

    def pixel_to_vector(self, x: ArrayLike, y: ArrayLike) -> Array:
        """Unit directions in the sensor frame of pixels (x column, y row), shape ``(..., 3)``.

        Raises
        ------
        ConvergenceError
            Where the iterative undistortion did not converge (a pixel far outside the
            region where the distortion model is invertible).
        """
        self._at_one_temperature("pixel_to_vector")
        x, y = pixel_arrays(x, y, "pixel_to_vector(x, y)")
        V, ok = self.unproject(x, y)
        if not np.all(ok):
            bad = int(np.size(ok) - np.count_nonzero(ok))
            raise ConvergenceError(f"undistortion did not converge for {bad} pixel(s); they lie "
                                   "where the distortion model cannot be inverted")
        return V

    def vector_to_pixel(self, V: ArrayLike) -> Array:
        """Pixels (x, y) of sensor-frame directions ``V`` (..., 3), shape ``(..., 2)``.

        A direction with a NaN component gives NaN pixels (NumPy's rule for missing values).

        Raises
        ------
        InputError
            A direction with V3 <= 0 (behind the sensor).
        """
        self._at_one_temperature("vector_to_pixel")
        try:
            if isinstance(V, (str, bytes)):
                raise ValueError
            V = np.asarray(V, dtype=float)
        except (TypeError, ValueError):
            raise InputTypeError(f"vector_to_pixel(V) must be directions of 3 numbers each, "
                                 f"shape (..., 3), got {type(V).__name__} {V!r:.40}") from None
        if V.shape[-1:] != (3,):
            raise InputError(f"directions must have 3 components, got shape {V.shape}")
        with np.errstate(all="ignore"):  # an overflow gives NaN pixels, without a warning
            return self._vector_to_pixel(V)

    def _vector_to_pixel(self, V: Array) -> Array:
        xy = self._camera_pixel(V)
        return xy if self.correction is None else self.correction.forward(xy)

    def _camera_pixel(self, V: Array) -> Array:
        if self.camera_model != "brown":
            model, theta = self.camera()
            xy = model.project(V, theta)
            far = ~np.isfinite(xy).all(axis=-1) & np.isfinite(V).all(axis=-1)
            if far.any():
                raise InputError(f"a direction lies beyond the {self.camera_model} model's "
                                 f"field ({np.degrees(model.valid_angle(theta)):.1f} deg off "
                                 "the axis)")
            return xy
        if np.any(V[..., 2] <= 0):
            raise InputError("a direction has V3 <= 0: it is behind the sensor")
        x, y = camera.project(V, *self._intrinsics())
        return np.stack([x, y], axis=-1)

    # -- uncertainty (starcal.core.pointing) -------------------------------------------------
    def covariance(self) -> tuple[Array, tuple[str, ...]]:
        """The free parameters' covariance the file holds: ``correlation ⊙ (σ σᵀ)``.

        Returns
        -------
        cov : ndarray, shape (P, P)
            In the units of :attr:`parameters`; infinite where a stderr is null (undetermined).
        names : tuple of str, length P
            The free camera parameters (``correlation.names``).  A sky fit's extra unknowns
            (a fitted refraction's constant and zenith, whose stderr are in
            ``apparent_place``) are left out: the camera parameters' marginal covariance is
            the submatrix of theirs.

        Raises
        ------
        InputError
            The file has no ``correlation`` (a simulation's truth), or it is malformed: names
            that are not strings with a stderr, a matrix that is not P x P numbers or null.
        """
        c = self.extra.get("correlation")
        if c is None:
            raise InputError(f"{self.source}: no \"correlation\" of the free parameters: the "
                             "file holds no covariance (a simulation's truth?), so it says "
                             "nothing about its uncertainty")
        names = c.get("names") if isinstance(c, dict) else None
        matrix = c.get("matrix") if isinstance(c, dict) else None
        if not (isinstance(names, list) and all(isinstance(n, str) for n in names)):
            raise InputError(f"{self.source}: correlation.names must be a list of parameter "
                             "names")
        # A fitted refraction's unknowns (their stderr are in apparent_place) and thermal
        # coefficients (theirs are in thermal: see at()) may be left out.
        extra = [n for n in names if n == "refraction" or n.startswith(("zenith_ra", "zenith_dec"))
                 or n in self._thermal_names()]
        missing = [n for n in names if n not in self.stderr and n not in extra]
        if missing:
            raise InputError(f"{self.source}: correlation.names: {missing[0]} has no stderr")
        P = len(names)
        ok = (isinstance(matrix, list) and len(matrix) == P
              and all(isinstance(r, list) and len(r) == P for r in matrix)
              and all(v is None or (isinstance(v, (int, float)) and not isinstance(v, bool))
                      for r in matrix for v in r))
        if not ok:
            raise InputError(f"{self.source}: correlation.matrix must be {P} x {P} numbers "
                             "(or null)")
        keep = [i for i, n in enumerate(names) if n not in extra]
        sub = [[matrix[i][j] for j in keep] for i in keep]
        cam = tuple(names[i] for i in keep)
        return covariance_from_file(sub, [self.stderr[n] for n in cam]), cam

    def pointing_intrinsics(self):
        """The camera as :mod:`starcal.core.pointing` takes it: Brown's nine intrinsics
        (:meth:`intrinsics`), or another model's :class:`~starcal.model.parameters.Parameters`
        (unbounded)."""
        if self.camera_model == "brown":
            return self._intrinsics()
        from .model.parameters import Parameters
        model, theta = self.camera()
        return Parameters.for_camera(model, dict(zip(model.names, theta)),
                                     {n: (-np.inf, np.inf) for n in model.names}, ())

    def pointing_uncertainty(self, x: ArrayLike, y: ArrayLike, relative: bool = True) -> Array:
        """The 1σ angle (arcsec) between the true and the calibrated direction of a star at
        pixel (x, y), from the covariance the file holds (delta method;
        :mod:`starcal.core.pointing`).

        Parameters
        ----------
        x, y : array_like, shape (...)
            Pixels (x the column, y the row, (0, 0) the centre of the top-left pixel).
        relative : bool
            True: after the single rotation that best aligns the calibrated with the true
            directions over the whole detector (the geometry between stars that an attitude
            solution sees).  False: absolute, in the sensor frame (what a known mounting of
            the sensor would add).

        Returns
        -------
        ndarray, shape (...)
            arcsec; NaN where the undistortion does not converge, inf where the file's
            covariance is undetermined (a null stderr).  With a correction (:attr:`correction`)
            the pixels are measured pixels and its coefficients' own uncertainty is included
            where the file holds their covariance; an older file without it gives the camera's
            part alone, with a warning that the correction's is unknown
            (:attr:`correction_uncertainty`).

        Raises
        ------
        InputError
            No or a malformed covariance in the file (see :meth:`covariance`); a model that
            cannot be inverted over its own detector.
        """
        self._at_one_temperature("pointing_uncertainty")
        cov, names = self.covariance()
        intrinsics = self.pointing_intrinsics()
        # The camera's uncertainty at the star's ideal pixel, and the correction's own
        # coefficients' on top (independent to first order; core.pointing), where the file
        # holds their covariance.
        corr = self.correction
        if corr is not None:
            x, y = pixel_arrays(x, y, "pointing_uncertainty(x, y)")
            if corr.covariance_factor is None:
                warnings.warn(f"{self.source}: the correction's own uncertainty is "
                              f"{correction_note(corr)}", stacklevel=2)
        try:
            return pointing_sigma(x, y, intrinsics, cov, names,
                                  self.sensor.resolution_px, relative=relative,
                                  correction=corr)
        except ValueError as e:
            raise InputError(f"{self.source}: {e}") from None

    @property
    def correction_uncertainty(self) -> str:
        """Whether :meth:`pointing_uncertainty` includes the correction's own uncertainty:
        ``""`` (no correction), ``"included"`` or why not
        (:func:`starcal.core.pointing.correction_note`)."""
        return correction_note(self.correction)

    @property
    def pointing_map(self) -> PointingMap | None:
        """The map the file stores (``pointing_uncertainty``), or None where it has none."""
        v = self.extra.get("pointing_uncertainty")
        if not isinstance(v, dict):
            return None
        arr = lambda k: np.array([[np.nan if t is None else t for t in row]  # noqa: E731
                                  for row in v[k]], dtype=float)
        note = v.get("correction")
        if not isinstance(note, str):  # a map written before it said: the file's correction
            note = "" if self.correction is None else (
                "not included: the map was written before the correction's uncertainty was "
                "kept")
        return PointingMap(np.asarray(v["x_px"], dtype=float), np.asarray(v["y_px"], dtype=float),
                           arr("absolute_arcsec"), arr("relative_arcsec"), note)

    # -- the error budget (starcal.budget) ---------------------------------------------------
    def budget(self, data=None, **options):
        """The error budget of this calibration: the attitude error per axis (X, Y
        cross-boresight, Z roll) of each ECSS class, arcsec 1σ.

        Delegates to :func:`starcal.budget.error_budget` (``data``: the LabData or SkyMatches
        the calibration came from, for the spatial classes; ``options``: ``magnitude_limit``,
        ``n_pointings``, ``seed``, ``min_stars``, ``centroid_noise_px``,
        ``temperature_range_c``, ``catalogue``, ``bins``).

        Returns
        -------
        starcal.budget.ErrorBudget
        """
        from .budget import error_budget

        return error_budget(self, data, **options)

    # -- temperature (starcal.sessions) ------------------------------------------------------
    @property
    def thermal(self) -> dict[str, Any] | None:
        """The file's thermal model (``"thermal"``: the reference temperature, each thermal
        parameter's coefficients and their stderr), or None."""
        th = self.extra.get("thermal")
        return th if isinstance(th, dict) else None

    def _thermal_names(self) -> list[str]:
        th = self.thermal
        if th is None:
            return []
        return [f"{n}_dT{k + 1}" for n, cs in th.get("coefficients", {}).items()
                for k in range(len(cs))]

    def at(self, temperature_c: float) -> Calibration:
        """The calibration at ``temperature_c`` (deg C): each thermal parameter
        ``p(T) = p(T0) + c1 (T − T0) + ...``, its stderr and correlations carried through the
        file's covariance (``p(T0)`` and its coefficients are correlated); the thermal block
        replaced by ``fit.temperature_c``.  A calibration without a thermal model is refused.

        Raises
        ------
        InputError
            No thermal model; a temperature that is not a number above -273.15; a malformed
            thermal block.
        """
        th = self.thermal
        if th is None:
            raise InputError(f"{self.source}: no thermal model (\"thermal\"): the calibration "
                             "holds at one temperature only; give no temperature")
        t = temperature_c
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not (
                np.isfinite(t) and t > -273.15):
            raise InputError(f"temperature {t!r} deg C is not a temperature (a number above "
                             "-273.15)")
        try:
            T0 = float(th["reference_temperature_c"])
            coef = {n: [float(c) for c in cs] for n, cs in th["coefficients"].items()}
            sd = {n: [float("inf") if c is None else float(c) for c in cs]
                  for n, cs in th["stderr"].items()}
        except (KeyError, TypeError, ValueError, AttributeError):
            raise InputError(f"{self.source}: the thermal block needs "
                             "reference_temperature_c, coefficients and stderr (lists of "
                             "numbers per parameter)") from None
        if set(sd) != set(coef) or any(len(sd[n]) != len(coef[n]) for n in coef):
            raise InputError(f"{self.source}: the thermal block's stderr must give one number "
                             "(or null) per coefficient of each parameter")
        unknown = [n for n in coef if n not in self.parameters]
        if unknown:
            raise InputError(f"{self.source}: thermal coefficients of {unknown[0]!r}, which "
                             "is not a parameter of the file")
        dT = float(t) - T0
        params = dict(self.parameters)
        for n, cs in coef.items():
            params[n] += sum(c * dT ** (k + 1) for k, c in enumerate(cs))
        thermal_names = self._thermal_names()
        extra = {k: v for k, v in self.extra.items()
                 if k not in ("thermal", "pointing_uncertainty")}
        if isinstance(extra.get("units"), dict):
            extra["units"] = {k: v for k, v in extra["units"].items() if k not in thermal_names}
        stderr = dict(self.stderr)
        th_sd = {f"{n}_dT{k + 1}": s for n, ss in sd.items() for k, s in enumerate(ss)}
        c = self.extra.get("correlation")
        names = list(c["names"]) if isinstance(c, dict) and isinstance(c.get("names"), list) \
            else []
        note = None
        if names and all(f"{n}_dT{k + 1}" in names for n, cs in coef.items()
                         for k in range(len(cs))):
            # Carry the covariance through p(T) = p(T0) + Σ c_k dT^k (a linear map); a
            # direction of infinite variance only reaches the parameters that depend on it.
            sig = [th_sd[n] if n in th_sd else stderr.get(n) for n in names]
            C = covariance_from_file(c["matrix"], sig)
            keep = [n for n in names if n not in th_sd]
            A = np.zeros((len(keep), len(names)))
            for i, n in enumerate(keep):
                A[i, names.index(n)] = 1.0
                for k in range(len(coef.get(n, []))):
                    A[i, names.index(f"{n}_dT{k + 1}")] = dT ** (k + 1)
            inf = ~np.isfinite(np.diag(C))
            Cf = np.where(np.isfinite(C), C, 0.0)
            with np.errstate(invalid="ignore"):
                Cn = A @ Cf @ A.T
                touched = (A[:, inf] != 0).any(axis=1)
                Cn[touched, :] = Cn[:, touched] = np.nan
                Cn[touched, touched] = np.inf
                s_new = np.sqrt(np.diag(Cn))
                R = Cn / np.outer(s_new, s_new)
            for i, n in enumerate(keep):
                stderr[n] = float(s_new[i]) if np.isfinite(s_new[i]) else None
            extra["correlation"] = {"names": keep, "matrix": [
                [float(v) if np.isfinite(v) else None for v in row] for row in R]}
        else:
            # No correlation of p(T0) with its coefficients in the file: add their variances
            # as if independent (the stderr at T is then approximate, and says so).
            for n, cs in coef.items():
                s0 = stderr.get(n)
                if s0 is None:
                    continue
                var = s0 ** 2 + sum((sd[n][k] * dT ** (k + 1)) ** 2 for k in range(len(cs)))
                stderr[n] = float(np.sqrt(var)) if np.isfinite(var) else None
            extra.pop("correlation", None)
            note = ("the file has no correlation of the thermal coefficients: the stderr at "
                    "this temperature treats p(T0) and its slope as independent")
        fit = {**self.fit, "temperature_c": float(t), "reference_temperature_c": T0}
        if note:
            fit["temperature_note"] = note
        return Calibration(self.sensor, params, stderr, fit, extra, self.source,
                           self.camera_model)

    # -- files (starcal.io.calibration_json) -------------------------------------------
    @property
    def converged(self) -> bool:
        """Whether the file says the calibration can be used (``fit.converged``; a file without
        it, such as a simulation's truth, counts as usable)."""
        return self.fit.get("converged") is not False

    def check_usable(self, force: bool = False) -> str | None:
        """Refuse a calibration marked ``"converged": false`` unless ``force``.

        Returns
        -------
        str or None
            With ``force``, the warning to give; None when the calibration is usable.

        Raises
        ------
        ConvergenceError
            Naming the file and what went wrong, unless ``force``.
        """
        if self.converged:
            return None
        why = self.fit.get("message") or "no reason given"
        text = (f"{self.source}: this calibration is marked \"converged\": false ({why}); its "
                "parameters are not to be trusted")
        if not force:
            raise ConvergenceError(text + "; re-calibrate, or pass --force to use it anyway")
        return text

    @property
    def kind(self) -> str:
        """``"lab"`` (a turntable calibration with the installation angles) or ``"sky"``."""
        return str(self.fit.get("kind") or ("lab" if self.has_installation else "sky"))

    @classmethod
    def from_result(cls, result, *, cv=None, selection=None, pointing=None) -> Calibration:
        """The calibration a :class:`~starcal.core.result.CalibrationResult` found (lab or sky).

        See :func:`starcal.io.calibration_json.fields_from_result`.
        """
        from .core.checks import require_type
        from .core.result import CalibrationResult

        require_type(result, CalibrationResult, "Calibration.from_result(result)")
        return cls(**calibration_json.fields_from_result(result, cv=cv, selection=selection,
                                                         pointing=pointing))

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of the file."""
        return calibration_json.to_dict(self)

    def to_json(self) -> str:
        """The text of the JSON file (no NaN or infinity: those are written as null)."""
        return calibration_json.dumps(self)

    def save(self, path: str | os.PathLike) -> None:
        """Write the JSON file atomically."""
        calibration_json.save(self, path)

    @classmethod
    def load(cls, path: str | os.PathLike) -> Calibration:
        """Read a ``starcal.calibration/1`` JSON file, with a clear error for anything amiss."""
        return cls(**calibration_json.read_fields(path))

    @classmethod
    def from_dict(cls, d: Any, source: str = "<calibration>") -> Calibration:
        """A calibration from the parsed JSON of a file (see
        :func:`starcal.io.calibration_json.fields_from_dict` for what is checked)."""
        return cls(**calibration_json.fields_from_dict(d, source))
