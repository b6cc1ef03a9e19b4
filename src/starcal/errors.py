"""Exceptions raised by starcal.

Everything a user can get wrong raises :class:`InputError` with one message that names the
file, row or option and what is wrong; the CLI turns it into ``starcal: error: ...`` and exit
code 2.  Numerical trouble that is not the user's fault (an iteration that did not converge)
raises :class:`ConvergenceError`.
"""

from __future__ import annotations


class StarcalError(Exception):
    """Base class of every error starcal raises on purpose."""


class InputError(StarcalError, ValueError):
    """Bad input: a file, a row, a column, an option or an argument that makes no sense."""


class InputTypeError(InputError, TypeError):
    """An argument of the wrong kind (night-sky matches where turntable data belong, a
    simulation where its data belong): an :class:`InputError` that is also a TypeError."""


class ConvergenceError(StarcalError, RuntimeError):
    """An iteration (undistortion, calibration) did not converge."""
