"""starcal: star sensor calibration — the integrated model, lab simulation and the paper's methods.

Quick use::

    import starcal
    data = starcal.read_lab_csv("data.csv")
    result = starcal.calibrate(data, method="lm")
    result.params["f"], result.stderr["f"], result.rms_px

    matches = starcal.read_matches_csv("matches.csv")      # or read_corr_files([...])
    sky = starcal.fit_sky(matches, (1024, 768), starcal.sky.model_free(["q1"]), loss="cauchy")

Both return a :class:`CalibrationResult`; :meth:`Calibration.from_result` takes either.
"""

from __future__ import annotations

__version__ = "0.2.0"

from . import sky
from .calibration import Calibration
from .core.crossval import CrossValidation
from .core.result import CalibrationResult
from .core.runner import run
from .errors import ConvergenceError, InputError, StarcalError
from .io.corr import read_corr_files
from .io.labcsv import read_lab_csv, write_lab_csv
from .io.matches_csv import read_matches_csv
from .lab.data import LabData
from .lab.fit import calibrate
from .lab.simulate import PRESETS, Simulation, simulate
from .metrics import rms, statistical_floor
from .model.parameters import PARAMETER_NAMES, Parameters
from .model.sensor import Sensor
from .sky.data import SkyMatches
from .sky.fit import fit_sky
from .solvers import METHODS

__all__ = [
    "Calibration", "CalibrationResult", "ConvergenceError", "CrossValidation", "InputError",
    "LabData", "METHODS", "PARAMETER_NAMES", "PRESETS", "Parameters", "Sensor", "Simulation",
    "SkyMatches", "StarcalError", "calibrate", "fit_sky", "read_corr_files", "read_lab_csv",
    "read_matches_csv", "rms", "run", "simulate", "sky", "statistical_floor", "write_lab_csv",
]
