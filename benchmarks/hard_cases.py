"""Hard cases: random true sensors across the default box; how often each method finds the optimum.

For each of ``--cases`` random true parameter sets (φ3 anywhere on the circle, principal point
anywhere on the detector, f within ±20 %, tilts within ±0.05 rad, distortion anywhere in its
box; each drawn uniformly from the box shrunk by 5 % at both ends so that the least-squares
optimum lies inside the box), simulate the paper's 197 positions with σ = 0.05 px and compare,
against the least-squares optimum (scipy.optimize.least_squares started at the truth, tight
tolerances):

- WOA-LM with ``--seeds`` seeds per case;
- LM from the nominal initial values (one run per case: it is deterministic);
- LM from ``--seeds`` random starts drawn uniformly in the box.

A run "reaches the optimum" when its RMS equals the reference RMS to 1e-4 relative.
Usage: ``python benchmarks/hard_cases.py [--cases 20] [--seeds 10]``.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import scipy.optimize as so

from starcal.lab.simulate import simulate
from starcal.model.parameters import DEFAULT_FREE, INDEX, Parameters, default_bounds
from starcal.lab.problem import LabProblem
from starcal.solvers import METHODS

NOISE_PX = 0.05
REL_TOL = 1e-4


def random_truths(n: int, seed: int = 7, margin: float = 0.05) -> list[dict[str, float]]:
    """``n`` true parameter sets drawn uniformly in the paper sensor's default box (shrunk)."""
    sensor = simulate("paper").sensor
    lo, hi = default_bounds(sensor)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        t = {}
        for name in DEFAULT_FREE:
            a, b = lo[INDEX[name]], hi[INDEX[name]]
            m = margin * (b - a)
            t[name] = float(rng.uniform(a + m, b - m))
        out.append(t)
    return out


def case_problem(truth: dict[str, float], seed: int) -> tuple[LabProblem, float]:
    """The simulated problem of one case (nominal start values) and its optimal RMS."""
    sim = simulate("paper", noise_px=NOISE_PX, seed=seed, truth=truth)
    problem = LabProblem(sim.data, Parameters.nominal(sim.sensor))
    xt = np.array([truth[n] for n in problem.free_names])
    ref = so.least_squares(problem.residuals, xt, jac=lambda x: problem.residuals_and_jacobian(x)[1],
                           method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    return problem, float(np.sqrt(2.0 * ref.cost / problem.n_points))


def reached(problem: LabProblem, cost: float, rms_ref: float) -> bool:
    return abs(np.sqrt(2.0 * cost / problem.n_points) - rms_ref) <= REL_TOL * rms_ref


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=20)
    ap.add_argument("--seeds", type=int, default=10)
    args = ap.parse_args(argv)
    hyb = METHODS["woa-lm"].solve
    lm = METHODS["lm"].solve
    counts = {"woa-lm": [0, 0], "lm nominal": [0, 0], "lm random": [0, 0]}
    times = []
    rng = np.random.default_rng(2024)
    for k, truth in enumerate(random_truths(args.cases)):
        problem, rms_ref = case_problem(truth, seed=k)
        x0 = problem.parameters.pack()
        r = lm(problem, x0)
        counts["lm nominal"][0] += reached(problem, r.cost, rms_ref)
        counts["lm nominal"][1] += 1
        for s in range(args.seeds):
            t0 = time.perf_counter()
            r = hyb(problem, x0, rng=np.random.default_rng(1000 * k + s))
            times.append(time.perf_counter() - t0)
            counts["woa-lm"][0] += reached(problem, r.cost, rms_ref) and r.success
            counts["woa-lm"][1] += 1
            xs = problem.lower + (problem.upper - problem.lower) * rng.random(problem.n_free)
            r = lm(problem, xs)
            counts["lm random"][0] += reached(problem, r.cost, rms_ref)
            counts["lm random"][1] += 1
    print(f"{args.cases} random true sensors across the default box, σ = {NOISE_PX} px, "
          f"197 positions; optimum = least_squares from the truth, RMS to {REL_TOL:g} relative")
    for name, (ok, n) in counts.items():
        print(f"  {name:<11} reached the optimum {ok:4d}/{n:<4d} failed {n - ok:4d} "
              f"({100.0 * (n - ok) / n:5.1f} %)")
    t = np.array(times) * 1e3
    print(f"  woa-lm time per calibration: median {np.median(t):.1f} ms, 90th percentile "
          f"{np.percentile(t, 90):.1f} ms, max {t.max():.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
