"""starcal: star sensor calibration — the integrated model, lab simulation and the paper's methods.

Quick use::

    import starcal
    data = starcal.read_lab_csv("data.csv")
    result = starcal.calibrate(data, method="lm")
    result.params["f"], result.stderr["f"], result.rms_px

    matches = starcal.read_matches_csv("matches.csv")      # or read_corr_files([...])
    sky = starcal.fit_sky(matches, (1024, 768), starcal.sky.model_free(["q1"]), loss="cauchy")

Both return a :class:`CalibrationResult`; :meth:`Calibration.from_result` takes either.

The names below are loaded on first use (PEP 562), so that ``import starcal`` (and the
``starcal`` command, before it has set up its signal handlers) does not pay for numpy, scipy and
numba until something needs them.
"""

from __future__ import annotations

import sys as _sys

if _sys.argv[:1] == ["-m"] and _sys.orig_argv[1:3] == ["-m", "starcal"] or \
        _sys.argv[0].rsplit("/", 1)[-1] == "starcal":
    # The starcal command (python -m starcal, or the console script), first thing: Ctrl-C
    # while the interpreter still imports is one line and exit 130, not a traceback from
    # runpy or importlib.  The command's own handlers (starcal.cli) replace this one.
    from ._early import install_early_sigint

    install_early_sigint()

import importlib
from typing import TYPE_CHECKING, Any

from ._version import __version__

#: Public name -> the module that defines it.
_EXPORTS = {
    "Calibration": ".calibration", "CalibrationResult": ".core.result",
    "ConvergenceError": ".errors", "CrossValidation": ".core.crossval",
    "InputError": ".errors", "InputTypeError": ".errors", "LabData": ".lab.data", "METHODS": ".solvers",
    "PARAMETER_NAMES": ".model.parameters", "PRESETS": ".lab.simulate",
    "Parameters": ".model.parameters", "Sensor": ".model.sensor", "Simulation": ".lab.simulate",
    "SkyMatches": ".sky.data", "StarcalError": ".errors", "calibrate": ".lab.fit",
    "fit_sky": ".sky.fit", "read_corr_files": ".io.corr", "read_lab_csv": ".io.labcsv",
    "read_matches_csv": ".io.matches_csv", "rms": ".metrics", "run": ".core.runner",
    "simulate": ".lab.simulate", "statistical_floor": ".metrics",
    "write_lab_csv": ".io.labcsv",
}
#: Subpackages reachable as attributes (``starcal.sky.model_free``).
_SUBPACKAGES = ("sky", "lab", "core", "io", "model", "solvers", "experiments")

__all__ = sorted([*_EXPORTS, "sky"])


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name], __name__), name)
    elif name in _SUBPACKAGES:
        value = importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value  # once loaded, a plain attribute
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS, *_SUBPACKAGES])


if TYPE_CHECKING:  # what static tools see
    from . import sky  # noqa: F401
    from .calibration import Calibration  # noqa: F401
    from .core.crossval import CrossValidation  # noqa: F401
    from .core.result import CalibrationResult  # noqa: F401
    from .core.runner import run  # noqa: F401
    from .errors import ConvergenceError, InputError, InputTypeError, StarcalError  # noqa: F401
    from .io.corr import read_corr_files  # noqa: F401
    from .io.labcsv import read_lab_csv, write_lab_csv  # noqa: F401
    from .io.matches_csv import read_matches_csv  # noqa: F401
    from .lab.data import LabData  # noqa: F401
    from .lab.fit import calibrate  # noqa: F401
    from .lab.simulate import PRESETS, Simulation, simulate  # noqa: F401
    from .metrics import rms, statistical_floor  # noqa: F401
    from .model.parameters import PARAMETER_NAMES, Parameters  # noqa: F401
    from .model.sensor import Sensor  # noqa: F401
    from .sky.data import SkyMatches  # noqa: F401
    from .sky.fit import fit_sky  # noqa: F401
    from .solvers import METHODS  # noqa: F401
