"""A calibration as downstream code uses it: load the JSON file, map pixels <-> directions.

File format ``starcal.calibration/1`` (MODEL.md §8)::

    {"format": "starcal.calibration/1",
     "sensor": {"pixel_size_mm": [Dx, Dy], "resolution_px": [width, height]},
     "parameters": {"f": ..., ..., "alpha": ..., "beta": ...},
     "stderr": {...free parameters only...},
     "fit": {"method": ..., "rms_px": ..., "n_points": ..., "converged": ..., ...}}

Further keys written here: ``sensor.focal_length_nominal_mm``, ``correlation`` (names and
matrix of the free parameters), ``outliers`` (the flagged positions: index, file line, angles,
centroid, residual in px and in robust σ; see :mod:`starcal.robust`) and, in ``fit``, the
solver's status, message and counts, the loss (``loss``, ``loss_scale_px``) and
``robust_sigma_px``.
"""

from __future__ import annotations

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
    stderr : dict[str, float]
    fit : dict
        How it was obtained (method, rms_px, n_points, converged, ...).
    extra : dict
        Other top-level keys of the file, kept as read.
    """

    sensor: Sensor
    parameters: dict[str, float]
    stderr: dict[str, float] = field(default_factory=dict)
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
    def from_result(cls, result) -> "Calibration":
        """The calibration a :class:`~starcal.result.CalibrationResult` found."""
        fit = {"method": result.method, "rms_px": result.rms, "n_points": result.n_points,
               "converged": bool(result.success), "status": result.status,
               "message": result.message, "n_free": result.n_free,
               "sigma_px": result.sigma_px, "iterations": result.nit,
               "function_evaluations": result.nfev, "jacobian_evaluations": result.njev,
               "loss": getattr(result, "loss", "linear"),
               "loss_scale_px": getattr(result, "loss_scale", None),
               "robust_sigma_px": getattr(result, "robust_sigma_px", None),
               "noise_px": _noise_px(result)}
        extra = {"correlation": {"names": list(result.free_names),
                                 "matrix": _jsonable(result.correlation)}}
        if getattr(result, "flagged", None) is not None:
            from .robust import FLAG_THRESHOLD

            extra["outliers"] = {"threshold_robust_sigma": FLAG_THRESHOLD,
                                 "flagged": _jsonable(list(result.outliers))}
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

    def save(self, path: str | os.PathLike) -> None:
        """Write the JSON file atomically."""
        write_text(path, json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n")

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Calibration":
        """Read a ``starcal.calibration/1`` JSON file, with a clear error for anything amiss."""
        p = Path(path)
        try:
            d = json.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise InputError(f"{p}: no such file") from None
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise InputError(f"{p}: not a JSON file ({e})") from None
        except OSError as e:
            raise InputError(f"{p}: cannot read ({e.strerror})") from None
        return cls.from_dict(d, str(p))

    @classmethod
    def from_dict(cls, d: Any, source: str = "<calibration>") -> "Calibration":
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise InputError(f"{source}: not a starcal calibration (expected \"format\": "
                             f"\"{FORMAT}\")")
        try:
            s = d["sensor"]
            sensor = Sensor(tuple(float(v) for v in s["pixel_size_mm"]),
                            tuple(int(v) for v in s["resolution_px"]),
                            float(s.get("focal_length_nominal_mm",
                                        d["parameters"].get("f", 1.0))))
            params = {k: float(v) for k, v in d["parameters"].items()}
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(f"{source}: malformed sensor or parameters ({e!r})") from None
        unknown = [k for k in params if k not in PARAMETER_NAMES]
        missing = [k for k in _REQUIRED if k not in params]
        if missing:
            raise InputError(f"{source}: parameters lack {', '.join(missing)}")
        if any(not math.isfinite(v) for v in params.values()):
            raise InputError(f"{source}: a parameter is not a finite number")
        extra = {k: v for k, v in d.items()
                 if k not in ("format", "sensor", "parameters", "stderr", "fit")}
        if unknown:
            extra.setdefault("unknown_parameters", unknown)
        return cls(sensor, params, dict(d.get("stderr", {})), dict(d.get("fit", {})), extra)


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
