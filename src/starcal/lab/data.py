"""Turntable measurements: one centroid per turntable position."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..core.checks import set_float_columns
from ..core.robust import Outlier

Array = NDArray[np.float64]


@dataclass(frozen=True)
class LabData:
    """Star centroids measured at turntable positions.

    Attributes
    ----------
    theta1, theta2 : ndarray, shape (N,)
        Turntable angles in rad (outer/horizontal axis Y, inner/vertical axis X).
    x, y : ndarray, shape (N,)
        Observed centroid, column and row, in px.
    sigma : ndarray, shape (N,) or None
        Per-position centroid standard deviation in px (per axis), where known.
    n_frames : ndarray of int, shape (N,) or None
        Frames averaged into each position, where known.
    source : str
        Where the data came from (a file name, or ``"simulation"``), used in messages.
    rows : ndarray of int, shape (N,) or None
        The file's line number of each position, for messages that name a row.
    """

    theta1: Array
    theta2: Array
    x: Array
    y: Array
    sigma: Array | None = None
    n_frames: NDArray[np.int64] | None = None
    source: str = "data"
    rows: NDArray[np.int64] | None = field(default=None, repr=False)

    #: What messages call one of the points.
    point_noun = "position"

    def __post_init__(self) -> None:
        set_float_columns(self, ("theta1", "theta2", "x", "y", "sigma"), len(self.theta1))
        for a in ("n_frames", "rows"):
            v = getattr(self, a)
            if v is not None:
                object.__setattr__(self, a, np.asarray(v, dtype=np.int64))

    def __len__(self) -> int:
        return len(self.theta1)

    @property
    def xy(self) -> Array:
        """Observed centroids, shape (N, 2), px."""
        return np.column_stack([self.x, self.y])

    def subset(self, index) -> "LabData":
        """The positions selected by ``index`` (mask or integer array)."""
        pick = lambda a: None if a is None else a[index]  # noqa: E731
        return LabData(self.theta1[index], self.theta2[index], self.x[index], self.y[index],
                       pick(self.sigma), pick(self.n_frames), self.source, pick(self.rows))

    def row_label(self, i: int) -> str:
        """How messages name position ``i``: the file's line where known."""
        if self.rows is not None:
            return f"{self.source}, line {int(self.rows[i])}"
        return f"{self.source}, position {i}"

    def outlier(self, i: int, residual_px: float, residual_sigma: float) -> "LabOutlier":
        """The record of position ``i`` flagged as an outlier."""
        return LabOutlier.of(self, i, residual_px, residual_sigma,
                             theta1_deg=math.degrees(float(self.theta1[i])),
                             theta2_deg=math.degrees(float(self.theta2[i])))


@dataclass(frozen=True)
class LabOutlier(Outlier):
    """A flagged turntable position: an :class:`~starcal.core.robust.Outlier` and its angles.

    Attributes
    ----------
    theta1_deg, theta2_deg : float
        Turntable angles, degrees.
    """

    theta1_deg: float
    theta2_deg: float

    def what(self) -> str:
        return f"theta ({self.theta1_deg:.6g}, {self.theta2_deg:.6g}) deg, {super().what()}"
