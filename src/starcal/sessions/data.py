"""Sessions of turntable data: one camera calibrated across remounts and temperatures.

A :class:`Session` is one data set taken in one mounting of the sensor (its own installation
angles), optionally at a known temperature; :class:`SessionsData` is the sessions of one
calibration, seen by the runner as one set of points (``x``, ``y``, ``row_label``,
``outlier``) that remembers each point's session.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError
from ..lab.data import LabData, LabOutlier

Array = NDArray[np.float64]


def thermal_name(name: str, degree: int) -> str:
    """The name of the degree-``degree`` thermal coefficient of parameter ``name``
    (``f_dT1``: mm per deg C of f)."""
    return f"{name}_dT{degree}"


@dataclass(frozen=True)
class Session:
    """One mounting of the sensor on the turntable.

    Attributes
    ----------
    name : str
        How results name it (the file's stem).
    data : LabData
    temperature_c : float or None
        The sensor's temperature through the session, deg C, where known.
    """

    name: str
    data: LabData
    temperature_c: float | None = None

    def __post_init__(self) -> None:
        t = self.temperature_c
        if t is not None and not (isinstance(t, (int, float)) and math.isfinite(t)
                                  and -273.15 < t < 1000):
            raise InputError(f"session {self.name} ({self.data.source}): temperature {t!r} "
                             "deg C is not a sensor's temperature (-273.15 to 1000)")


@dataclass(frozen=True)
class SessionOutlier(LabOutlier):
    """A flagged position of one session (its name beside the turntable angles)."""

    session: str = ""

    def where(self) -> str:
        return f"session {self.session}, {super().where()}"


@dataclass(frozen=True)
class SessionsData:
    """The sessions of one calibration, as one set of points in session order.

    Attributes
    ----------
    sessions : tuple of Session
        At least one; names unique.
    """

    sessions: tuple[Session, ...]
    #: What messages call one of the points.
    point_noun = "position"

    def __post_init__(self) -> None:
        object.__setattr__(self, "sessions", tuple(self.sessions))
        if not self.sessions:
            raise InputError("no session to calibrate")
        names = [s.name for s in self.sessions]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise InputError(f"two sessions are named {twice[0]!r}: give each file its own "
                             "name")
        for col, what in (("sigma", "sigma_px"), ("n_frames", "n_frames")):
            have = [getattr(s.data, col) is not None for s in self.sessions]
            if any(have) and not all(have):
                given = self.sessions[have.index(True)]
                lacking = self.sessions[have.index(False)]
                raise InputError(f"{lacking.data.source}: no {what} column, but "
                                 f"{given.data.source} has one: the sessions would be weighted "
                                 f"unlike each other; give {what} in every file or in none")

    @cached_property
    def combined(self) -> LabData:
        """Every session's positions in one :class:`LabData` (rows: each file's lines)."""
        ds = [s.data for s in self.sessions]
        cat = lambda a: (None if any(getattr(d, a) is None for d in ds)  # noqa: E731
                         else np.concatenate([getattr(d, a) for d in ds]))
        return LabData(cat("theta1"), cat("theta2"), cat("x"), cat("y"), cat("sigma"),
                       cat("n_frames"), self.source, cat("rows"))

    @cached_property
    def session(self) -> NDArray[np.int64]:
        """Each point's session, 0 .. S-1, shape (N,)."""
        return np.repeat(np.arange(self.n_sessions), [len(s.data) for s in self.sessions])

    @cached_property
    def offsets(self) -> NDArray[np.int64]:
        """The first point of each session, shape (S + 1,) (the last entry is N)."""
        return np.concatenate([[0], np.cumsum([len(s.data) for s in self.sessions])])

    @property
    def n_sessions(self) -> int:
        return len(self.sessions)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.sessions)

    @property
    def temperatures(self) -> tuple[float | None, ...]:
        """Each session's temperature, deg C (None where unknown)."""
        return tuple(s.temperature_c for s in self.sessions)

    @property
    def source(self) -> str:
        return ", ".join(s.data.source for s in self.sessions)

    def __len__(self) -> int:
        return int(self.offsets[-1])

    # The columns of the combined data, for the runner and the checks.
    x = property(lambda self: self.combined.x)
    y = property(lambda self: self.combined.y)
    xy = property(lambda self: self.combined.xy)
    sigma = property(lambda self: self.combined.sigma)
    n_frames = property(lambda self: self.combined.n_frames)
    rows = property(lambda self: self.combined.rows)
    theta1 = property(lambda self: self.combined.theta1)
    theta2 = property(lambda self: self.combined.theta2)

    def local(self, i: int) -> tuple[int, int]:
        """Point ``i``'s session and its index within the session."""
        s = int(self.session[i])
        return s, int(i - self.offsets[s])

    def row_label(self, i: int) -> str:
        """How messages name point ``i``: its session's file and line."""
        s, j = self.local(i)
        return self.sessions[s].data.row_label(j)

    def outlier(self, i: int, residual_px: float, residual_sigma: float) -> SessionOutlier:
        """The record of point ``i`` flagged as an outlier (with its session's name)."""
        s, _ = self.local(i)
        return SessionOutlier.of(self, i, residual_px, residual_sigma,
                                 theta1_deg=math.degrees(float(self.theta1[i])),
                                 theta2_deg=math.degrees(float(self.theta2[i])),
                                 session=self.sessions[s].name)

    def without(self, s: int) -> "SessionsData":
        """The other sessions (a leave-one-session-out training set)."""
        return SessionsData(tuple(x for k, x in enumerate(self.sessions) if k != s))


__all__ = ["Session", "SessionOutlier", "SessionsData", "thermal_name"]
