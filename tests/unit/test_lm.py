"""Levenberg-Marquardt on its own: exact recovery, the paper's loose stop, bounds, failure."""

from __future__ import annotations

import numpy as np
import pytest

from starcal.lab.fit import calibrate
from starcal.lab.simulate import simulate
from starcal.model.parameters import Parameters
from starcal.lab.problem import LabProblem
from starcal.solvers import lm


def test_noise_free_recovery_from_nominal(paper_clean):
    # Issue 2: relative error <= 1e-6 for f and the distortion, <= 1e-4 px for the principal
    # point, <= 1e-9 rad for the angles, from the nominal initial values.
    res = calibrate(paper_clean.data, "lm", sensor=paper_clean.sensor)
    assert res.success, res.message
    t = paper_clean.truth
    for n in ("f", "q1", "q2", "p1", "p2"):
        assert abs(res.params[n] - t[n]) <= 1e-6 * abs(t[n]), n
    for n in ("u0", "v0"):
        assert abs(res.params[n] - t[n]) <= 1e-4, n
    for n in ("phi1", "phi2", "phi3"):
        assert abs(res.params[n] - t[n]) <= 1e-9, n
    assert res.rms < 1e-8


def test_paper_stopping_rule_stops_short():
    # The paper's settings (ε = 0.01 on the relative change of the objective, no scaling) stop
    # wherever progress first slows; on these eight fixed seeds one of them (seed 7) stops 85 %
    # above the optimum, while the default tolerances always reach it.
    ratios = []
    for seed in range(8):
        sim = simulate("paper", noise_px=0.04, seed=seed)
        tight = calibrate(sim.data, "lm", sensor=sim.sensor)
        loose = calibrate(sim.data, "lm", sensor=sim.sensor, options=lm.PAPER_OPTIONS)
        assert tight.success
        assert loose.rms >= tight.rms * (1 - 1e-9)
        ratios.append(loose.rms / tight.rms)
    assert max(ratios) > 1.01


def test_lm_counts_and_fields(paper_clean):
    p0 = Parameters.nominal(paper_clean.sensor)
    pb = LabProblem(paper_clean.data, p0)
    res = lm.solve(pb, p0.pack())
    assert res.nfev >= res.njev >= 1 and res.nit >= 1
    assert res.fun.shape == (pb.n_residuals,)
    assert res.jac.shape == (pb.n_residuals, pb.n_free)
    assert res.cost == pytest.approx(0.5 * res.fun @ res.fun)


def test_lm_respects_bounds():
    sim = simulate("paper", noise_px=0.04, seed=1)
    # Forbid the true focal length: the answer must sit on the bound, never beyond it.
    p0 = Parameters.nominal(sim.sensor).replace(f=34.5).with_bounds(f=(34.0, 35.0))
    pb = LabProblem(sim.data, p0)
    res = lm.solve(pb, p0.pack())
    f = res.x[list(pb.free_names).index("f")]
    assert 34.0 <= f <= 35.0
    assert f == pytest.approx(35.0)


def test_lm_reports_failure_for_impossible_start():
    sim = simulate("paper", n_points=30, noise_px=0.0, seed=1)
    p0 = Parameters.nominal(sim.sensor).with_bounds(phi2=(-4.0, 4.0)).replace(phi2=np.pi)
    pb = LabProblem(sim.data, p0)
    res = lm.solve(pb, p0.pack())
    assert not res.success
    assert res.status == 0 and "behind the sensor" in res.message


def test_lm_rejects_bad_growth_factor(paper_clean):
    p0 = Parameters.nominal(paper_clean.sensor)
    with pytest.raises(ValueError):
        lm.solve(LabProblem(paper_clean.data, p0), p0.pack(), growth=1.0)


def test_iteration_limit_is_not_success():
    sim = simulate("paper", noise_px=0.04, seed=2)
    res = calibrate(sim.data, "lm", sensor=sim.sensor, options={"max_iter": 2})
    assert not res.success and res.status == -1
    assert "iteration limit" in res.message


def test_optimum_outside_the_box_converges_on_the_bound():
    # One corner centroid 5 px off pulls the least-squares principal point past the detector's
    # edge (the paper's u0 = 988 is 35 px from it).  LM's active set must hold u0 on its bound
    # and converge, instead of crawling along the bound until the iteration limit, and the
    # result must say that u0 is pinned.
    from starcal.lab.data import LabData

    sim = simulate("paper", n_points=120, noise_px=0.04, seed=1)
    d = sim.data
    x = d.x.copy()
    x[0] += 5.0
    bad = LabData(d.theta1, d.theta2, x, d.y, source="corner")
    res = calibrate(bad, "lm", sensor=sim.sensor)
    assert res.converged and res.info.active, res.message
    assert res.nit < 200
    assert res.params["u0"] == pytest.approx(1023.5)
    # Converged, but not a calibration to use: the diagnosis names the outlier that put u0
    # there, and says u0 is on its bound (which the data, with u0's large stderr beside the
    # tilts, hardly move it from: a note, not itself the cause).
    assert not res.success and res.status == 7 and res.diagnosis.pinned == ("u0",)
    assert any(w.startswith("u0 = 1023.5 rests on its bound") for w in res.warnings)
    assert any("1 outlier(s) (point 0) pull this least-squares fit" in c
               for c in res.diagnosis.causes)
    # Within the box it is the optimum: the hybrid finds the same cost from no guess.
    hyb = calibrate(bad, "woa-lm", sensor=sim.sensor, seed=3)
    assert hyb.converged and hyb.cost == pytest.approx(res.cost, rel=1e-9)


def test_compiled_step_matches_numpy(rng):
    # LM's compiled helpers against the plain NumPy formulas: scaled normal equations, and the
    # Cholesky step over the parameters not held on a bound, clipped into the box.
    J = rng.normal(size=(60, 6)) * np.array([1.0, 1e3, 1e-3, 5.0, 1e6, 0.1])
    r = rng.normal(size=60)
    D = np.zeros(6)
    A = np.empty((6, 6))
    g = np.empty(6)
    lm._normal_equations(J, r, D, True, A, g)
    norms = np.linalg.norm(J, axis=0)
    np.testing.assert_allclose(D, norms, rtol=1e-13)
    np.testing.assert_allclose(A, (J.T @ J) / np.outer(norms, norms), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(g, (J.T @ r) / norms, rtol=1e-12)
    inner = np.array([True, True, False, True, True, True])
    x = rng.normal(size=6)
    lo, hi = x - 10.0, x + 10.0
    out = np.empty(6)
    assert lm._damped_step(A, g, 0.01, inner, D, x, lo, hi, out)
    k = np.flatnonzero(inner)
    h = np.linalg.solve(A[np.ix_(k, k)] + 0.01 * np.eye(k.size), -g[k])
    want = x.copy()
    want[k] += h / D[k]
    np.testing.assert_allclose(out, np.clip(want, lo, hi), rtol=1e-10, atol=1e-14)
    # Not positive definite: refused, so that LM raises the damping instead.
    assert not lm._damped_step(-np.eye(6), g, 0.01, inner, D, x, lo, hi, out)


def test_started_at_an_exact_optimum_is_converged(paper_clean):
    # Noise-free data, one free parameter, started at the truth: no step can reduce a cost of
    # round-off size; that is convergence (status 2), not "damping grew without bound".
    for name in ("u0", "q1", "Dx"):
        params = paper_clean.truth.with_free([name])
        res = lm.solve(LabProblem(paper_clean.data, params), params.pack())
        assert res.success, (name, res.message)


def test_everything_held_on_bounds_stops_at_once(paper_clean):
    # Every free parameter on a bound that the gradient pushes against: nothing can move.
    p = paper_clean.truth.with_free(["f"])
    p = p.replace(f=34.0).with_bounds(f=(30.0, 34.0))  # the truth 35.042 is above the box
    res = lm.solve(LabProblem(paper_clean.data, p), p.pack(), gtol=0.0)
    assert res.success and res.status == 1 and res.nit == 0
    assert res.info.active == (0,)
