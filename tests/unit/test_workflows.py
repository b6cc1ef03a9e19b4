"""Workflows (starcal.workflows): one per command, one outcome that the console, the JSON and
the report read, with the pointing map computed once."""

from __future__ import annotations

import json

import pytest

import starcal.core.pointing as pointing
from starcal.cli import main
from starcal.errors import InputError
from starcal.lab.simulate import simulate
from starcal.workflows import CalibrationOutcome, calibrate_lab


@pytest.fixture(scope="module")
def sim():
    return simulate("paper", n_points=60, noise_px=0.04, seed=3)


def _count_maps(monkeypatch) -> list[int]:
    calls = [0]
    real = pointing.result_map

    def counted(*a, **k):
        calls[0] += 1
        return real(*a, **k)

    monkeypatch.setattr(pointing, "result_map", counted)
    return calls


def test_the_lab_outcome_holds_what_the_faces_show(sim):
    out = calibrate_lab(sim.data, "lm", sensor=sim.sensor, seed=1, noise_px=0.04, cv_folds=3,
                        ftol=1e-5)
    assert isinstance(out, CalibrationOutcome) and out.usable
    assert out.cv is not None and out.cv.k == 3
    # The floor at the stated noise (σ per axis, so √2 σ per point): σ √2 √((2N − P) / 2N),
    # and the fit's RMS over it.
    n, p = out.result.n_points, out.result.n_free
    assert out.floor.floor_px == pytest.approx(0.04 * (2 * (2 * n - p) / (2 * n)) ** 0.5)
    assert out.floor.ratio == pytest.approx(out.result.rms_px / out.floor.floor_px)
    assert out.floor.test is not None
    assert out.pointing.map is not None and out.pointing.reason == ""
    assert any("--ftol 1e-05 is loose" in w for w in out.warnings)
    d = out.calibration.to_dict()
    assert d["pointing_uncertainty"] == json.loads(json.dumps(out.pointing.map.to_json()))
    assert d["cross_validation"]["k"] == 3


@pytest.mark.parametrize("kwargs, words", [
    ({"loss_scale": 0.1}, "--loss-scale needs a robust --loss"),
    ({"cv_folds": 1}, "K must be from 2 to 60"),
    ({"cv_folds": 61}, "K must be from 2 to 60"),
])
def test_the_lab_workflow_refuses_bad_options_before_fitting(sim, kwargs, words, monkeypatch):
    import starcal.workflows.lab as lab

    monkeypatch.setattr(lab, "calibrate", lambda *a, **k: pytest.fail("fitted"))
    with pytest.raises(InputError, match=words):
        calibrate_lab(sim.data, sensor=sim.sensor, **kwargs)


def test_calibrate_computes_the_pointing_map_once(tmp_path, monkeypatch, capsys):
    data = tmp_path / "d.csv"
    assert main(["simulate", "--points", "60", "--seed", "3", "-o", str(data)]) == 0
    calls = _count_maps(monkeypatch)
    code = main(["calibrate", str(data), "--method", "lm", "-o", str(tmp_path / "c.json"),
                 "--report", str(tmp_path / "r.html")])
    assert code == 0
    # Console, JSON and report: one map (three before the outcome held it).
    assert calls[0] == 1
    assert "pointing uncertainty (1σ)" in capsys.readouterr().out
    assert "pointing_uncertainty" in json.loads((tmp_path / "c.json").read_text())
    assert 'id="pointing-map"' in (tmp_path / "r.html").read_text()


def test_calibrate_sky_computes_the_pointing_map_once(tmp_path, monkeypatch):
    m = tmp_path / "m.csv"
    assert main(["simulate-sky", "--images", "4", "--stars", "20", "--seed", "2", "-o",
                 str(m)]) == 0
    calls = _count_maps(monkeypatch)
    code = main(["calibrate-sky", str(m), "--model", "q1", "-o", str(tmp_path / "c.json"),
                 "--report", str(tmp_path / "r.html")])
    assert code == 0 and calls[0] == 1


def test_calibrate_sky_checks_the_data_once(tmp_path, monkeypatch):
    # --camera-model auto fits every term set of every model, with CV: one check of the data
    # (the richest candidate's), where each fit checked again before.
    import starcal.sky.fit as sky_fit
    import starcal.sky.select as sky_select
    import starcal.workflows.sky as wf_sky
    from starcal.sky.simulate import simulate_sky
    from starcal.workflows import calibrate_sky

    calls = []
    real = sky_fit.check_sky_data

    def counted(m, res, n):
        calls.append(n)
        return real(m, res, n)

    for mod in (sky_fit, sky_select, wf_sky):
        monkeypatch.setattr(mod, "check_sky_data", counted)
    sim = simulate_sky(3, 20, 0.1, seed=5)
    out = calibrate_sky(sim.matches, (1024, 768), camera_model="auto", seed=2)
    assert out.camera_model_table is not None and out.selection is not None
    from starcal.model.cameras import CAMERA_MODELS
    from starcal.sky.fit import model_free

    richest = max(len(model_free(d, camera_model=m)) for m in CAMERA_MODELS
                  for d in CAMERA_MODELS[m].candidates.values())
    assert calls == [richest] == [8]  # brown3's full set: f, u0, v0, q1, q2, q3, p1, p2
    assert out.pointing.map is not None


def test_the_sky_workflow_refuses_bad_options_before_any_work():
    from starcal.sky.simulate import simulate_sky
    from starcal.workflows import calibrate_sky

    sim = simulate_sky(3, 20, 0.1, seed=5)
    for kwargs, words in (({"camera_model": "pinhole"}, "expected auto or one of"),
                          ({"terms": "k1", "camera_model": "brown"}, "not a choice of the brown"),
                          ({"loss_scale": 0.2}, "--loss-scale needs a robust --loss"),
                          ({"loss": "cauchy", "method": "woa"}, "cannot take the cauchy loss"),
                          ({"refraction": "yes"}, "expected 'fit' or none")):
        with pytest.raises(InputError, match=words):
            calibrate_sky(sim.matches, (1024, 768), **kwargs)
