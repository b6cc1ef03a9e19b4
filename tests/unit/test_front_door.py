"""The front door, ``calibrate()``: what it refuses, what it records, how it weights."""

from __future__ import annotations

import numpy as np
import pytest

from starcal.lab.fit import calibrate
from starcal.lab.data import LabData
from starcal.lab.simulate import simulate
from starcal.errors import InputError


@pytest.fixture(scope="module")
def sim():
    return simulate("paper", n_points=80, noise_px=0.04, seed=4)


@pytest.mark.parametrize("weights, text", [
    (np.zeros(80), "finite and > 0"),
    (np.full(80, np.nan), "finite and > 0"),
    (-np.ones(80), "finite and > 0"),
    (np.ones(5), "one value per position"),
])
def test_bad_weights_are_refused(sim, weights, text):
    with pytest.raises(InputError, match=text):
        calibrate(sim.data, "lm", sensor=sim.sensor, weights=weights)


def _with(data, **kw):
    d = dict(theta1=data.theta1, theta2=data.theta2, x=data.x, y=data.y, sigma=data.sigma,
             n_frames=data.n_frames, source="test")
    d.update(kw)
    return LabData(**d)


def test_bad_sigma_and_angles_are_refused(sim):
    with pytest.raises(InputError, match="sigma must be finite and > 0"):
        calibrate(_with(sim.data, sigma=np.r_[np.ones(79), 0.0]), "lm", sensor=sim.sensor)
    t1 = sim.data.theta1.copy()
    t1[3] = np.radians(400.0)
    with pytest.raises(InputError, match="position 3: turntable angle theta1 = 400 deg"):
        calibrate(_with(sim.data, theta1=t1), "lm", sensor=sim.sensor)


def test_bad_seed_is_refused(sim):
    with pytest.raises(InputError, match="seed"):
        calibrate(sim.data, "woa-lm", sensor=sim.sensor, seed=-1)


def test_the_seed_is_recorded_and_reproduces(sim):
    a = calibrate(sim.data, "woa-lm", sensor=sim.sensor)  # no seed: one is drawn
    assert isinstance(a.seed, int) and a.seed >= 0
    b = calibrate(sim.data, "woa-lm", sensor=sim.sensor, seed=a.seed)
    np.testing.assert_array_equal(a.x, b.x)
    assert a.nfev == b.nfev


def test_frames_weight_the_positions_when_no_sigma_is_given():
    # Half the positions average 100 frames, half 1: the 100-frame means are 10× more precise,
    # so weights √n_frames must be used; with them f's stderr is about 3× smaller than when
    # every position counts alike (the 1-frame half then dominates the scatter).
    s = simulate("paper", n_points=120, noise_px=0.1, seed=2)
    rng = np.random.default_rng(0)
    nf = np.where(np.arange(120) % 2 == 0, 100, 1)
    noise = 0.1 / np.sqrt(nf)[:, None] * rng.standard_normal((120, 2))
    xy = s.true_xy + noise
    d = LabData(s.data.theta1, s.data.theta2, xy[:, 0], xy[:, 1], n_frames=nf, source="frames")
    weighted = calibrate(d, "lm", sensor=s.sensor)
    plain = calibrate(d, "lm", sensor=s.sensor, weights=np.ones(120))
    assert weighted.weight_source == "frames" and plain.weight_source == "given"
    assert not weighted.sigma_is_scale  # sigma_px is the per-frame noise in px
    assert abs(weighted.sigma_px / 0.1 - 1) < 0.15  # 240 residuals: sd of the ratio ~5 %
    assert weighted.stderr["f"] < 0.5 * plain.stderr["f"]
    # The weighted fit is also the better one: closer to the truth in its own stderr units on
    # average over the parameters (a fixed seed; the plain fit's errors are ~3× larger).
    err_w = np.mean([abs(weighted.params[n] - s.truth[n]) for n in ("u0", "v0")])
    err_p = np.mean([abs(plain.params[n] - s.truth[n]) for n in ("u0", "v0")])
    assert err_w < err_p


def test_robust_loss_with_the_default_method_on_clean_data():
    # The robust stage is an LM refinement of the method's least-squares answer: with the
    # global default method it must not restart from random whales (it did, and failed 6 of 10
    # clean data sets).  Clean data: the Huber fit lands on the least-squares optimum's RMS to
    # within 1 % (Huber barely changes a fit without outliers).
    for seed in range(5):
        s = simulate("paper", noise_px=0.04, seed=seed)
        ls = calibrate(s.data, "lm", sensor=s.sensor)
        rb = calibrate(s.data, "woa-lm", sensor=s.sensor, seed=seed, loss="huber")
        assert rb.success, rb.message
        assert "LM refinement" in rb.message
        assert rb.rms <= 1.01 * ls.rms


def test_frame_weights_mean_the_same_downstream():
    # With frame counts from 1 to 29 and no σ column, the fit weights by √n_frames and its
    # sigma_px is the per-frame σ; cross-validation and compare must read it that way.
    # Held-out RMS / expectation has sd ~ 1/sqrt(2·197) ≈ 5 % per draw: 15 % is 3 sd; the
    # comparison's floor uses the per-position σ_i = σ/√n_i in the RMS sense, and the fit
    # sits at the optimum, so RMS/floor is 1 within the same ~5 % (and far from the 0.36 the
    # frame-blind reading gave).
    from dataclasses import replace

    from starcal.compare import compare
    from starcal.lab.validation import cross_validate

    rng = np.random.default_rng(5)
    s = simulate("paper", n_points=197, noise_px=0.0, seed=1)
    nf = rng.integers(1, 30, len(s.data))
    noise = 0.3 * rng.standard_normal((len(s.data), 2)) / np.sqrt(nf)[:, None]
    d = replace(s.data, x=s.true_xy[:, 0] + noise[:, 0], y=s.true_xy[:, 1] + noise[:, 1],
                n_frames=nf)
    cv = cross_validate(d, 5, "lm", seed=1, sensor=s.sensor)
    assert abs(cv.rms_px / cv.expected_rms_px - 1) < 0.15, (cv.rms_px, cv.expected_rms_px)
    c = compare(d, ["lm"], sensor=s.sensor)
    assert abs(c.rows[0].rms_over_floor - 1) < 0.15, c.rows[0].rms_over_floor


@pytest.mark.parametrize("method", ["woa", "li", "two-step"])
def test_robust_loss_needs_a_method_that_ends_in_lm(sim, method):
    # The robust stage is an LM refinement: with these methods it would quietly become LM.
    with pytest.raises(InputError, match="needs a method that ends in LM"):
        calibrate(sim.data, method, sensor=sim.sensor, loss="huber")


def test_seed_true_is_refused(sim):
    with pytest.raises(InputError, match="seed"):
        calibrate(sim.data, "lm", sensor=sim.sensor, seed=True)


def test_the_wrong_kind_of_object_is_named_with_the_fix(sim):
    """Each front door names what it got and what to pass (these were AttributeErrors)."""
    import starcal
    from starcal.calibration import Calibration
    from starcal.lab.validation import validate
    from starcal.reports.calibration import write_report
    from starcal.sky.simulate import simulate_sky

    sky = simulate_sky(3, 10, 0.1, seed=1)
    res = calibrate(sim.data, "lm", sensor=sim.sensor, seed=1)
    cal = Calibration.from_result(res)
    cases = [
        (lambda: calibrate(sky.matches), "calibrate(data) must be a LabData, got SkyMatches; "
                                         "night-sky matches go to starcal.fit_sky"),
        (lambda: calibrate(sim), "got Simulation; pass its .data"),
        (lambda: starcal.fit_sky(sim.data, (1024, 1024)), "turntable data go to starcal.calibrate"),
        (lambda: starcal.fit_sky(sky, (1024, 768)), "got SkySimulation; pass its .matches"),
        (lambda: validate(res, sim.data), "make one with Calibration.from_result(result)"),
        (lambda: write_report("r.html", cal), "write_report(result) must be a CalibrationResult"),
        (lambda: Calibration.from_result(cal), "must be a CalibrationResult, got Calibration"),
    ]
    for call, text in cases:
        with pytest.raises(InputError, match=None) as e:
            call()
        assert isinstance(e.value, TypeError) and text in str(e.value), str(e.value)


def test_a_result_is_frozen_all_the_way_down(sim):
    res = calibrate(sim.data, "lm", sensor=sim.sensor, seed=1)
    with pytest.raises(TypeError):
        res.params["f"] = 0.0
    with pytest.raises(ValueError):
        res.residuals[0, 0] = 0.0
    assert dict(res.params) == {n: res.params[n] for n in res.params}  # still a mapping
    # ... and still a dict where it crosses a boundary: pickled (process pools), deep-copied,
    # JSON-dumped (a mappingproxy did none of these).
    import copy
    import json
    import pickle

    back = pickle.loads(pickle.dumps(res))
    assert back.params == res.params and back.stderr == res.stderr
    assert copy.deepcopy(res).params == res.params
    assert json.loads(json.dumps(res.params)) == dict(res.params)
    with pytest.raises(TypeError):
        back.params.update(f=0.0)


def test_strings_and_numpy_values_where_names_and_sizes_go():
    """free="q1" is one name (was split into "q", "1"); a NumPy or whole-float resolution is a
    resolution (was "np.int64(1024) px makes no sense")."""
    import starcal
    from starcal.sky.simulate import simulate_sky

    assert starcal.sky.model_free("q1") == ("f", "u0", "v0", "q1")
    m = simulate_sky(3, 12, 0.1, seed=2).matches
    for res in (np.array([1024, 768]), (1024.0, 768.0)):
        r = starcal.fit_sky(m, res, "f,u0,v0,q1")
        assert r.free_names[:4] == ("f", "u0", "v0", "q1") and r.sensor.resolution_px == (1024, 768)
    with pytest.raises(InputError, match="resolution width = 1024.5 px"):
        starcal.fit_sky(m, (1024.5, 768))
    s = simulate("paper", n_points=80, noise_px=0.04, seed=4)
    assert calibrate(s.data, "lm", sensor=s.sensor, free="f,u0,v0,phi1,phi2,phi3",
                     seed=1).free_names == ("f", "u0", "v0", "phi1", "phi2", "phi3")


def test_python_front_doors_raise_starcal_errors_naming_the_argument(sim):
    """Issue 21.11: raw TypeError / ValueError from deep inside, or silent broadcasting."""
    import starcal
    from starcal import Calibration
    from starcal.errors import InputTypeError
    from starcal.sky.simulate import simulate_sky

    m = simulate_sky(3, 12, 0.1, seed=2).matches
    res = calibrate(sim.data, "lm", sensor=sim.sensor, seed=1)
    cal = Calibration.from_result(res)
    for call, text in [
        (lambda: calibrate(sim.data, "lm", noise_px="0.04"), "noise_px must be a number"),
        (lambda: calibrate(sim.data, "lm", free=5), "calibrate(free) must be a list of"),
        (lambda: starcal.fit_sky(m, "1024x768"), "write (1024, 768)"),
        (lambda: starcal.fit_sky(m, None), "fit_sky(resolution) must be the detector's"),
        (lambda: cal.pixel_to_vector("a", "b"), "pixel_to_vector(x, y): x must be a number"),
        (lambda: cal.vector_to_pixel("abc"), "vector_to_pixel(V) must be directions"),
        (lambda: starcal.read_lab_csv(123), "path must be a str or a path-like"),
    ]:
        with pytest.raises(InputTypeError) as e:
            call()
        assert isinstance(e.value, TypeError) and text in str(e.value), str(e.value)
    with pytest.raises(InputError, match=r"same shape .* got \(2,\) and \(1,\)"):
        cal.pixel_to_vector([1, 2], [3])


def test_no_numpy_warning_leaks_from_a_front_door(sim):
    import warnings

    from starcal import Calibration
    from starcal.errors import ConvergenceError

    cal = Calibration.from_result(calibrate(sim.data, "lm", sensor=sim.sensor, seed=1))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        with pytest.raises(ConvergenceError):
            cal.pixel_to_vector([1e300, np.inf], [1.0, 2.0])
        assert np.isnan(cal.vector_to_pixel([[1e308, 1e308, 1.0]])).all()


def test_an_unpickled_result_is_read_only_again(sim):
    import copy
    import pickle

    res = calibrate(sim.data, "lm", sensor=sim.sensor, seed=1)
    for back in (pickle.loads(pickle.dumps(res)), copy.deepcopy(res)):
        for name in ("residuals", "covariance", "correlation", "flagged", "weights", "x"):
            assert not getattr(back, name).flags.writeable, name
        with pytest.raises(ValueError):
            back.residuals[0, 0] = 0.0
        np.testing.assert_array_equal(back.residuals, res.residuals)
