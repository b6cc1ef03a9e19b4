"""A calibration as downstream code uses it: load the JSON file, map pixels <-> directions.

The file format ``starcal.calibration/1`` (MODEL.md §8) is read and written by
:mod:`starcal.io.calibration_json`, the same for lab and night-sky calibrations.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ConvergenceError, InputError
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
    """

    sensor: Sensor
    parameters: dict[str, float]
    stderr: dict[str, float | None] = field(default_factory=dict)
    fit: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
    source: str = field(default="<calibration>", compare=False)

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
        return all(n in self.parameters for n in INSTALLATION)

    def lab_parameters(self, free: Any = None):
        """The full :class:`~starcal.model.parameters.Parameters` of a lab calibration.

        ``free`` defaults to the parameters that have a stderr in the file (those the fit
        estimated).  Raises :class:`InputError` when the installation angles are missing.
        """
        from .model.parameters import Parameters

        if not self.has_installation:
            raise InputError(f"{self.source}: a {self.kind} calibration, without the "
                             "installation angles (phi1, phi2, phi3): it cannot predict "
                             "turntable data")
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
    def from_result(cls, result, *, cv=None, selection=None) -> Calibration:
        """The calibration a :class:`~starcal.core.result.CalibrationResult` found (lab or sky).

        See :func:`starcal.io.calibration_json.from_result`.
        """
        return calibration_json.from_result(result, cv=cv, selection=selection)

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
        return calibration_json.load(path)

    @classmethod
    def from_dict(cls, d: Any, source: str = "<calibration>") -> Calibration:
        """A calibration from the parsed JSON of a file (see
        :func:`starcal.io.calibration_json.from_dict` for what is checked)."""
        return calibration_json.from_dict(d, source)
