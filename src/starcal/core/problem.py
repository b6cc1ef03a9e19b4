"""What solvers and the runner may ask of a calibration problem.

A problem is the model bound to measurements, seen through the *free vector* ``x``: the free
calibration parameters first (in :data:`~starcal.model.parameters.PARAMETER_NAMES` order),
then any nuisance parameters the kind of data needs (one attitude per night-sky image).  Where
the star directions come from (a turntable and collimator, or star catalogues and per-image
attitudes) is the problem's business: solvers and the runner see only this interface.

Residual vectors are component-major and weighted, ``(w (x̂ − x))_0 … _{N−1}, (w (ŷ − y))_0 …``,
so a point's two residuals are ``r[i]`` and ``r[N + i]``.

:class:`CalibrationProblem` is the solvers' contract
(:class:`~starcal.solvers.problem.LeastSquaresProblem`, defined with them, below this layer) and
what the runner needs to turn a solver's answer into a
:class:`~starcal.core.result.CalibrationResult`.

A problem may declare a block structure (:class:`~starcal.solvers.problem.BlockLayout`: shared parameters, then one
independent block of parameters per group of points, the night sky's attitude per image) and
give its Jacobian in blocks (``residuals_and_blocks``).  LM then never forms the dense
(2N × P) Jacobian (:mod:`starcal.solvers.schur`), and nothing else on the way to a result
does: the covariance is the problem's own (``covariance``), the result's ``jac`` is None.

:class:`starcal.lab.problem.LabProblem` and :class:`starcal.sky.problem.SkyProblem` implement
both; :class:`starcal.core.robust.RobustProblem` wraps either and is one too.
"""

from __future__ import annotations

from typing import Any, Mapping, Protocol

import numpy as np
from numpy.typing import NDArray

from ..model.parameters import Parameters
from ..model.sensor import Sensor
from ..solvers.problem import LeastSquaresProblem



Array = NDArray[np.float64]


class CalibrationProblem(LeastSquaresProblem, Protocol):
    """A problem that calibrates a sensor: what the runner needs beyond the solver's view.

    Attributes
    ----------
    kind : str
        ``"lab"`` or ``"sky"``.
    data : object
        The measurements (:class:`~starcal.lab.data.LabData`,
        :class:`~starcal.sky.data.SkyMatches`): ``x``, ``y``, ``source``, ``row_label(i)``,
        ``point_noun`` and ``outlier(i, residual_px, residual_sigma)``.
    sensor : Sensor
    parameters : Parameters
        The calibration parameters: start values, free flags, bounds.  Their free values are the
        first ``parameters.n_free`` entries of the free vector.
    units : mapping of str -> str
        The reported parameters (the keys, in order) and their units.
    n_points : int
    weights : ndarray, shape (N,)
        Per-point weights multiplying both residuals of a point.
    """

    kind: str
    data: Any
    sensor: Sensor
    parameters: Parameters
    units: Mapping[str, str]
    n_points: int
    weights: Array

    def x0(self) -> Array:
        """The free vector of the start values."""
        ...

    def pixel_residuals(self, x: Array) -> Array:
        """Unweighted residuals ``x̂ − x`` in px, shape ``(N, 2)``."""
        ...

    def directions(self, x: Array) -> Array:
        """Model unit direction of each point's star in the sensor frame, shape ``(N, 3)``."""
        ...

    def extra_values(self, x: Array) -> dict[str, float]:
        """Values of the ``extra_names`` parameters in their reported units (of ``units``)."""
        ...

    def covariance(self, x: Array, s2: float, warnings: list[str], *,
                   keep: NDArray[np.bool_] | None = None,
                   jac: Array | None = None) -> tuple[Array, Array]:
        """``s² (JᵀJ)⁻¹`` (:func:`~starcal.solvers.covariance.covariance_from_jacobian`) split in two.

        Parameters
        ----------
        x : ndarray, shape (P,)
        s2 : float
            Residual variance.
        warnings : list of str
            Appended to (undetermined directions).
        keep : ndarray of bool, shape (N,), optional
            The points whose rows count (a robust fit's unflagged points); default all.
        jac : ndarray, shape (2N, P), optional
            The plain Jacobian at ``x`` where the caller holds it (a dense problem need not
            evaluate it again).

        Returns
        -------
        cov : ndarray, shape (Pc, Pc)
            Over the free calibration parameters (``parameters.free_names`` then
            ``extra_names``), in the units of ``units``.
        nuisance_sd : ndarray, shape (P − Pc,)
            Standard errors of the remaining (nuisance) entries of the free vector.
        """
        ...

    def details(self, x: Array, nuisance_sd: Array, residuals: Array,
                angles_arcsec: Array) -> Any:
        """The kind's own part of the result (:class:`~starcal.sky.problem.SkyDetails`), or None."""
        ...

    # Optional: ``angular_errors(x) -> (N,)`` arcsec, for a problem whose points are not all
    # seen through ``parameters`` (sessions at several temperatures); the runner otherwise
    # unprojects the centroids through the result's parameters.

    def likely_causes(self, result: Any) -> tuple[str, ...]:
        """What the data say about why a fit is not believable (units, axes), one sentence
        each; asked by :func:`starcal.core.diagnosis.diagnose` only when a check failed."""
        ...
