"""The hybrid's switching rule: the acceptance test, the stagnation hand-off, going back to the
population, and saying so when nothing is verified."""

from __future__ import annotations

import numpy as np

from starcal.solvers.result import STATUS
import pytest

from starcal.lab.simulate import simulate
from starcal.errors import InputError
from starcal.model.parameters import DEFAULT_FREE, DISTORTION, Parameters
from starcal.lab.problem import LabProblem
from starcal.solvers import hybrid, lm
from starcal.solvers.woa import Swarm

SIGMA = 0.05


@pytest.fixture(scope="module")
def sim():
    return simulate("paper", n_points=197, noise_px=SIGMA, seed=8)


@pytest.fixture(scope="module")
def problem(sim):
    return LabProblem(sim.data, Parameters.nominal(sim.sensor))


@pytest.fixture(scope="module")
def optimum(problem):
    return lm.solve(problem, problem.parameters.pack())


def test_whiteness_of_noise_and_of_a_smooth_field(problem, optimum):
    judge = hybrid.Judge(problem)
    # At the optimum of a correct model the residuals are noise: W near 1.  Its spread over
    # 197 points is about sqrt(2/197) ≈ 0.1 (measured over the hard cases: 1.09 to 1.35), so
    # 0.6 .. 1.6 is a bound no honest optimum leaves.
    w = judge.whiteness(optimum.fun)
    assert 0.6 < w < 1.6
    # A smooth field (a residual that grows across the detector, like a wrong focal length's)
    # is shared by neighbours: W is tiny.
    xy = problem.data.xy
    field = np.concatenate([(xy[:, 0] - 512) * 1e-3, (xy[:, 1] - 512) * 1e-3])
    assert judge.whiteness(field) < 0.05
    # Noise on top of a field much larger than the noise still reads as systematic.
    rng = np.random.default_rng(0)
    assert judge.whiteness(field * 50 + SIGMA * rng.standard_normal(field.size)) < 0.1


def test_known_noise_uses_the_chi_square_bound(problem, optimum):
    ok, s, why = hybrid.Judge(problem, noise_px=SIGMA)(optimum)
    assert ok and s == pytest.approx(SIGMA, rel=0.15) and "χ²" in why
    ok, _, _ = hybrid.Judge(problem, noise_px=SIGMA / 2)(optimum)
    assert not ok


def test_an_exact_fit_is_accepted(paper_clean):
    p = LabProblem(paper_clean.data, Parameters.nominal(paper_clean.sensor))
    r = lm.solve(p, p.parameters.pack())
    ok, rms, why = hybrid.Judge(p)(r)
    assert ok and rms < 1e-6 and "exact" in why


def test_accepts_the_optimum_and_logs_the_hand_off(problem, optimum):
    r = hybrid.solve(problem, None, rng=3)
    assert r.success and r.info.verdict == "accepted"
    assert r.cost == pytest.approx(optimum.cost, rel=1e-9)
    last = r.info.log[-1]
    assert last.verdict.startswith("accepted") and last.lm_status > 0
    # Every evaluation is counted: the whales, each probe's LM, and each probe's start.
    assert r.info.woa_nfev % 30 == 0
    assert r.nfev == r.info.woa_nfev + sum(e.lm_nfev + 1 for e in r.info.log)


def test_stagnation_hands_over_early(problem):
    sw = Swarm(problem, np.random.default_rng(0), n_whales=30, max_iter=100)
    hybrid._search(sw, min_iter=10, patience=10, stall_tol=0.01)
    h = sw.history
    stopped = sw.t
    assert 10 <= stopped < 100
    # It stopped because the best improved by <= 1 % over the last 10 iterations.
    assert h[-2 - 10] - h[-2] <= 0.01 * h[-2 - 10]
    # With a tolerance no progress can meet, the round runs its whole schedule.
    sw = Swarm(problem, np.random.default_rng(0), n_whales=30, max_iter=40)
    hybrid._search(sw, min_iter=10, patience=10, stall_tol=-1.0)
    assert sw.t == 40


def test_goes_back_to_the_population_and_says_so_when_nothing_verifies(problem):
    # Probes given one LM iteration never converge: every start is rejected, the hybrid tries
    # the next-best distinct whales, then fresh populations, and finally reports failure.
    r = hybrid.solve(problem, None, rng=5, probe_max_iter=1, probes=2, max_rounds=3)
    assert not r.success and r.info.verdict == "unverified"
    assert r.status == 6 and "unverified" in STATUS[r.status]
    log = r.info.log
    assert [e.round for e in log] == [0, 0, 1, 1, 2, 2]
    assert all(e.verdict.startswith("rejected: LM did not converge") for e in log)
    assert "no LM probe converged" in r.message


def test_a_model_error_is_confirmed_not_accepted():
    # Fit without distortion to data made with it: f, the principal point and the tilts absorb
    # most of the paper's distortion but leave a smooth ~0.06 px field (the two-step method's
    # first step shows the same).  At σ = 0.01 px that field dominates the noise, so the
    # whiteness test fails at this model's true optimum.  (At σ = 0.05 px it would pass: the
    # test only sees systematic errors that are not small beside the noise.)  The hybrid must
    # go back to the population, reach the same optimum in four independent rounds, and then
    # say that the model may be wrong.
    sim = simulate("paper", n_points=197, noise_px=0.01, seed=8)
    params = Parameters.nominal(sim.sensor, free=[n for n in DEFAULT_FREE if n not in DISTORTION])
    p = LabProblem(sim.data, params)
    best = lm.solve(p, params.pack())
    r = hybrid.solve(p, None, rng=2)
    assert r.success and r.info.verdict == "confirmed"
    assert r.cost == pytest.approx(best.cost, rel=1e-9)
    verdicts = [e.verdict for e in r.info.log]
    assert any("systematic residuals" in v for v in verdicts)
    assert verdicts[-1].startswith("confirmed")
    assert len({e.round for e in r.info.log}) >= 4
    assert "may not describe the data" in r.message


def test_wrong_known_noise_is_confirmed_with_a_warning(problem, optimum):
    r = hybrid.solve(problem, None, rng=1, noise_px=SIGMA / 3)
    assert r.info.verdict == "confirmed" and r.cost == pytest.approx(optimum.cost, rel=1e-9)


def test_neighbours_stay_within_their_group():
    # Two images: each point's neighbour is the nearest point of its own image, even where a
    # point of the other image is nearer; a point alone in its image has none (-1).
    xy = [[0, 0], [10, 0], [1, 0], [11, 0], [500, 500]]
    groups = [0, 0, 1, 1, 2]
    np.testing.assert_array_equal(hybrid.nearest_neighbours(xy, groups), [1, 0, 3, 2, -1])
    np.testing.assert_array_equal(hybrid.nearest_neighbours(xy), [2, 3, 0, 1, 3])


def test_compared_pairs_find_the_neighbours_the_tree_finds(monkeypatch):
    # Up to BRUTE_FORCE_MAX points every pair is compared; the same neighbours as the k-d
    # tree's, with and without groups (random positions: no two equally near).
    rng = np.random.default_rng(3)
    for n, k in [(2, 1), (5, 2), (197, 1), (600, 30), (1500, 75)]:
        xy = rng.uniform(0.0, 1024.0, (n, 2))
        groups = rng.integers(0, k, n)
        compared = [hybrid.nearest_neighbours(xy), hybrid.nearest_neighbours(xy, groups)]
        monkeypatch.setattr(hybrid, "BRUTE_FORCE_MAX", 0)
        tree = [hybrid.nearest_neighbours(xy), hybrid.nearest_neighbours(xy, groups)]
        monkeypatch.undo()
        for a, b in zip(compared, tree):
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("bad", [{"probes": 0}, {"max_rounds": 0}, {"noise_px": -1.0}])
def test_bad_options(problem, bad):
    with pytest.raises(InputError, match="woa-lm option"):
        hybrid.solve(problem, None, rng=0, **bad)
