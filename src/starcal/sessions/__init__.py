"""Sessions: one camera calibrated from several turntable sessions (remounts, temperatures).

- :mod:`.data`: :class:`Session`, :class:`SessionsData`.
- :mod:`.problem`: :class:`SessionsProblem` (shared, thermal and per-session parameters; the
  sessions' mountings eliminated in blocks).
- :mod:`.details`: :class:`SessionsDetails` (the JSON's ``sessions`` and ``thermal`` blocks).
- :mod:`.fit`: :func:`calibrate_sessions`, :func:`leave_one_session_out`, :func:`camera_at`.
- :mod:`.simulate`: :func:`simulate_sessions` (a known thermal truth, a remount per session).
- :mod:`.select`: how each parameter varies (shared, linear, per session), chosen by the
  held-out sessions (``--choose``).
- :mod:`.sky_problem`, :mod:`.sky_fit`: nights of one camera on the sky.
"""

from .data import Session, SessionsData
from .fit import calibrate_sessions, camera_at, leave_one_session_out
from .problem import SessionsProblem

__all__ = ["Session", "SessionsData", "SessionsProblem", "calibrate_sessions", "camera_at",
           "leave_one_session_out"]
