"""What a calibration command returns: the fit with everything computed from it once."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

from ..calibration import Calibration
from ..core.pointing import PointingOutcome, result_pointing


@dataclass(frozen=True)
class NoiseFloor:
    """The statistical floor at a stated centroid noise (MODEL.md §5), lab or sky.

    Attributes
    ----------
    label : str
        The stated σ as the user gave it (``"0.04 px per frame"``).
    floor_px : float
        The RMS an optimal fit reaches at that σ: ``σ √((2N − P) / 2N)``, px.
    ratio : float
        The fit's RMS over the floor (1 at the limit).
    test : NoiseTest or None
        The diagnosis's χ² test of the residuals against that σ.
    """

    label: str
    floor_px: float
    ratio: float
    test: Any = None


@dataclass(frozen=True)
class CalibrationOutcome:
    """A calibration command's result: the fit and what was computed from it, once.

    Attributes
    ----------
    result : CalibrationResult
        The calibration (the chosen one, after a model selection).
    cv : CrossValidation or None
        Its held-out check.
    selection : Selection or None
        The model selection that chose it (``--model auto``, ``--camera-model auto``).
    pointing : PointingOutcome
        The pointing-uncertainty map of ``result`` (and of the correction's own coefficients,
        where there is one), or why there is none; computed once for the console, the JSON and
        the report.
    floor : NoiseFloor or None
        The statistical floor at a stated noise (``--noise``).
    images : ImagesResult or None
        How the stars were found, for ``calibrate-sky --images``.
    warnings : tuple of str
        The workflow's own warnings (the fit's are ``result.warnings``), said after the fit.
    correction : LabCorrection or None
        The correction on top of the camera model and how it was chosen (``--correction``;
        :mod:`starcal.lab.correction`), or None where none was asked for.
    """

    result: Any
    cv: Any = None
    selection: Any = None
    pointing: PointingOutcome = field(default=None)  # type: ignore[assignment]
    floor: NoiseFloor | None = None
    images: Any = None
    warnings: tuple[str, ...] = ()
    correction: Any = None

    def __post_init__(self) -> None:
        if self.pointing is None:  # with the correction's own uncertainty where there is one
            c = None if self.correction is None else self.correction.correction
            object.__setattr__(self, "pointing", result_pointing(self.result, correction=c))

    @property
    def usable(self) -> bool:
        """The calibration converged, is believable, and every held-out fold converged."""
        return bool(self.result.success and (self.cv is None or self.cv.converged))

    @cached_property
    def calibration(self) -> Calibration:
        """The calibration file's content (with the cross-validation, the model selection,
        the pointing map and, from images, the record of how the stars were found)."""
        cal = Calibration.from_result(self.result, cv=self.cv, selection=self.selection,
                                      pointing=self.pointing)
        if self.images is not None:
            cal.extra["images"] = self.images.as_json()
        if self.correction is not None:
            from ..io.calibration_json import jsonable

            c = self.correction.correction
            cal.extra["correction"] = None if c is None else jsonable(c.to_json())
            cal.extra["correction_selection"] = jsonable(self.correction.selection)
        return cal


__all__ = ["CalibrationOutcome", "NoiseFloor"]
