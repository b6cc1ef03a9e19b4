"""Unit tests of starcal.experiments: seeds, plan, model error and its Cramér-Rao limit,
one task, the summary."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from starcal import calibrate, simulate, statistical_floor
from starcal.errors import InputError
from starcal.experiments import (EXPERIMENTS, GUESS_ERRORS, Task, grid_for_preset, layout_for,
                                 plan, resolve_methods, run_task, summarize)
from starcal.experiments.paper import NOISE_LEVELS_PX, SIZES, paper_value
from starcal.experiments.trials import perturbed_start
from starcal.model.parameters import Parameters
from starcal.solvers import METHODS, SolverResult


def _task(**kw):
    base = dict(experiment="size", point=0, trial=0, x=60.0, noise_px=0.04, n_points=60,
                n_frames=1, guess_error=None, methods=("lm",), seed=7)
    base.update(kw)
    return Task(**base)


def test_seeds_depend_on_the_run_seed_and_indices_only():
    a = _task()
    # Methods, preset-independent fields and what to keep do not move the seeds ...
    assert a.seeds() == _task(methods=("lm", "woa"), keep_residuals=("lm",)).seeds()
    # ... the trial, point, experiment and run seed do.
    others = [_task(trial=1), _task(point=1), _task(experiment="noise"), _task(seed=8)]
    assert all(o.seeds() != a.seeds() for o in others)
    assert len(set(a.seeds())) == 3  # data, solver, start streams differ


def test_plan_covers_every_point_and_trial():
    tasks = plan(3, 0, ("lm",))
    count = {e: sum(t.experiment == e for t in tasks) for e in EXPERIMENTS}
    assert count == {"noise": 3 * len(NOISE_LEVELS_PX), "size": 3 * len(SIZES), "table2": 3,
                     "guess": 3 * len(GUESS_ERRORS)}
    assert NOISE_LEVELS_PX == (0.02, 0.04, 0.06, 0.08, 0.1, 0.12, 0.14)
    assert SIZES[0] == 60 and SIZES[-1] == 197
    # Exactly one task keeps residuals: the first Table-2 data set, for the residual map.
    keep = [t for t in tasks if t.keep_residuals]
    assert len(keep) == 1 and keep[0].experiment == "table2" and keep[0].trial == 0
    assert len({(t.experiment, t.point, t.trial) for t in tasks}) == len(tasks)


@pytest.mark.parametrize("kw, text", [(dict(trials=0), "--trials"),
                                      (dict(experiments=["nope"]), "unknown experiment")])
def test_plan_rejects_bad_arguments(kw, text):
    args = dict(trials=2, seed=0, methods=("lm",))
    args.update(kw)
    with pytest.raises(InputError, match=text):
        plan(**args)


def test_an_unregistered_method_is_refused_listing_the_known_ones():
    # Before, a typo was skipped with a note and the run went on without that method.
    known = ", ".join(METHODS)
    with pytest.raises(InputError, match=f"unknown method 'no-such-method'; expected some of "
                       f"{known}$"):
        resolve_methods(["lm", "no-such-method"])
    assert resolve_methods(["lm", "woa", "lm"]) == ("lm", "woa")
    assert set(resolve_methods(None)) == {"woa-lm", "woa", "two-step", "li", "lm"}


def test_paper_values_are_the_endpoints_of_model_md():
    assert paper_value("noise", "woa-lm", 0.02) == 0.049
    assert paper_value("noise", "li", 0.14) == 0.252
    assert paper_value("size", "two-step", 60) == 0.092
    assert paper_value("table2", "woa", None) == 0.124
    assert paper_value("noise", "woa-lm", 0.08) is None
    assert paper_value("noise", "lm", 0.02) is None


def test_model_error_is_zero_at_the_truth_and_exact_for_a_shift():
    g = grid_for_preset("paper")
    assert g.n_grid == 1024
    assert g.error(g.truth.values) == 0.0
    # Moving the principal point by 0.3 px moves every pixel by exactly 0.3 px.
    shifted = g.truth.replace(u0=g.truth["u0"] + 0.3).values
    assert g.error(shifted) == pytest.approx(0.3, rel=1e-9)
    # The grid covers the detector: its pixels reach within a cell of every edge.
    w, h = g.sensor.resolution_px
    assert g.true_xy[0].min() < 0.05 * w and g.true_xy[0].max() > 0.95 * w
    assert g.true_xy[1].min() < 0.05 * h and g.true_xy[1].max() > 0.95 * h


def test_cramer_rao_scales_with_noise_and_data():
    g = grid_for_preset("paper")
    c60 = g.cramer_rao(layout_for("paper", 60), 0.04)
    assert g.cramer_rao(layout_for("paper", 60), 0.08) == pytest.approx(2 * c60, rel=1e-12)
    c197 = g.cramer_rao(layout_for("paper", 197), 0.04)
    # More points, lower limit; about as 1/sqrt(N) for a layout spread the same way.
    assert c197 < c60
    assert c197 / c60 == pytest.approx(math.sqrt(60 / 197), rel=0.25)


@pytest.mark.slow
def test_least_squares_model_error_attains_the_cramer_rao_limit():
    # At the optimum (LM), model error² ≈ Σ λ_i z_i² (λ: eigenvalues of G cov Gᵀ / n), so its
    # mean over T fits is Σλ with sd sqrt(2 Σλ² / T); we allow 4 sd (seeded, T = 40).
    g = grid_for_preset("paper")
    n, sigma, T = 60, 0.04, 40
    layout = layout_for("paper", n)
    crb = g.cramer_rao(layout, sigma)
    from starcal.lab.problem import LabProblem

    _, J = LabProblem(layout, g.truth).residuals_and_jacobian(g.truth.pack())
    _, G = g.problem.predict_with_jacobian(g.truth.values)
    G = np.moveaxis(G, 1, -1).reshape(-1, J.shape[1])
    cov = sigma**2 * np.linalg.inv(J.T @ J)
    lam = np.linalg.eigvalsh(G @ cov @ G.T / g.n_grid)
    assert lam.sum() == pytest.approx(crb**2, rel=1e-6)
    e2 = []
    for k in range(T):
        sim = simulate("paper", n_points=n, noise_px=sigma, seed=1000 + k)
        res = calibrate(sim.data, "lm", sensor=sim.sensor)
        e2.append(g.error(res.parameters.values) ** 2)
    sd = math.sqrt(2 * np.sum(lam**2) / T)
    assert abs(np.mean(e2) - crb**2) <= 4 * sd


def test_perturbed_start_moves_free_parameters_within_bounds():
    sim = simulate("paper", n_points=30, noise_px=0.0, seed=0)
    nominal = Parameters.nominal(sim.sensor)
    rng = np.random.default_rng(3)
    assert np.array_equal(perturbed_start(sim.truth, nominal, 0.0, rng).values,
                          sim.truth.values)
    lo, hi = nominal.free_bounds
    for err in (0.1, 1.0):
        p = perturbed_start(sim.truth, nominal, err, np.random.default_rng(4))
        x = p.pack()
        assert np.all((x >= lo) & (x <= hi))
        step = np.abs(x - sim.truth.pack()) / (0.5 * (hi - lo))
        assert step.max() <= err + 1e-12 and step.max() > 0.1 * err
        assert np.array_equal(p.values[~p.free], nominal.values[~nominal.free])


def test_run_task_measures_each_method_on_the_same_data(monkeypatch):
    def broken(problem, x0, *, rng=None, **options) -> SolverResult:
        raise RuntimeError("deliberately broken")

    monkeypatch.setitem(METHODS, "broken", dataclasses.replace(METHODS["lm"], name="broken", solve=broken))
    task = _task(methods=("lm", "broken"), keep_residuals=("lm",))
    out = run_task(task)
    lm, bad = out.rows
    assert lm["method"] == "lm" and lm["error"] == "" and lm["converged"]
    # LM from the nominal start reaches the same optimum as LM from the truth.
    assert lm["rms_px"] == pytest.approx(lm["optimum_rms_px"], rel=1e-6) and lm["success"]
    assert lm["floor_px"] == pytest.approx(statistical_floor(0.04, 60, 10))
    assert lm["model_error_px"] > 0
    assert "deliberately broken" in bad["error"] and math.isnan(bad["rms_px"])
    assert not bad["success"] and bad["data_seed"] == lm["data_seed"]
    assert set(out.residuals) == {"lm"} and out.residuals["lm"]["residuals"].shape == (60, 2)
    # Rerunning the same task gives the same numbers.
    again = run_task(task).rows[0]
    assert all(again[k] == lm[k] for k in lm if k != "time_ms")


def test_frames_lower_the_effective_noise():
    t = _task(experiment="table2", n_frames=30, noise_px=0.15, n_points=60)
    assert t.effective_noise_px == pytest.approx(0.15 / math.sqrt(30))
    row = run_task(t).rows[0]
    assert row["floor_px"] == pytest.approx(statistical_floor(0.15 / math.sqrt(30), 60, 10))


def test_summary_aggregates_trials():
    rows = [r for k in range(3) for r in run_task(_task(trial=k)).rows]
    (s,) = summarize(rows)
    rms = np.array([r["rms_px"] for r in rows])
    assert s["n_trials"] == 3 and s["n_failed"] == 0
    assert s["rms_px"] == pytest.approx(math.sqrt(np.mean(rms**2)))
    assert s["rms_over_floor"] == pytest.approx(s["rms_px"] / s["floor_px"])
    # The sampling sd of the ratio: ½ sqrt(2 / ((2N − P) T)).
    assert s["ratio_sd"] == pytest.approx(0.5 * math.sqrt(2 / ((120 - 10) * 3)))
    assert s["crb_px"] == pytest.approx(grid_for_preset("paper").cramer_rao(
        layout_for("paper", 60), 0.04))
    assert s["success_rate"] == 1.0 and s["paper_rms_px"] is None


def test_control_variate_is_unbiased_and_cuts_the_sampling_spread():
    # 30 LM trials at N = 60, σ = 0.04 px.  Plain: RMS²/floor² ~ χ²(2N−P)/(2N−P), per-trial
    # sd sqrt(2/110) = 13.5 %.  With the noise's own mean square as control variate only a
    # χ²(P)-like part is left, sd about sqrt(2P)/(2N−P) = 4.1 %: the spread must shrink at least
    # 2× (observed ≈ 3×), and the estimate stays on the floor within 3.5 of its standard errors
    # plus the 0.3 % curvature bias of a nonlinear model.
    rows = [r for k in range(30)
            for r in run_task(_task(trial=k, n_points=60, noise_px=0.04, methods=("lm",))).rows]
    s = summarize(rows)[0]
    plain = np.array([r["rms_px"] ** 2 for r in rows]) / s["floor_px"] ** 2
    cv = (np.array([r["rms_px"] ** 2 - (r["noise_ms_px2"] - 2 * 0.04**2) for r in rows])
          / s["floor_px"] ** 2)
    assert cv.std(ddof=1) < 0.5 * plain.std(ddof=1)
    assert abs(s["cv_over_floor"] - 1) <= 3.5 * s["cv_ratio_sd"] + 0.003
    assert s["cv_ratio_sd"] < s["ratio_sd"]
