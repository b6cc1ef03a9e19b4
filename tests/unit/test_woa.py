"""WOA on its own: the vectorised loop equals the plain one, one batched call per iteration,
the reference update rules, and it optimises where the landscape allows."""

from __future__ import annotations

import math

import numpy as np
import pytest

from starcal.lab.simulate import simulate
from starcal.errors import InputError
from starcal.model.parameters import Parameters
from starcal.lab.problem import LabProblem
from starcal.solvers import woa

VARIANTS = [
    {},
    {"coefficients": "vector"},
    {"spiral": "shrinking"},
    {"random_whale": "per-dimension"},
    {"coefficients": "vector", "spiral": "shrinking", "random_whale": "per-dimension"},
    {"normalize": False},
]


@pytest.fixture(scope="module")
def lab():
    sim = simulate("paper", n_points=40, noise_px=0.05, seed=2)
    return LabProblem(sim.data, Parameters.nominal(sim.sensor))


class Quadratic:
    """``r = x − c`` over a box: a bowl with its minimum (0) at ``c``."""

    def __init__(self, c, lo, hi):
        self.c = np.asarray(c, float)
        self.lower, self.upper = np.asarray(lo, float), np.asarray(hi, float)
        self.n_free = self.n_residuals = self.c.size
        self.batch_calls = self.batch_rows = self.single_calls = 0

    def residuals(self, x):
        self.single_calls += 1
        return np.asarray(x, float) - self.c

    def residuals_batch(self, X):
        self.batch_calls += 1
        self.batch_rows += len(X)
        return np.atleast_2d(X) - self.c


@pytest.mark.parametrize("variant", VARIANTS, ids=lambda v: ",".join(map(str, v.values())) or "default")
def test_vectorised_equals_plain(lab, variant):
    a = woa.solve(lab, None, rng=9, max_iter=25, **variant)
    b = woa.solve_plain(lab, None, rng=9, max_iter=25, **variant)
    # Same random numbers in the same order and the same arithmetic: the same trajectory.
    np.testing.assert_allclose(a.x, b.x, rtol=1e-12, atol=0)
    np.testing.assert_allclose(a.info.history, b.info.history, rtol=1e-12)
    assert a.nfev == b.nfev == 30 * 25 + 1


class StepByStep:
    """A lab problem behind a wrapper that forwards its attributes (as the robust loss's
    does): :func:`woa.solve` does not take the lab kernel's inputs from it, and steps the swarm."""

    def __init__(self, problem):
        self._problem = problem

    def __getattr__(self, name):
        return getattr(self._problem, name)


@pytest.mark.parametrize("variant", VARIANTS, ids=lambda v: ",".join(map(str, v.values())) or "default")
def test_compiled_loop_equals_the_swarms_steps(lab, variant, monkeypatch):
    # The whole loop compiled over the lab kernel, its random numbers drawn at once: the same
    # stream and arithmetic as Swarm.step, so the same trajectory to the bit.
    steps = []
    step = woa.Swarm.step
    monkeypatch.setattr(woa.Swarm, "step", lambda sw: (steps.append(1), step(sw)))
    a = woa.solve(lab, None, rng=4, max_iter=40, **variant)
    assert not steps
    b = woa.solve(StepByStep(lab), None, rng=4, max_iter=40, **variant)
    assert len(steps) == 40
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.info.history, b.info.history)
    assert a.cost == b.cost and a.nfev == b.nfev and a.nit == b.nit == 40


def test_one_batched_call_per_iteration():
    q = Quadratic([1.0, -2.0, 0.5], [-5] * 3, [5] * 3)
    r = woa.solve(q, None, rng=0, n_whales=12, max_iter=17)
    assert q.batch_calls == 17 and q.batch_rows == 12 * 17
    assert q.single_calls == 1  # the final residuals of the leader only
    assert r.nit == 17 and r.nfev == 12 * 17 + 1


def test_converges_on_a_bowl_at_the_origin():
    # A bowl centred on the origin of the search coordinates: |C·X* − X| -> 0 as the whales
    # close in, so they contract geometrically onto the minimum.
    q = Quadratic([0.0, 0.0, 0.0, 0.0], [-5] * 4, [5] * 4)
    r = woa.solve(q, None, rng=1, max_iter=300, normalize=False)
    assert np.max(np.abs(r.x)) < 1e-8


def test_off_origin_precision_is_set_by_a():
    # Known property of the reference update: with the leader X* away from the origin,
    # |C·X* − X| stays about |C − 1|·|X*| when X ≈ X*, so the encircling whales scatter by
    # ~a·|X*| and only settle as a -> 0.  At the end a = 2/T, giving errors of order
    # (2/T)·|X*| ~ 1e-2 of the box for T = 300 (measured 0.005 of the box here); WOA alone is
    # a coarse optimiser by construction, which is why the hybrid hands over to LM.
    q = Quadratic([1.0, -2.0, 0.5, 3.0], [-5] * 4, [5] * 4)
    r = woa.solve(q, None, rng=1, max_iter=300)
    err = np.max(np.abs(r.x - q.c)) / 10.0
    assert 1e-6 < err < 0.02
    assert not r.success and r.status == 5


def test_leader_never_worsens_and_whales_stay_in_the_box(lab):
    sw = woa.Swarm(lab, np.random.default_rng(4), n_whales=20, max_iter=30)
    for _ in range(30):
        sw.step()
        assert np.all(sw.U >= 0.0) and np.all(sw.U <= 1.0)
    h = np.array(sw.history)
    assert np.all(np.diff(h) <= 0)
    assert np.all(sw.best_x >= lab.lower) and np.all(sw.best_x <= lab.upper)


def test_schedule_a_falls_from_2_to_0():
    q = Quadratic([0.0], [-1], [1])
    sw = woa.Swarm(q, np.random.default_rng(0), n_whales=3, max_iter=4)
    seen = []
    for _ in range(4):
        seen.append(sw.schedule())
        sw.step()
    assert [a for a, _ in seen] == [2.0, 1.5, 1.0, 0.5]
    assert [a2 for _, a2 in seen] == [-1.0, -1.25, -1.5, -1.75]


def test_update_rules_by_hand():
    # Three whales in one dimension, leader at 0.5; draws chosen to exercise each branch.
    U = np.array([[0.2], [0.9], [0.6]])
    star = np.array([0.5])
    a = 1.5
    # columns: r1, r2, p, l-uniform, random whale
    D = np.array([[0.5, 0.25, 0.1, 0.3, 0.0],    # A = 0 (|A| < 1): encircle the leader
                  [1.0, 0.5, 0.2, 0.3, 0.4],     # A = 1.5: explore around whale floor(0.4*3) = 1
                  [0.0, 0.0, 0.7, 0.75, 0.0]])   # p >= 0.5: spiral with l = 0.5
    out = np.empty_like(U)
    woa._move(U, star, D, a, -1.0, 1.0, False, False, False, np.zeros(1), np.ones(1), out)
    assert out[0, 0] == pytest.approx(0.5 - 0.0 * abs(0.5 * 0.5 - 0.2))
    A, C = 2 * a * 1.0 - a, 2 * 0.5
    assert out[1, 0] == pytest.approx(np.clip(0.9 - A * abs(C * 0.9 - 0.9), 0, 1))
    l = 0.5
    assert out[2, 0] == pytest.approx(abs(0.5 - 0.6) * math.exp(l) * math.cos(2 * math.pi * l) + 0.5)


def test_include_x0_places_the_guess(lab):
    x0 = lab.parameters.pack()
    sw = woa.Swarm(lab, np.random.default_rng(0), init=x0[None])
    np.testing.assert_allclose(sw.to_free(sw.U[0]), x0, rtol=1e-12)
    r = woa.solve(lab, x0, rng=0, max_iter=1, include_x0=True)
    assert r.cost <= 0.5 * float(lab.residuals(x0) @ lab.residuals(x0))


@pytest.mark.parametrize("bad", [{"coefficients": "matrix"}, {"spiral": "x"},
                                 {"random_whale": "any"}, {"n_whales": 1}, {"max_iter": 0}])
def test_bad_options_are_input_errors(lab, bad):
    with pytest.raises(InputError, match="WOA option"):
        woa.solve(lab, None, rng=0, **bad)


def test_unbounded_box_is_refused():
    q = Quadratic([0.0], [-np.inf], [1.0])
    with pytest.raises(InputError, match="finite bounds"):
        woa.solve(q, None, rng=0)


def test_woa_stays_short_of_the_floor_even_in_a_box_around_the_truth():
    # The claim printed by `starcal compare` and the reproduce report: with the paper-sized
    # budget, WOA in a box 1/100 as wide as the default one, centred on the truth, still ends
    # several times above the floor (measured 0.29-0.65 px for seeds 0-2 at σ = 0.04 px,
    # floor 0.056 px).
    from starcal.lab.fit import calibrate
    from starcal.lab.simulate import simulate
    from starcal.metrics import statistical_floor
    from starcal.model.parameters import Parameters

    sim = simulate("paper", noise_px=0.04, seed=1)
    nominal = Parameters.nominal(sim.sensor)
    half = (nominal.upper - nominal.lower) / 2 * 0.01
    v = sim.truth.values
    box = {n: (v[i] - half[i], v[i] + half[i])
           for i, n in enumerate(nominal.names) if nominal.free[i]}
    params = sim.truth.with_free(nominal.free_names).with_bounds(**box)
    floor = statistical_floor(0.04, 197, 10)
    for seed in range(3):
        r = calibrate(sim.data, "woa", sensor=sim.sensor, parameters=params, seed=seed)
        assert 3 * floor < r.rms < 2.0, r.rms
        assert not r.success
