"""The fitting core shared by lab and sky: one runner, one result type, method records."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import starcal
from starcal.calibration import Calibration
from starcal.core import runner
from starcal.core.result import CalibrationResult
from starcal.errors import InputError
from starcal.lab import fit as lab_fit
from starcal.lab.problem import LabProblem
from starcal.lab.simulate import simulate
from starcal.model.parameters import Parameters
from starcal.sky import fit as sky_fit
from starcal.sky.fit import fit_sky, model_free
from starcal.sky.simulate import simulate_sky
from starcal.solvers import METHODS, get_method, sky_methods

RES = (1024, 768)


@pytest.fixture(scope="module")
def lab():
    sim = simulate("paper", n_points=80, noise_px=0.04, seed=3)
    return sim, starcal.calibrate(sim.data, "lm", sensor=sim.sensor, seed=1)


@pytest.fixture(scope="module")
def sky():
    sim = simulate_sky(4, 20, 0.1, seed=5)
    return sim, fit_sky(sim.matches, RES, model_free(["q1"]), seed=2)


def test_lab_and_sky_go_through_the_same_runner_and_return_the_same_type(lab, sky):
    # Both front doors call the one runner object, and get the one result type back.
    assert lab_fit.run is runner.run and sky_fit.run is runner.run
    assert type(lab[1]) is CalibrationResult and type(sky[1]) is CalibrationResult
    for r, kind in ((lab[1], "lab"), (sky[1], "sky")):
        assert r.kind == kind and r.success and r.seed is not None
        # The shared fields mean the same thing on both.
        assert r.rms_px == pytest.approx(np.sqrt(np.mean(np.sum(r.residuals ** 2, 1))))
        assert r.covariance.shape == (len(r.free_names),) * 2 == r.correlation.shape
        assert set(r.stderr) == set(r.free_names)
        assert r.flagged.shape == (r.n_points,) and r.outliers == ()
        assert r.rms_arcsec > 0 and np.isfinite(r.bic)
    assert lab[1].details is None and sky[1].details.attitudes.shape == (4, 3, 3)
    # The sky's free vector carries the attitudes too: they count in the degrees of freedom.
    assert sky[1].n_free == len(sky[1].free_names) + 12


def test_arcsec_figures_agree_with_the_pixels(lab, sky):
    # A small angle of e px at focal length f px is e / f rad.
    sim, r = lab
    f_px = r.params["f"] / sim.sensor.pixel_size_mm[0]
    assert r.rms_arcsec == pytest.approx(r.rms_px / f_px * 206264.8, rel=0.02)
    r = sky[1]
    assert r.rms_arcsec == pytest.approx(r.rms_px / r.params["f"] * 206264.8, rel=0.02)


def test_calibration_from_result_takes_both(lab, sky, tmp_path):
    for r, extra in ((lab[1], None), (sky[1], "attitudes")):
        p = tmp_path / f"{r.kind}.json"
        Calibration.from_result(r).save(p)
        d = json.loads(p.read_text())
        assert d["fit"]["kind"] == r.kind and d["fit"]["rms_px"] == pytest.approx(r.rms_px)
        assert d["outliers"]["flagged"] == [] and d["outliers"]["false_alarm_rate"] == 0.01
        assert d["outliers"]["threshold_robust_sigma"] == pytest.approx(r.outlier_threshold)
        assert set(d["units"]) >= set(r.params)
        assert (extra in d) == (extra is not None)
        cal = Calibration.load(p)
        assert cal.kind == r.kind
        assert cal.parameters == pytest.approx(r.params)
    # A sky calibration's attitudes bring its stars back onto their centroids.
    sim, r = sky
    d = json.loads((tmp_path / "sky.json").read_text())
    R = np.array([a["R_sky_to_sensor"] for a in d["attitudes"]])
    m = sim.matches
    px = Calibration.load(tmp_path / "sky.json").vector_to_pixel(
        np.einsum("nij,nj->ni", R[m.image], m.directions))
    np.testing.assert_allclose(px - m.xy, r.residuals, atol=1e-9)


def test_one_parameter_table_for_both(lab, sky):
    for r in (lab[1], sky[1]):
        t = r.table()
        for name, unit in r.units.items():
            line = next(s for s in t.splitlines() if s.startswith(f"{name} "))
            assert unit in line
    assert "px^-2" in sky[1].table() and "mm^-2" in lab[1].table()


# -- method records -----------------------------------------------------------------------------
def test_method_traits_are_what_the_code_does():
    assert list(METHODS) == ["woa-lm", "lm", "woa", "two-step", "li"]
    assert {m.name for m in METHODS.values() if m.takes_robust_loss} == {"woa-lm", "lm"}
    assert {m.name for m in METHODS.values() if m.lab_only} == {"two-step", "li"}
    assert set(sky_methods()) == {"woa-lm", "lm", "woa"}
    assert not METHODS["woa"].claims_convergence and METHODS["lm"].claims_convergence
    assert {m.name for m in METHODS.values() if m.in_paper} == {"woa-lm", "woa", "two-step",
                                                                "li"}
    # LM's own options go where each method passes them on.
    assert get_method("lm").with_lm_options({}, {"ftol": 1e-3}) == {"ftol": 1e-3}
    assert get_method("li").with_lm_options({}, {"ftol": 1e-3}) == {"ftol": 1e-3}
    assert get_method("woa-lm").with_lm_options({"probes": 2}, {"ftol": 1e-3}) == {
        "probes": 2, "lm_options": {"ftol": 1e-3}}
    with pytest.raises(InputError, match="woa has no LM stage"):
        get_method("woa").with_lm_options({}, {"ftol": 1e-3})
    assert "ftol" in METHODS["two-step"].options and "n_whales" in METHODS["woa"].options


def test_the_runner_checks_the_method_against_its_record(lab, sky):
    sim = lab[0]
    problem = LabProblem(sim.data, Parameters.nominal(sim.sensor), sensor=sim.sensor)
    with pytest.raises(InputError, match="unknown method 'nope'"):
        runner.run(problem, "nope")
    with pytest.raises(InputError, match="method lm has no option 'tolerance'; it takes"):
        runner.run(problem, "lm", options={"tolerance": 1.0})
    with pytest.raises(InputError, match="needs a method that ends in LM"):
        runner.run(problem, "li", loss="cauchy")
    with pytest.raises(InputError, match="unknown loss"):
        runner.run(problem, "lm", loss="l1")
    with pytest.raises(InputError, match="seed must be a whole number"):
        runner.run(problem, "lm", seed=-3)
    # Lab-only methods on sky data: refused by the record, not deep inside the solver.
    with pytest.raises(InputError, match="two-step works on turntable lab data only"):
        fit_sky(sky[0].matches, RES, method="two-step")


def test_the_runner_times_and_records_the_seed(lab):
    sim = lab[0]
    problem = LabProblem(sim.data, Parameters.nominal(sim.sensor), sensor=sim.sensor)
    a = runner.run(problem, "woa-lm")
    b = runner.run(problem, "woa-lm", seed=a.seed)
    assert a.time_s > 0 and a.seed == b.seed and np.array_equal(a.x, b.x)


def test_results_are_frozen(lab):
    with pytest.raises(dataclasses.FrozenInstanceError):
        lab[1].rms_px = 0.0


def test_the_public_api_resolves():
    # Every name of __all__ loads (lazily), star-import included, and the README's calls exist.
    import importlib

    ns: dict = {}
    exec("from starcal import *", ns)
    assert set(starcal.__all__) <= set(ns)
    for name in starcal.__all__:
        assert getattr(starcal, name) is ns[name]
    assert callable(starcal.sky.model_free) and callable(starcal.read_matches_csv)
    assert importlib.import_module("starcal").calibrate is starcal.lab.fit.calibrate
    with pytest.raises(AttributeError):
        starcal.no_such_name


def test_woa_lm_accepted_but_the_diagnosis_failed_is_said_without_contradiction():
    """Issue 21, item 8: "global optimum accepted (whiteness 1.513 >= 0.5 (residuals look like
    noise)); but the residuals are systematic, not noise (whiteness 0.01 < 0.5)" in one
    sentence.  Three gross outliers (300 px) carry woa-lm's whiteness over every point; the
    distortion left out makes the rest systematic.  The message now says which test passed on
    what and which failed on what."""
    import dataclasses

    import starcal

    d = starcal.simulate("paper", noise_px=0.04, seed=1).data
    x = d.x.copy()
    x[[5, 60, 120]] += 300.0
    r = starcal.calibrate(dataclasses.replace(d, x=x), method="woa-lm", seed=0,
                          free=["f", "u0", "v0", "phi1", "phi2", "phi3", "alpha", "beta"])
    assert not r.success and r.status == 7
    assert "; global optimum accepted (" not in r.message
    k = int(r.flagged.sum())
    assert k >= 3
    assert (f"woa-lm's own hand-off test accepted it as the global optimum (whiteness "
            in r.message)
    assert f"over all {len(r.flagged)} points, the {k} flagged as outliers included" in r.message
    assert (f"but the diagnosis over the {len(r.flagged) - k} points not flagged fails: the "
            "residuals are systematic") in r.message


def test_spread_in_two_dimensions_is_the_singular_value_test():
    # The scatter matrix's eigenvalues in closed form decide as the SVD's s_min > 1e-3 s_max:
    # planes, lines (any direction), single points, ratios either side of the threshold.
    from starcal.core.checks import spread_in_two_dimensions

    def by_svd(xy):
        c = xy - xy.mean(axis=0)
        s = np.linalg.svd(c, compute_uv=False)
        return bool(s.size == 2 and s[0] > 0 and s[-1] > 1e-3 * s[0])

    rng = np.random.default_rng(5)
    cases = [np.zeros((1, 2)), np.ones((7, 2)) * 3.0]
    for ratio in (1.0, 1e-2, 2e-3, 5e-4, 1e-5, 0.0):
        for _ in range(5):
            t = rng.normal(size=(50, 2)) * [100.0, 100.0 * ratio]
            a = rng.uniform(0, np.pi)
            rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
            cases.append(t @ rot.T + rng.uniform(0, 1000, 2))
    for xy in cases:
        assert spread_in_two_dimensions(xy) == by_svd(xy)
    assert spread_in_two_dimensions(cases[2]) and not spread_in_two_dimensions(cases[-1])
