"""The contract every registered solver keeps: one subclass of :class:`SolverContract` per method.

Data: the paper preset with 60 positions (small, so that WOA's budget stays cheap).
"""

from __future__ import annotations

import numpy as np
import pytest

from starcal.lab.fit import calibrate
from starcal.lab.simulate import simulate
from starcal.model.parameters import PARAMETER_NAMES, Parameters
from starcal.lab.problem import LabProblem
from starcal.core.result import CalibrationResult
from starcal.solvers import METHODS, STATUS, SolverResult

N_POINTS = 60


@pytest.fixture(scope="module")
def clean():
    return simulate("paper", n_points=N_POINTS, noise_px=0.0, seed=0)


@pytest.fixture(scope="module")
def noisy():
    return simulate("paper", n_points=N_POINTS, noise_px=0.05, seed=4)


def _problem(sim, params=None):
    return LabProblem(sim.data, params or Parameters.nominal(sim.sensor))


class SolverContract:
    method: str = ""
    options: dict = {}
    #: Largest RMS (px) accepted on noise-free data; None: the method promises no optimum.
    clean_rms_max: float = 1e-6

    def run(self, problem, seed=0, **extra):
        x0 = problem.parameters.pack()
        return METHODS[self.method].solve(problem, x0, rng=np.random.default_rng(seed),
                                    **{**self.options, **extra})

    def test_registered(self):
        assert self.method in METHODS

    def test_same_seed_same_answer(self, noisy):
        p = _problem(noisy)
        a, b = self.run(p, seed=3), self.run(p, seed=3)
        np.testing.assert_array_equal(a.x, b.x)
        assert a.cost == b.cost and a.nfev == b.nfev

    def test_result_fields_consistent(self, noisy):
        p = _problem(noisy)
        r = self.run(p)
        assert isinstance(r, SolverResult)
        assert r.x.shape == (p.n_free,)
        assert r.fun.shape == (p.n_residuals,)
        # fun is the problem's residuals at x, and cost is half their sum of squares.
        np.testing.assert_allclose(r.fun, p.residuals(r.x), rtol=0, atol=1e-9)
        assert r.cost == pytest.approx(0.5 * float(r.fun @ r.fun), rel=1e-12)
        if r.jac is not None:
            assert r.jac.shape == (p.n_residuals, p.n_free)
            np.testing.assert_allclose(r.jac, p.residuals_and_jacobian(r.x)[1], atol=1e-9)
        assert r.status in STATUS and isinstance(r.message, str) and r.message
        assert isinstance(r.success, bool)
        assert r.nfev >= 1 and r.nit >= 0 and r.njev >= 0

    def test_respects_bounds(self, noisy):
        # A box tight around the truth (but not containing the optimum for every parameter):
        # the answer must stay inside whatever the data pull towards.
        t = noisy.truth
        base = Parameters.nominal(noisy.sensor)
        v, lo, hi = base.values.copy(), base.lower.copy(), base.upper.copy()
        for name, value, a, b in (("f", t["f"], t["f"] - 0.01, t["f"] + 0.01),
                                  ("u0", t["u0"] + 5.0, t["u0"] + 1.0, t["u0"] + 30.0),
                                  ("phi3", 0.0, -0.01, 0.01)):
            i = PARAMETER_NAMES.index(name)
            v[i], lo[i], hi[i] = value, a, b
        params = Parameters(v, base.free, lo, hi)
        p = _problem(noisy, params)
        r = self.run(p)
        assert np.all(r.x >= p.lower) and np.all(r.x <= p.upper)

    def test_noise_free_data(self, clean):
        p = _problem(clean)
        r = self.run(p)
        rms = float(np.sqrt(2.0 * r.cost / p.n_points))
        assert rms <= self.clean_rms_max
        assert r.success

    def test_front_door(self, noisy):
        res = calibrate(noisy.data, self.method, sensor=noisy.sensor, seed=5,
                        options=self.options)
        again = calibrate(noisy.data, self.method, sensor=noisy.sensor, seed=5,
                          options=self.options)
        assert isinstance(res, CalibrationResult) and res.method == self.method
        assert res.rms == again.rms
        assert np.isfinite(res.rms) and res.n_points == N_POINTS


class TestLM(SolverContract):
    method = "lm"


class TestWOALM(SolverContract):
    method = "woa-lm"


class TestWOA(SolverContract):
    method = "woa"
    options = {"max_iter": 40}

    def test_noise_free_data(self, clean):
        # WOA promises no optimum; what it does promise is a leader that never gets worse and
        # improves on the initial population.
        r = self.run(_problem(clean))
        h = r.info.history
        assert np.all(np.diff(h) <= 0) and h[-1] < h[0]
        assert r.cost == pytest.approx(0.5 * h[-1], rel=1e-9)

    def test_claims_no_convergence(self, noisy):
        r = self.run(_problem(noisy))
        assert r.status == 5 and not r.success and r.nfev == 30 * 40 + 1


class TestLi(SolverContract):
    method = "li"
    # Noise-free data: Li's distortion at the observed points leaves a bias of second order in
    # the distortion, δ·∂δ/∂X ≈ (3 q1 r²)·δ ≈ 2e-3 · 0.5 px at the paper's values (measured:
    # 8.4e-4 px): below 0.01 px.
    clean_rms_max = 0.01

    def test_biased_but_close(self, clean):
        r = self.run(_problem(clean))
        rms = float(np.sqrt(2.0 * r.cost / N_POINTS))
        assert 1e-6 < rms < 0.01  # visibly not exact, as its model differs from the truth


class TestTwoStep(SolverContract):
    method = "two-step"
    # Step 1 absorbs part of the distortion into f, principal point and tilts and step 2 never
    # revisits them; measured on this preset: 0.060 px (60 points), 0.062 px (197) noise-free.
    clean_rms_max = 0.2

    def test_biased(self, clean):
        r = self.run(_problem(clean))
        assert float(np.sqrt(2.0 * r.cost / N_POINTS)) > 0.01


def test_every_registered_method_has_a_contract_test():
    tested = {c.method for c in SolverContract.__subclasses__()}
    assert tested == set(METHODS)
