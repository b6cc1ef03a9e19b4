"""The names and defaults the command parsers show, as plain data.

Building a parser (``starcal COMMAND --help``, an argument error) must not import numpy and
the science stack (issue 20, item 1: under 0.3 s), yet the parsers list the camera models,
methods, losses and defaults of modules that do.  So the parsers read them here, and the
commands' ``run`` import the library itself.  Each value is a copy of the library's own:
tests/unit/test_cli_names.py checks every one against it, so that a new camera model or method
fails there until it is added here.
"""

from __future__ import annotations

from typing import NamedTuple


class CameraNames(NamedTuple):
    """What a parser says of a camera model (:class:`starcal.model.cameras.CameraModel`)."""

    name: str
    #: Each parameter's unit, in the model's order.
    units: dict[str, str]
    #: The distortion terms.
    distortion: tuple[str, ...]
    #: The model's candidate term sets, by name.
    candidates: dict[str, tuple[str, ...]]


_BROWN_UNITS = {"f": "px", "u0": "px", "v0": "px", "q1": "px^-2", "q2": "px^-4",
                "p1": "px^-1", "p2": "px^-1"}

#: :data:`starcal.model.cameras.CAMERA_MODELS`, in its order.
CAMERA_MODELS: dict[str, CameraNames] = {m.name: m for m in (
    CameraNames("brown", _BROWN_UNITS, ("q1", "q2", "p1", "p2"),
                {"pinhole": (), "q1": ("q1",), "q1q2": ("q1", "q2"), "p1p2": ("p1", "p2"),
                 "q1p1p2": ("q1", "p1", "p2"), "full": ("q1", "q2", "p1", "p2")}),
    CameraNames("brown3", {"f": "px", "u0": "px", "v0": "px", "q1": "px^-2", "q2": "px^-4",
                           "q3": "px^-6", "p1": "px^-1", "p2": "px^-1"},
                ("q1", "q2", "q3", "p1", "p2"),
                {"q1q2q3": ("q1", "q2", "q3"), "full": ("q1", "q2", "q3", "p1", "p2")}),
    CameraNames("kannala-brandt", {"f": "px", "u0": "px", "v0": "px", "k1": "rad^-2",
                                   "k2": "rad^-4", "k3": "rad^-6", "k4": "rad^-8"},
                ("k1", "k2", "k3", "k4"),
                {"equidistant": (), "k1": ("k1",), "k1k2": ("k1", "k2"),
                 "k1k2k3": ("k1", "k2", "k3"), "full": ("k1", "k2", "k3", "k4")}),
)}
#: :data:`starcal.model.cameras.DEFAULT_CAMERA_MODEL`.
DEFAULT_CAMERA_MODEL = "brown"

#: Each method's label (:data:`starcal.solvers.METHODS`), in its order.
METHODS: dict[str, str] = {
    "woa-lm": "hybrid WOA-LM: whale search, LM refinement, judged hand-off",
    "lm": "Levenberg-Marquardt from the nominal values",
    "woa": "Whale Optimization Algorithm (Mirjalili & Lewis 2016)",
    "two-step": "two-step method (Wei et al. 2014)",
    "li": "Li's method: distortion at the observed points",
}
#: :func:`starcal.solvers.sky_methods`: the methods that can fit night-sky data.
SKY_METHODS = ("woa-lm", "lm", "woa")


def sky_methods() -> tuple[str, ...]:
    """:func:`starcal.solvers.sky_methods`: the methods that can fit night-sky data."""
    return SKY_METHODS


def describe(names) -> str:
    """:func:`starcal.solvers.describe`: ``name: label`` of each method, for help texts."""
    return "; ".join(f"{n}: {METHODS[n]}" for n in names)


#: :data:`starcal.compare.METHODS`: the methods ``compare`` runs, in its order.
COMPARE_METHODS = ("woa-lm", "lm", "woa", "two-step", "li")
#: :data:`starcal.experiments.paper.DEFAULT_METHODS`.
PAPER_METHODS = ("woa-lm", "woa", "two-step", "li", "lm")

#: :data:`starcal.core.robust.LOSSES` and :data:`~starcal.core.robust.FALSE_ALARM_RATE`.
LOSSES = ("linear", "huber", "cauchy")
FALSE_ALARM_RATE = 0.01
#: :data:`starcal.core.diagnosis.NOISE_FALSE_ALARM`.
NOISE_FALSE_ALARM = 1e-3
#: :data:`starcal.core.checks.MIN_NOISE_PX`.
MIN_NOISE_PX = 1e-9
#: :data:`starcal.solvers.lm.LOOSE_FTOL`.
LM_LOOSE_FTOL = 1e-6

#: :mod:`starcal.model.parameters`: DEFAULT_FREE, EXTRINSIC, INSTALLATION, PARAMETER_NAMES.
DEFAULT_FREE = ("f", "u0", "v0", "q1", "q2", "p1", "p2", "phi1", "phi2", "phi3")
EXTRINSIC = ("phi1", "phi2", "phi3", "alpha", "beta")
INSTALLATION = ("phi1", "phi2", "phi3")
PARAMETER_NAMES = ("f", "u0", "v0", "q1", "q2", "p1", "p2", "phi1", "phi2", "phi3", "Dx", "Dy",
                   "alpha", "beta")

#: :class:`starcal.model.sensor.Sensor`'s defaults: pixel pitch, mm; (width, height), px;
#: nominal focal length, mm.
SENSOR_PIXEL_SIZE_MM = 5.5e-3
SENSOR_RESOLUTION_PX = (1024, 1024)
SENSOR_FOCAL_LENGTH_MM = 35.042

#: :data:`starcal.lab.simulate.PRESETS`' names.
PRESETS = ("paper", "paper-2048")
#: :data:`starcal.lab.plan.DESIGNS` and :data:`~starcal.lab.plan.DEFAULT_MARGIN`.
DESIGNS = ("even", "optimal")
DEFAULT_MARGIN = 0.02

#: :data:`starcal.sky.problem.UNITS_PX` (brown's parameters in pixel units).
UNITS_PX = dict(_BROWN_UNITS)
#: :data:`starcal.sky.simulate.DEFAULT_TRUTH`.
DEFAULT_TRUTH = {"f": 5114.4, "u0": 511.1, "v0": 386.6, "q1": 3.44e-09, "q2": 1e-15,
                 "p1": 2e-07, "p2": -1e-07}
#: :data:`starcal.sky.select.CANDIDATES`' names.
CANDIDATES = tuple(CAMERA_MODELS["brown"].candidates)

#: :data:`starcal.imaging.centroids.METHODS`' names; :data:`starcal.imaging.matches`'
#: DEFAULT_CENTROIDS and DEFAULT_MORE_STARS; :data:`starcal.imaging.platesolve.TIMEOUT_S`, s;
#: :data:`starcal.io.images.MAX_UTC_OFFSET_H`, h.
CENTROID_METHODS = ("gaussian", "sep", "solver")
DEFAULT_CENTROIDS = "gaussian"
DEFAULT_MORE_STARS = 1
TIMEOUT_S = 60.0
MAX_UTC_OFFSET_H = 14.0

#: :data:`starcal.sky.apparent`'s DEFAULT_HUMIDITY (fraction), DEFAULT_TEMPERATURE_C (deg C),
#: DEFAULT_WAVELENGTH_UM (um).
DEFAULT_HUMIDITY = 0.5
DEFAULT_TEMPERATURE_C = 10.0
DEFAULT_WAVELENGTH_UM = 0.55

#: :data:`starcal.calibration_diff.FALSE_ALARM`; :data:`starcal.core.pointing.GRID_NODES`.
DIFF_FALSE_ALARM = 1e-3
GRID_NODES = 17
#: :data:`starcal.io.export.TARGETS`.
EXPORT_TARGETS = ("opencv", "fits-sip", "tetra3")
