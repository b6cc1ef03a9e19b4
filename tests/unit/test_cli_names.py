"""The parsers' light copy of the library's names (starcal.cli._names) is the library's own:
a camera model, method or default added or changed there fails here until copied."""

from __future__ import annotations

import pytest

from starcal.cli import _names


def test_camera_models():
    from starcal.model.cameras import CAMERA_MODELS, DEFAULT_CAMERA_MODEL

    assert list(_names.CAMERA_MODELS) == list(CAMERA_MODELS)
    for name, m in CAMERA_MODELS.items():
        light = _names.CAMERA_MODELS[name]
        assert light.name == m.name
        assert light.units == dict(m.units) and list(light.units) == list(m.units), name
        assert tuple(light.distortion) == tuple(m.distortion), name
        assert {k: tuple(v) for k, v in light.candidates.items()} == \
            {k: tuple(v) for k, v in m.candidates.items()}, name
        assert list(light.candidates) == list(m.candidates), name
    assert _names.DEFAULT_CAMERA_MODEL == DEFAULT_CAMERA_MODEL


def test_methods():
    from starcal.compare import METHODS as COMPARE
    from starcal.experiments.paper import DEFAULT_METHODS
    from starcal.solvers import METHODS, describe, sky_methods

    assert _names.METHODS == {k: m.label for k, m in METHODS.items()}
    assert list(_names.METHODS) == list(METHODS)
    assert _names.sky_methods() == sky_methods()
    assert _names.describe(METHODS) == describe(METHODS)
    assert _names.describe(sky_methods()) == describe(sky_methods())
    assert tuple(_names.COMPARE_METHODS) == tuple(COMPARE)
    assert tuple(_names.PAPER_METHODS) == tuple(DEFAULT_METHODS)


def test_parameters_and_sensor():
    from starcal.model import parameters
    from starcal.model.sensor import Sensor

    for name in ("DEFAULT_FREE", "EXTRINSIC", "INSTALLATION", "PARAMETER_NAMES"):
        assert tuple(getattr(_names, name)) == tuple(getattr(parameters, name)), name
    d = Sensor()
    assert d.pixel_size_mm == (_names.SENSOR_PIXEL_SIZE_MM,) * 2
    assert d.resolution_px == _names.SENSOR_RESOLUTION_PX
    assert d.focal_length_mm == _names.SENSOR_FOCAL_LENGTH_MM


@pytest.mark.parametrize("light, module, name", [
    ("LOSSES", "starcal.core.robust", "LOSSES"),
    ("FALSE_ALARM_RATE", "starcal.core.robust", "FALSE_ALARM_RATE"),
    ("NOISE_FALSE_ALARM", "starcal.core.diagnosis", "NOISE_FALSE_ALARM"),
    ("MIN_NOISE_PX", "starcal.core.checks", "MIN_NOISE_PX"),
    ("LM_LOOSE_FTOL", "starcal.solvers.lm", "LOOSE_FTOL"),
    ("DESIGNS", "starcal.lab.plan", "DESIGNS"),
    ("DEFAULT_MARGIN", "starcal.lab.plan", "DEFAULT_MARGIN"),
    ("UNITS_PX", "starcal.sky.problem", "UNITS_PX"),
    ("DEFAULT_TRUTH", "starcal.sky.simulate", "DEFAULT_TRUTH"),
    ("DEFAULT_CENTROIDS", "starcal.imaging.matches", "DEFAULT_CENTROIDS"),
    ("DEFAULT_MORE_STARS", "starcal.imaging.matches", "DEFAULT_MORE_STARS"),
    ("TIMEOUT_S", "starcal.imaging.platesolve", "TIMEOUT_S"),
    ("MAX_UTC_OFFSET_H", "starcal.io.images", "MAX_UTC_OFFSET_H"),
    ("DEFAULT_HUMIDITY", "starcal.sky.apparent", "DEFAULT_HUMIDITY"),
    ("DEFAULT_TEMPERATURE_C", "starcal.sky.apparent", "DEFAULT_TEMPERATURE_C"),
    ("DEFAULT_WAVELENGTH_UM", "starcal.sky.apparent", "DEFAULT_WAVELENGTH_UM"),
    ("DIFF_FALSE_ALARM", "starcal.calibration_diff", "FALSE_ALARM"),
    ("GRID_NODES", "starcal.core.pointing", "GRID_NODES"),
    ("EXPORT_TARGETS", "starcal.io.export", "TARGETS"),
])
def test_constants(light, module, name):
    import importlib

    value = getattr(importlib.import_module(module), name)
    mine = getattr(_names, light)
    if isinstance(value, (tuple, list)):
        value, mine = tuple(value), tuple(mine)
    assert mine == value and type(mine) is type(value), (light, mine, value)


@pytest.mark.parametrize("light, module, name", [
    ("PRESETS", "starcal.lab.simulate", "PRESETS"),
    ("CANDIDATES", "starcal.sky.select", "CANDIDATES"),
    ("CENTROID_METHODS", "starcal.imaging.centroids", "METHODS"),
])
def test_registry_names(light, module, name):
    import importlib

    assert tuple(getattr(_names, light)) == tuple(getattr(importlib.import_module(module), name))
