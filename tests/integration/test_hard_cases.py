"""Hard cases: 20 random true sensors across the default box, 10 seeds each: WOA-LM reaches the
global optimum in all 200 runs (the cases and the reference come from benchmarks/hard_cases.py,
which also prints how often LM alone fails)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from starcal.solvers import METHODS

_path = Path(__file__).resolve().parents[2] / "benchmarks" / "hard_cases.py"
_spec = importlib.util.spec_from_file_location("hard_cases", _path)
hard_cases = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(hard_cases)

TRUTHS = hard_cases.random_truths(20)


def test_the_cases_cover_the_box():
    # φ3 over the circle, principal point over the detector, f over ±20 %.
    phi3 = np.array([t["phi3"] for t in TRUTHS])
    u0 = np.array([t["u0"] for t in TRUTHS])
    f = np.array([t["f"] for t in TRUTHS])
    assert np.ptp(phi3) > 4.0 and np.ptp(u0) > 600 and np.ptp(f) / 35.042 > 0.2


@pytest.mark.slow
@pytest.mark.parametrize("case", range(20))
def test_woa_lm_reaches_the_global_optimum(case):
    problem, rms_ref = hard_cases.case_problem(TRUTHS[case], seed=case)
    for s in range(10):
        r = METHODS["woa-lm"].solve(problem, None, rng=np.random.default_rng(1000 * case + s))
        assert r.success, (case, s, r.message)
        assert hard_cases.reached(problem, r.cost, rms_ref), (case, s, r.message)
