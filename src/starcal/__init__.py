"""starcal: star sensor calibration — the integrated model, lab simulation and the paper's methods.

Quick use::

    import starcal
    data = starcal.read_lab_csv("data.csv")
    result = starcal.calibrate(data, method="lm")
    result.params["f"], result.stderr["f"], result.rms
"""

from __future__ import annotations

__version__ = "0.1.0"

from .lab.fit import calibrate
from .calibration import Calibration
from .lab.data import LabData
from .lab.simulate import PRESETS, Simulation, simulate
from .errors import ConvergenceError, InputError, StarcalError
from .io.labcsv import read_lab_csv, write_lab_csv
from .metrics import rms, statistical_floor
from .model.parameters import PARAMETER_NAMES, Parameters
from .model.sensor import Sensor
from .core.result import CalibrationResult

__all__ = [
    "Calibration", "CalibrationResult", "ConvergenceError", "InputError", "LabData",
    "PARAMETER_NAMES", "PRESETS", "Parameters", "Sensor", "Simulation", "StarcalError",
    "calibrate", "read_lab_csv", "rms", "simulate", "statistical_floor", "write_lab_csv",
]
