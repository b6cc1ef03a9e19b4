"""The calibration JSON file: every malformed section is one InputError naming file and key;
what ``Calibration.from_result`` writes (the seed, the residual scale of weighted fits)."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from starcal.lab.fit import calibrate
from starcal.calibration import Calibration
from starcal.cli import main
from starcal.lab.data import LabData
from starcal.lab.simulate import PRESETS, simulate
from starcal.errors import InputError


@pytest.fixture(scope="module")
def good() -> dict:
    sensor, values = PRESETS["paper"]
    params = dict(values, Dx=sensor.pixel_size_mm[0], Dy=sensor.pixel_size_mm[1],
                  alpha=0.0, beta=0.0)
    stderr = {"f": 1e-4, "u0": 0.01, "phi1": float("inf")}  # inf is written as null
    return Calibration(sensor, params, stderr,
                       {"method": "lm", "rms_px": 0.04, "n_points": 197, "converged": True,
                        "noise_px": 0.04, "seed": 7}).to_dict()


def _with(d: dict, path: str, value) -> dict:
    # A copy of d with the key at "a.b" set to value ("a" alone replaces a section).
    d = copy.deepcopy(d)
    *head, last = path.split(".")
    node = d
    for k in head:
        node = node[k]
    node[last] = value
    return d


def _without(d: dict, path: str) -> dict:
    d = copy.deepcopy(d)
    *head, last = path.split(".")
    node = d
    for k in head:
        node = node[k]
    del node[last]
    return d


def test_good_file_round_trips(good, tmp_path):
    p = tmp_path / "c.json"
    p.write_text(json.dumps(good))
    cal = Calibration.load(p)
    assert cal.stderr["phi1"] is None and cal.stderr["f"] == 1e-4
    assert cal.sensor.resolution_px == (1024, 1024)
    assert cal.fit["seed"] == 7
    # Whole numbers written as floats are whole numbers still.
    cal2 = Calibration.from_dict(_with(good, "sensor.resolution_px", [1024.0, 1024.0]))
    assert cal2.sensor.resolution_px == (1024, 1024)
    assert isinstance(cal2.sensor.resolution_px[0], int)


BAD = [
    ("parameters", [1, 2], ["\"parameters\" must be an object", "a list"]),
    ("sensor", "x", ["\"sensor\" must be an object"]),
    ("stderr", [1], ["\"stderr\" must be an object"]),
    ("fit", [1], ["\"fit\" must be an object", "a list"]),
    ("stderr.f", "abc", ["stderr.f", "must be a number"]),
    ("stderr.f", -1.0, ["stderr.f", ">= 0"]),
    ("stderr.zz", 1.0, ["stderr.zz", "no such parameter"]),
    ("sensor.resolution_px", [1024.7, 1024], ["sensor.resolution_px[0]", "whole number"]),
    ("sensor.resolution_px", [1024], ["sensor.resolution_px", "list of 2"]),
    ("sensor.resolution_px", "1024x1024", ["sensor.resolution_px", "list of 2"]),
    ("sensor.resolution_px", [True, 1024], ["sensor.resolution_px[0]", "whole number"]),
    ("sensor.resolution_px", [1, 1024], ["sensor", "resolution width"]),
    ("sensor.pixel_size_mm", [0.0055, -0.0055], ["sensor.pixel_size_mm[1]", "> 0"]),
    ("sensor.pixel_size_mm", [0.0055, "a"], ["sensor.pixel_size_mm[1]", "must be a number"]),
    ("sensor.pixel_size_mm", [0.0055, None], ["sensor.pixel_size_mm[1]", "must be a number"]),
    ("sensor.pixel_size_mm", {"x": 1}, ["sensor.pixel_size_mm", "list of 2"]),
    ("sensor.focal_length_nominal_mm", "35", ["sensor.focal_length_nominal_mm", "number"]),
    ("parameters.f", True, ["parameters.f", "must be a number", "a boolean"]),
    ("parameters.f", -35.0, ["parameters.f", "> 0"]),
    ("parameters.f", 0, ["parameters.f", "> 0"]),
    ("parameters.u0", "512", ["parameters.u0", "must be a number"]),
    ("parameters.u0", None, ["parameters.u0", "must be a number"]),
    ("parameters.q1", float("nan"), ["parameters.q1", "not a finite number"]),
    ("parameters.q1", 10 ** 400, ["parameters.q1", "not a finite number"]),
    ("parameters.Dx", -1e-3, ["parameters.Dx", "> 0"]),
    ("fit.noise_px", "abc", ["fit.noise_px", "must be a number"]),
    ("fit.rms_px", -1, ["fit.rms_px", ">= 0"]),
    ("fit.converged", "yes", ["fit.converged", "true or false"]),
    ("fit.n_points", 19.5, ["fit.n_points", "whole number"]),
    ("fit.seed", -1, ["fit.seed", "whole number >= 0"]),
]


@pytest.mark.parametrize("path, value, words", BAD, ids=[f"{p}={v!r}"[:40] for p, v, _ in BAD])
def test_malformed_file_is_one_input_error(good, path, value, words, tmp_path):
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(_with(good, path, value)))
    with pytest.raises(InputError) as e:
        Calibration.load(p)
    msg = str(e.value)
    assert msg.startswith(f"{p}: ") and "\n" not in msg, msg
    for w in words:
        assert w in msg, (w, msg)


@pytest.mark.parametrize("path, words", [("sensor", ["no \"sensor\" section"]),
                                         ("parameters", ["no \"parameters\" section"]),
                                         ("sensor.resolution_px", ["resolution_px is missing"]),
                                         ("parameters.f", ["parameters lack f"])])
def test_missing_keys(good, path, words):
    with pytest.raises(InputError) as e:
        Calibration.from_dict(_without(good, path), "c.json")
    for w in words:
        assert w in str(e.value)


def test_optional_sections_may_be_absent(good):
    cal = Calibration.from_dict(_without(_without(good, "stderr"), "fit"))
    assert cal.stderr == {} and cal.fit == {}


@pytest.mark.parametrize("path, value", [("parameters", [1, 2]), ("stderr.f", "abc"),
                                         ("fit", [1]), ("parameters.f", -35)])
def test_cli_apply_and_validate_exit_2(good, path, value, tmp_path, capsys):
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(_with(good, path, value)))
    px = tmp_path / "px.csv"
    px.write_text("x_px,y_px\n500,500\n")
    lab = tmp_path / "lab.csv"
    lab.write_text("theta1_deg,theta2_deg,x_px,y_px\n0,0,511.5,511.5\n")
    for argv in (["apply", str(p), "--to-vectors", str(px), "-o", str(tmp_path / "o.csv")],
                 ["validate", str(p), str(lab)]):
        capsys.readouterr()
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
        assert str(p) in err and path.split(".")[-1] in err, err
    assert not (tmp_path / "o.csv").exists()


def test_folder_instead_of_file(tmp_path):
    with pytest.raises(InputError, match="is a folder"):
        Calibration.load(tmp_path)


# -- what from_result writes -------------------------------------------------------------------
@pytest.fixture(scope="module")
def sim():
    return simulate("paper", n_points=80, noise_px=0.04, seed=11)


def test_from_result_writes_the_seed_and_sigma(sim, tmp_path):
    res = calibrate(sim.data, "lm", sensor=sim.sensor, seed=123)
    p = tmp_path / "c.json"
    Calibration.from_result(res).save(p)
    fit = json.loads(p.read_text())["fit"]
    assert fit["seed"] == getattr(res, "seed", None)
    assert fit["sigma_px"] > 0 and "residual_scale" not in fit
    assert Calibration.load(p).fit["seed"] == fit["seed"]


def test_from_result_without_a_seed_writes_null_and_refuses_other_objects(sim):
    import dataclasses

    res = calibrate(sim.data, "lm", sensor=sim.sensor, seed=1)
    assert Calibration.from_result(dataclasses.replace(res, seed=None)).fit["seed"] is None
    cal = Calibration.from_result(res)
    with pytest.raises(TypeError, match=r"must be a CalibrationResult, got Calibration"):
        Calibration.from_result(cal)


def test_weighted_fit_writes_a_dimensionless_residual_scale(sim, tmp_path):
    d = sim.data
    sigma = np.full(len(d), 0.04)
    sigma[::2] = 0.08  # unequal weights
    data = LabData(d.theta1, d.theta2, d.x, d.y, sigma)
    res = calibrate(data, "lm", sensor=sim.sensor, seed=5)
    assert res.weighted
    fit = Calibration.from_result(res).to_dict()["fit"]
    assert "sigma_px" not in fit
    assert fit["residual_scale"] == pytest.approx(res.sigma_px)
    assert 0.3 < fit["residual_scale"] < 3  # about 1: a scale, not a noise in px
