"""Sensor description files: the shipped example, what a file sets, every mistake."""

from __future__ import annotations

from importlib import resources

import numpy as np
import pytest

from starcal.errors import InputError
from starcal.io.sensor_toml import parse_sensor_toml, read_sensor_toml
from starcal.model.parameters import DEFAULT_FREE, default_bounds

GOOD = """
[sensor]
pixel_size_mm = [0.005, 0.006]
resolution_px = [800, 600]
focal_length_mm = 25.0

[parameters]
free = ["f", "u0", "v0", "q1", "phi1", "phi2", "phi3"]

[parameters.values]
u0 = 400.0
q1 = 1e-5

[parameters.bounds]
f = [24.0, 26.0]
"""


def test_shipped_example_parses():
    path = resources.files("starcal") / "examples" / "sensor.toml"
    d = read_sensor_toml(path)
    assert d.sensor.resolution_px == (1024, 1024)
    assert d.sensor.pixel_size_mm == (0.0055, 0.0055)
    assert d.parameters.free_names == DEFAULT_FREE
    assert d.parameters["u0"] == 511.5
    lo, hi = d.parameters.lower, d.parameters.upper
    assert (lo[0], hi[0]) == (30.0, 40.0)


def test_good_file_sets_sensor_values_free_and_bounds():
    d = parse_sensor_toml(GOOD, "s.toml")
    assert d.sensor.pixel_size_mm == (0.005, 0.006)
    assert d.sensor.resolution_px == (800, 600)
    p = d.parameters
    assert p.free_names == ("f", "u0", "v0", "q1", "phi1", "phi2", "phi3")
    assert p["u0"] == 400.0 and p["q1"] == 1e-5 and p["f"] == 25.0
    assert p["v0"] == 299.5  # design value: the detector's centre
    assert p["Dx"] == 0.005 and p["Dy"] == 0.006
    lo, hi = default_bounds(d.sensor)
    assert (p.lower[0], p.upper[0]) == (24.0, 26.0)
    np.testing.assert_array_equal(p.lower[1:], lo[1:])
    np.testing.assert_array_equal(p.upper[1:], hi[1:])


def test_square_pixel_shorthand_and_default_free():
    d = parse_sensor_toml("[sensor]\npixel_size_mm = 0.0055\nresolution_px = [1024, 1024]\n"
                          "focal_length_mm = 35\n")
    assert d.sensor.pixel_size_mm == (0.0055, 0.0055)
    assert d.parameters.free_names == DEFAULT_FREE


def _with(replace: str, by: str) -> str:
    assert replace in GOOD
    return GOOD.replace(replace, by)


@pytest.mark.parametrize("text, words", [
    ("[sensor\n", ["not valid TOML"]),
    ("", ["no [sensor] table"]),
    (_with("[sensor]", "[sensr]"), ["unknown key sensr", "did you mean sensor"]),
    (_with("focal_length_mm", "focal_length"), ["unknown key sensor.focal_length",
                                                 "sensor.focal_length_mm"]),
    (_with("focal_length_mm = 25.0", ""), ["[sensor] lacks focal_length_mm"]),
    (_with("= 25.0", '= "25"'), ["sensor.focal_length_mm must be a number", "str"]),
    (_with("= 25.0", "= true"), ["sensor.focal_length_mm must be a number", "bool"]),
    (_with("= 25.0", "= inf"), ["not a finite number"]),
    (_with("= 25.0", "= -3.0"), ["[sensor]", "focal length"]),
    (_with("= 25.0", "= 1" + "0" * 400), ["too large"]),
    (_with("[800, 600]", "[800.0, 600]"), ["resolution_px must be [width, height]"]),
    (_with("[800, 600]", "[800, 1]"), ["resolution height"]),
    (_with("[0.005, 0.006]", "[0.005]"), ["pixel_size_mm must be one number or [Dx, Dy]"]),
    (_with('"phi1", ', '"phii1", '), ["parameters.free", "unknown parameter 'phii1'",
                                        "did you mean 'phi1'"]),
    (_with('"q1", ', '"f", '), ["names 'f' twice"]),
    (_with('free = ["f", "u0", "v0", "q1", "phi1", "phi2", "phi3"]', "free = []"),
     ["nothing to calibrate"]),
    (_with("free =", "fre ="), ["unknown key parameters.fre", "did you mean parameters.free"]),
    (_with("u0 = 400.0", "Dx = 0.005"), ["parameters.values.Dx", "sensor.pixel_size_mm"]),
    (_with("u0 = 400.0", "u0 = 5000.0"), ["parameters.values.u0 = 5000.0",
                                          "outside the default bounds"]),
    (_with("f = [24.0, 26.0]", "f = [26.0, 24.0]"), ["lower must be below upper"]),
    (_with("f = [24.0, 26.0]", "f = [20.0, 22.0]"), ["design value of f", "parameters.bounds"]),
    (_with("f = [24.0, 26.0]", "f = 24.0"), ["parameters.bounds.f must be [lower, upper]"]),
    (_with("f = [24.0, 26.0]", 'f = [24.0, "x"]'), ["parameters.bounds.f must be a number"]),
    (_with("[parameters.values]", "[parameters.vals]"), ["unknown key parameters.vals"]),
    (_with("q1 = 1e-5", "q1 = {a = 1}"), ["parameters.values.q1 must be a number"]),
    ("sensor = 3\n", ["sensor must be a table"]),
])
def test_mistakes_are_one_clear_error(text, words):
    with pytest.raises(InputError) as e:
        parse_sensor_toml(text, "s.toml")
    msg = str(e.value)
    assert msg.startswith("s.toml") and "\n" not in msg, msg
    for w in words:
        assert w in msg, msg


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_sensor_toml(tmp_path / "nope.toml")
