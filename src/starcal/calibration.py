"""A calibration as downstream code uses it: load the JSON file, map pixels <-> directions.

File format ``starcal.calibration/1`` (MODEL.md §8)::

    {"format": "starcal.calibration/1",
     "sensor": {"pixel_size_mm": [Dx, Dy], "resolution_px": [width, height]},
     "parameters": {"f": ..., ..., "alpha": ..., "beta": ...},
     "stderr": {...free parameters only...},
     "fit": {"method": ..., "rms_px": ..., "n_points": ..., "converged": ..., ...}}

Further keys written here: ``sensor.focal_length_nominal_mm``, ``correlation`` (names and
matrix of the free parameters), ``outliers`` (the flagged positions: index, file line, angles,
centroid, residual in px and in robust σ; see :mod:`starcal.core.robust`) and, in ``fit``, the
solver's status, message and counts, the seed of its random numbers (``seed``), the residual
scale (``sigma_px`` in px, or ``residual_scale``, dimensionless, for a weighted fit), the loss
(``loss``, ``loss_scale_px``) and ``robust_sigma_px``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ConvergenceError, InputError
from .io.atomic import write_text
from .model import camera
from .model.parameters import PARAMETER_NAMES
from .model.sensor import Sensor

FORMAT = "starcal.calibration/1"
#: Parameters a file must give (MODEL.md §8); night-sky files omit the installation angles.
_REQUIRED = ("f", "u0", "v0", "q1", "q2", "p1", "p2")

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
    """

    sensor: Sensor
    parameters: dict[str, float]
    stderr: dict[str, float | None] = field(default_factory=dict)
    fit: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    # -- conversions ----------------------------------------------------------------------
    def _intrinsics(self) -> list[float]:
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
        un = camera.unproject(x, y, *self._intrinsics())  # its mask excludes roots beyond a fold
        return un.V, np.asarray(un.converged, dtype=bool)

    @property
    def has_installation(self) -> bool:
        """Whether the file holds the installation angles (a lab calibration)."""
        return all(n in self.parameters for n in ("phi1", "phi2", "phi3"))

    def lab_parameters(self, free: Any = None):
        """The full :class:`~starcal.model.parameters.Parameters` of a lab calibration.

        ``free`` defaults to the parameters that have a stderr in the file (those the fit
        estimated).  Raises :class:`InputError` when the installation angles are missing.
        """
        from .model.parameters import Parameters

        if not self.has_installation:
            raise InputError("the calibration holds no installation angles (phi1, phi2, phi3): "
                             "it is not a lab calibration, so it cannot predict turntable data")
        values = {k: v for k, v in self.parameters.items() if k in PARAMETER_NAMES}
        values.setdefault("Dx", self.sensor.pixel_size_mm[0])
        values.setdefault("Dy", self.sensor.pixel_size_mm[1])
        if free is None:
            free = [n for n in PARAMETER_NAMES if n in self.stderr]
        return Parameters.from_dict(self.sensor, values, free)

    def pixel_to_vector(self, x: ArrayLike, y: ArrayLike) -> Array:
        """Unit directions in the sensor frame of pixels (x column, y row), shape ``(..., 3)``.

        Raises
        ------
        ConvergenceError
            Where the iterative undistortion did not converge (a pixel far outside the
            region where the distortion model is invertible).
        """
        V, ok = self.unproject(x, y)
        if not np.all(ok):
            bad = int(np.size(ok) - np.count_nonzero(ok))
            raise ConvergenceError(f"undistortion did not converge for {bad} pixel(s); they lie "
                                   "where the distortion model cannot be inverted")
        return V

    def vector_to_pixel(self, V: ArrayLike) -> Array:
        """Pixels (x, y) of sensor-frame directions ``V`` (..., 3), shape ``(..., 2)``.

        Raises
        ------
        InputError
            A direction with V3 <= 0 (behind the sensor).
        """
        V = np.asarray(V, dtype=float)
        if V.shape[-1:] != (3,):
            raise InputError(f"directions must have 3 components, got shape {V.shape}")
        if np.any(~(V[..., 2] > 0)):
            raise InputError("a direction has V3 <= 0: it is behind the sensor")
        x, y = camera.project(V, *self._intrinsics())
        return np.stack([x, y], axis=-1)

    # -- files ----------------------------------------------------------------------------
    @classmethod
    def from_result(cls, result) -> Calibration:
        """The calibration a :class:`~starcal.core.result.CalibrationResult` found.

        ``fit`` records the seed of the method's random numbers (``seed``), so that the fit
        can be repeated, and the residual scale: ``sigma_px`` (px; per frame when positions are
        weighted by their frame counts) or ``residual_scale`` (dimensionless, about 1 when the
        given σ are right) for a fit weighted by σ; ``weights`` says which.
        """
        seed = getattr(result, "seed", None)
        scale_key = "residual_scale" if getattr(result, "sigma_is_scale", False) else "sigma_px"
        fit = {"method": result.method, "rms_px": result.rms, "n_points": result.n_points,
               "converged": bool(result.success), "status": result.status,
               "message": result.message, "n_free": result.n_free,
               "seed": int(seed) if seed is not None else None,
               "weights": getattr(result, "weight_source", None),
               scale_key: result.sigma_px, "iterations": result.nit,
               "function_evaluations": result.nfev, "jacobian_evaluations": result.njev,
               "loss": getattr(result, "loss", "linear"),
               "loss_scale_px": getattr(result, "loss_scale", None),
               "robust_sigma_px": getattr(result, "robust_sigma_px", None),
               "noise_px": _noise_px(result)}
        extra = {"correlation": {"names": list(result.free_names),
                                 "matrix": _jsonable(result.correlation)}}
        if getattr(result, "flagged", None) is not None:
            from .core.robust import FLAG_THRESHOLD

            extra["outliers"] = {"threshold_robust_sigma": FLAG_THRESHOLD,
                                 "flagged": [_jsonable(dataclasses.asdict(o))
                                             for o in result.outliers]}
        return cls(result.sensor, dict(result.params), dict(result.stderr), fit, extra)

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "format": FORMAT,
            "sensor": {"pixel_size_mm": list(self.sensor.pixel_size_mm),
                       "resolution_px": list(self.sensor.resolution_px),
                       "focal_length_nominal_mm": self.sensor.focal_length_mm},
            "parameters": {k: float(v) for k, v in self.parameters.items()},
            "stderr": {k: _jsonable(v) for k, v in self.stderr.items()},
            "fit": {k: _jsonable(v) for k, v in self.fit.items()},
        }
        d.update(self.extra)
        return d

    def to_json(self) -> str:
        """The text of the JSON file (no NaN or infinity: those are written as null)."""
        return json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n"

    def save(self, path: str | os.PathLike) -> None:
        """Write the JSON file atomically."""
        write_text(path, self.to_json())

    @classmethod
    def load(cls, path: str | os.PathLike) -> Calibration:
        """Read a ``starcal.calibration/1`` JSON file, with a clear error for anything amiss."""
        p = Path(path)
        try:
            d = json.loads(p.read_text(encoding="utf-8-sig"))  # a BOM from an editor is harmless
        except FileNotFoundError:
            raise InputError(f"{p}: no such file") from None
        except IsADirectoryError:
            raise InputError(f"{p}: is a folder, not a calibration JSON file") from None
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise InputError(f"{p}: not a JSON file ({e})") from None
        except OSError as e:
            raise InputError(f"{p}: cannot read ({e.strerror})") from None
        return cls.from_dict(d, str(p))

    @classmethod
    def from_dict(cls, d: Any, source: str = "<calibration>") -> Calibration:
        """A calibration from the parsed JSON of a ``starcal.calibration/1`` file.

        Every section is type-checked, so that a malformed file is one :class:`InputError`
        naming ``source`` and the key, never a crash later or a silently changed value.

        Parameters
        ----------
        d : any
            The parsed JSON.
        source : str
            File name for messages.

        Returns
        -------
        Calibration

        Raises
        ------
        InputError
            Not a calibration; a section that is not an object; a sensor that is not
            ``pixel_size_mm`` 2 positive finite numbers and ``resolution_px`` 2 whole numbers; a
            parameter missing, not a finite number, or ``f`` (``Dx``, ``Dy``) not positive; a
            stderr that is not a number >= 0 or null, or names no parameter; a ``fit`` entry of
            the wrong type.
        """
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise InputError(f"{source}: not a starcal calibration (expected \"format\": "
                             f"\"{FORMAT}\")")
        s = _section(d, "sensor", source, required=True)
        p = _section(d, "parameters", source, required=True)
        params: dict[str, float] = {}
        for k, v in p.items():
            params[k] = _number(v, f"parameters.{k}", source,
                                positive=k in _POSITIVE_PARAMETERS)
        missing = [k for k in _REQUIRED if k not in params]
        if missing:
            raise InputError(f"{source}: parameters lack {', '.join(missing)}")
        pixel = _pair(s, "pixel_size_mm", source, lambda v, w: _number(v, w, source,
                                                                       positive=True))
        res = _pair(s, "resolution_px", source, lambda v, w: _whole(v, w, source))
        f_nominal = (_number(s["focal_length_nominal_mm"], "sensor.focal_length_nominal_mm",
                             source, positive=True)
                     if s.get("focal_length_nominal_mm") is not None else params["f"])
        try:
            sensor = Sensor(pixel, res, f_nominal)
        except InputError as e:  # a range the Sensor refuses (e.g. a 1-px detector)
            raise InputError(f"{source}: sensor: {e}") from None
        stderr: dict[str, float | None] = {}
        for k, v in _section(d, "stderr", source).items():
            if k not in params:
                raise InputError(f"{source}: stderr.{k}: no such parameter in \"parameters\"")
            stderr[k] = None if v is None else _number(v, f"stderr.{k}", source, nonneg=True)
        fit = _section(d, "fit", source)
        for k, kind in _FIT_TYPES.items():
            if fit.get(k) is not None:
                _check_fit_value(fit[k], k, kind, source)
        unknown = [k for k in params if k not in PARAMETER_NAMES]
        extra = {k: v for k, v in d.items()
                 if k not in ("format", "sensor", "parameters", "stderr", "fit")}
        if unknown:
            extra.setdefault("unknown_parameters", unknown)
        return cls(sensor, params, stderr, dict(fit), extra)


#: Parameters that are lengths or scales: zero or negative is nonsense (f = -35 mm).
_POSITIVE_PARAMETERS = frozenset({"f", "Dx", "Dy"})

#: Types of the ``fit`` entries that code reads or MODEL.md §8 lists; each may also be null.
_FIT_TYPES = {"method": "str", "rms_px": "nonneg", "n_points": "count", "converged": "bool",
              "noise_px": "nonneg", "sigma_px": "nonneg", "residual_scale": "nonneg",
              "n_free": "count", "seed": "count"}


def _type_name(v: Any) -> str:
    return {dict: "an object", list: "a list", str: "a string", bool: "a boolean",
            type(None): "null"}.get(type(v), type(v).__name__)


def _section(d: dict, key: str, source: str, required: bool = False) -> dict:
    # A section must be a JSON object; optional ones may be absent.
    if key not in d:
        if required:
            raise InputError(f"{source}: no \"{key}\" section")
        return {}
    v = d[key]
    if not isinstance(v, dict):
        raise InputError(f"{source}: \"{key}\" must be an object, got {_type_name(v)}")
    return v


def _number(v: Any, where: str, source: str, *, positive: bool = False,
            nonneg: bool = False) -> float:
    # JSON true/false are ints to Python: refuse them, or "f": true would be 1 mm.
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise InputError(f"{source}: {where} must be a number, got {_type_name(v)} {v!r}")
    try:
        x = float(v)
    except OverflowError:  # an integer beyond float range
        x = math.inf
    if not math.isfinite(x):
        raise InputError(f"{source}: {where} is {v!r}, not a finite number")
    if positive and not x > 0:
        raise InputError(f"{source}: {where} must be > 0, got {v!r}")
    if nonneg and x < 0:
        raise InputError(f"{source}: {where} must be >= 0, got {v!r}")
    return x


def _whole(v: Any, where: str, source: str) -> int:
    # 1024.0 is a whole number; 1024.7 must not be truncated to 1024 without a word.
    if isinstance(v, float) and math.isfinite(v) and v.is_integer():
        return int(v)
    if isinstance(v, bool) or not isinstance(v, int):
        raise InputError(f"{source}: {where} must be a whole number, got {v!r}")
    return v


def _pair(s: dict, key: str, source: str, item) -> tuple:
    where = f"sensor.{key}"
    if key not in s:
        raise InputError(f"{source}: {where} is missing")
    v = s[key]
    if not isinstance(v, list) or len(v) != 2:
        raise InputError(f"{source}: {where} must be a list of 2 numbers, got {v!r}")
    return tuple(item(x, f"{where}[{i}]") for i, x in enumerate(v))


def _check_fit_value(v: Any, key: str, kind: str, source: str) -> None:
    where = f"fit.{key}"
    if kind == "str":
        ok = isinstance(v, str)
    elif kind == "bool":
        ok = isinstance(v, bool)
    elif kind == "count":
        ok = isinstance(v, int) and not isinstance(v, bool) and v >= 0
    else:
        _number(v, where, source, nonneg=True)
        return
    if not ok:
        want = {"str": "a string", "bool": "true or false",
                "count": "a whole number >= 0"}[kind]
        raise InputError(f"{source}: {where} must be {want} or null, got {v!r}")


def _noise_px(result) -> float:
    # Per-axis centroid noise in px implied by the unflagged residuals, whatever the weights:
    # RMS_in² = σ² (2 N_in − P) / N_in at the optimum (MODEL.md §5).
    r = np.asarray(result.residuals, dtype=float)
    flagged = getattr(result, "flagged", None)
    if flagged is not None:
        r = r[~np.asarray(flagged, dtype=bool)]
    n, p = len(r), int(result.n_free)
    if 2 * n <= p:
        return math.nan
    return float(math.sqrt(np.sum(r * r) / (2 * n - p)))


def _jsonable(v: Any) -> Any:
    # JSON has no inf/NaN: an undetermined stderr is written as null.
    if isinstance(v, np.ndarray):
        return [_jsonable(x) for x in v.tolist()]
    if isinstance(v, list):
        return [_jsonable(x) for x in v]
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    return v
