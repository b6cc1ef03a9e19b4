"""Workflows: one per calibration command, below the command line.

A workflow checks its data once, starts once, fits, cross-validates and computes the pointing
map once, and returns one :class:`~.outcome.CalibrationOutcome` that the console, the
calibration JSON and the HTML report all read: the command's face formats it and writes the
files, and nothing is computed twice.  Workflows import the kinds of problem, the formats and
the image pipeline; the faces (:mod:`starcal.cli`, :mod:`starcal.reports`,
:mod:`starcal.plots`) import them, never the reverse.

- :mod:`.outcome`: :class:`CalibrationOutcome`, what every calibration command returns.
- :mod:`.lab`: :func:`calibrate_lab`, the ``calibrate`` command's work.
- :mod:`.sky`: :func:`calibrate_sky`, the ``calibrate-sky`` command's (from matches of files or
  of images), returning a :class:`SkyOutcome`.
"""

import importlib

#: Where each name lives: imported on first use, so that the lab's workflow does not import
#: the sky's (and its science stack) for ``calibrate``.
_WHERE = {"CalibrationOutcome": ".outcome", "NoiseFloor": ".outcome", "SkyOutcome": ".sky",
          "calibrate_lab": ".lab", "calibrate_lab_sessions": ".lab", "calibrate_sky": ".sky",
          "calibrate_sky_sessions": ".sky"}


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = sorted(_WHERE)
