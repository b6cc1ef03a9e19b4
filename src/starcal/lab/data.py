"""Turntable measurements: one centroid per turntable position."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def set_float_columns(obj: object, names: Iterable[str], n: int) -> None:
    """Make attributes of a frozen dataclass float arrays of one length (for ``__post_init__``).

    Parameters
    ----------
    obj : object
        The (frozen) dataclass instance.
    names : iterable of str
        Attributes to convert; those that are None (optional, absent) stay None.
    n : int
        The length each must have.

    Raises
    ------
    ValueError
        An attribute whose shape is not ``(n,)``.
    """
    for a in names:
        v = getattr(obj, a)
        if v is not None:
            v = np.asarray(v, dtype=float)
            if v.shape != (n,):
                raise ValueError(f"{a} has shape {v.shape}, expected ({n},)")
            # Frozen dataclasses refuse ordinary assignment, even in __post_init__.
            object.__setattr__(obj, a, v)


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
