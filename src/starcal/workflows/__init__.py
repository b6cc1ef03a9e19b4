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

from .lab import calibrate_lab
from .outcome import CalibrationOutcome, NoiseFloor
from .sky import SkyOutcome, calibrate_sky

__all__ = ["CalibrationOutcome", "NoiseFloor", "SkyOutcome", "calibrate_lab", "calibrate_sky"]
