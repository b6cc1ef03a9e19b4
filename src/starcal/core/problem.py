"""What solvers and the runner may ask of a calibration problem.

A problem is the model bound to measurements, seen through the *free vector* ``x``: the free
calibration parameters first (in :data:`~starcal.model.parameters.PARAMETER_NAMES` order),
then any nuisance parameters the kind of data needs (one attitude per night-sky image).  Where
the star directions come from (a turntable and collimator, or star catalogues and per-image
attitudes) is the problem's business: solvers and the runner see only this interface.

Residual vectors are component-major and weighted, ``(w (x̂ − x))_0 … _{N−1}, (w (ŷ − y))_0 …``,
so a point's two residuals are ``r[i]`` and ``r[N + i]``.

Two protocols:

- :class:`LeastSquaresProblem` is all a solver uses (residuals, Jacobian, a batched evaluation
  for population methods, bounds) and what the noise test of the hybrid reads (the detector
  positions of the residuals and which of them share a systematic error);
- :class:`CalibrationProblem` adds what the runner needs to turn a solver's answer into a
  :class:`~starcal.core.result.CalibrationResult`.

A problem may declare a block structure (:class:`BlockLayout`: shared parameters, then one
independent block of parameters per group of points, the night sky's attitude per image) and
give its Jacobian in blocks (``residuals_and_blocks``).  LM then never forms the dense
(2N × P) Jacobian (:mod:`starcal.solvers.schur`), and nothing else on the way to a result
does: the covariance is the problem's own (``covariance``), the result's ``jac`` is None.

:class:`starcal.lab.problem.LabProblem` and :class:`starcal.sky.problem.SkyProblem` implement
both; :class:`starcal.core.robust.RobustProblem` wraps either and is one too.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Protocol

import numpy as np
from numpy.typing import NDArray

from ..model.parameters import Parameters
from ..model.sensor import Sensor

Array = NDArray[np.float64]


@dataclass(frozen=True)
class BlockLayout:
    """The block structure of a free vector ``[shared (p), block 0 (m), block 1 (m), ...]``.

    Point ``i``'s two residuals depend on the shared parameters and on block ``block[i]``
    only.

    Attributes
    ----------
    n_shared : int
        p, the shared parameters at the head of the free vector.
    block_size : int
        m, parameters per block.
    block : ndarray of int, shape (N,)
        Each point's block, 0 .. K-1.
    n_blocks : int
        K.
    """

    n_shared: int
    block_size: int
    block: NDArray[np.int64]
    n_blocks: int


class LeastSquaresProblem(Protocol):
    """What a solver may ask of a problem.  ``x`` is always the free vector, shape ``(P,)``.

    Attributes
    ----------
    n_free : int
        P, the length of the free vector.
    n_residuals : int
        ``2 N``.
    lower, upper : ndarray, shape (P,)
        Bounds of the free vector (the search box of global methods).
    free_names : tuple of str, length P
        A name per entry of the free vector.
    scales : ndarray, shape (P,)
        A typical magnitude of each free parameter's variation (the box's width): the unit in
        which a step counts as large.
    positions : ndarray, shape (N, 2)
        Where on the detector each point's residuals are (px): residual fields of a wrong model
        are smooth over the detector, noise is not.
    groups : ndarray of int, shape (N,), or None
        Points that share a systematic error beyond their detector position (the stars of one
        image share its attitude); None: all points form one group.
    block_layout : BlockLayout or None, optional
        The block structure, where the problem has one and gives ``residuals_and_blocks(x) ->
        (r (2N,), Js (2N, p), Jb (2N, m))``, the Jacobian's rows of the shared parameters and
        of each point's own block.  Absent (or None) for a dense problem.
    lm_damping : float, optional
        The initial LM damping the problem's start warrants (:func:`starcal.solvers.lm.solve`
        without ``c1``); absent: the paper's 0.01.
    """

    n_free: int
    n_residuals: int
    lower: Array
    upper: Array
    free_names: tuple[str, ...]
    scales: Array
    positions: Array
    groups: NDArray[np.int64] | None

    def residuals(self, x: Array) -> Array:
        """Weighted residuals, shape ``(2N,)``; +inf where a point has no pixel."""
        ...

    def residuals_and_jacobian(self, x: Array) -> tuple[Array, Array]:
        """Weighted residuals ``(2N,)`` and their Jacobian ``(2N, P)`` (a block problem may
        refuse where that would not fit in memory)."""
        ...

    def residuals_batch(self, X: Array) -> Array:
        """Weighted residuals of a population ``(M, P)`` -> ``(M, 2N)``."""
        ...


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
        """``s² (JᵀJ)⁻¹`` (:func:`~starcal.core.covariance.covariance_from_jacobian`) split in two.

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

    def likely_causes(self, result: Any) -> tuple[str, ...]:
        """What the data say about why a fit is not believable (units, axes), one sentence
        each; asked by :func:`starcal.core.diagnosis.diagnose` only when a check failed."""
        ...


def inf_where_nan(r: Array) -> Array:
    """``r`` with NaN replaced by +inf, in place: a point with no pixel (behind the sensor)
    makes the objective infinite, so that no solver accepts it."""
    if not np.isfinite(r).all():
        r[np.isnan(r)] = np.inf
    return r


__all__ = ["BlockLayout", "CalibrationProblem", "LeastSquaresProblem", "inf_where_nan"]
