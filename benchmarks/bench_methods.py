"""Speed of the methods on the paper preset (197 positions, σ = 0.04 px): medians of repeated runs.

Prints, per method, the median wall time of a solve (the problem built once; kernels warmed
up first), and the ratios that matter: vectorised WOA against the same WOA written the plain
way (one whale at a time), WOA-LM against scipy.optimize.least_squares.  Targets from issue 3:
WOA-LM <= 50 ms, WOA (30 whales x 500 iterations) <= 150 ms; issue 20: WOA within 20 ms.
Times are the CPU time of this thread (``time.thread_time``): on a machine shared with other
work a call longer than the scheduler's slice waits for the CPU, and wall time would measure
the load.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.optimize as so

from starcal.lab.simulate import simulate
from starcal.model.parameters import Parameters
from starcal.lab.problem import LabProblem
from starcal.solvers import METHODS
from starcal.solvers.woa import solve_plain


def median_ms(fn, repeat: int) -> tuple[float, object]:
    out = fn()  # warm-up (compiled kernels, caches)
    ts = []
    for _ in range(repeat):
        t0 = time.thread_time()
        out = fn()
        ts.append(time.thread_time() - t0)
    return float(np.median(ts) * 1e3), out


def main() -> int:
    sim = simulate("paper", noise_px=0.04, seed=11)
    problem = LabProblem(sim.data, Parameters.nominal(sim.sensor))
    x0 = problem.parameters.pack()
    jac = lambda x: problem.residuals_and_jacobian(x)[1]  # noqa: E731
    seeds = iter(range(10**6))
    rms = lambda r: float(np.sqrt(2.0 * r.cost / problem.n_points))  # noqa: E731
    rows = []
    t_hyb, r = median_ms(lambda: METHODS["woa-lm"].solve(problem, x0, rng=next(seeds)), 21)
    rows.append(("woa-lm (default)", t_hyb, rms(r), r.nfev))
    t_lm, r = median_ms(lambda: METHODS["lm"].solve(problem, x0), 21)
    rows.append(("lm from nominal", t_lm, rms(r), r.nfev))
    t_sp, r = median_ms(lambda: so.least_squares(problem.residuals, x0, jac=jac, method="trf",
                                                 bounds=(problem.lower, problem.upper),
                                                 xtol=1e-12, ftol=1e-12, gtol=1e-12), 11)
    rows.append(("scipy least_squares trf", t_sp, rms(r), r.nfev))
    t_li, r = median_ms(lambda: METHODS["li"].solve(problem, x0), 11)
    rows.append(("li", t_li, rms(r), r.nfev))
    t_two, r = median_ms(lambda: METHODS["two-step"].solve(problem, x0), 11)
    rows.append(("two-step", t_two, rms(r), r.nfev))
    t_woa, r = median_ms(lambda: METHODS["woa"].solve(problem, x0, rng=next(seeds)), 7)
    rows.append(("woa 30x500 (vectorised)", t_woa, rms(r), r.nfev))
    # The plain loop is ~20x slower: time a 50-iteration run and scale (the work per iteration
    # is the same at every iteration).
    t_plain50, _ = median_ms(lambda: solve_plain(problem, x0, rng=1, max_iter=50), 3)
    t_plain = t_plain50 * 10
    rows.append(("woa 30x500 plain (x10 of 50 it)", t_plain, float("nan"), 15001))
    print(f"paper preset, {problem.n_points} positions, σ = 0.04 px, {problem.n_free} free "
          "parameters; median CPU time per calibration")
    print(f"  {'method':<32} {'median ms':>10} {'RMS px':>10} {'evals':>7}")
    for name, t, r_, nf in rows:
        print(f"  {name:<32} {t:10.2f} {r_:10.5f} {nf:7d}")
    print(f"  ratio plain / vectorised WOA: {t_plain / t_woa:.1f}")
    print(f"  ratio woa-lm / scipy least_squares: {t_hyb / t_sp:.2f}")
    print(f"  targets: woa-lm {t_hyb:.1f} ms <= 50 ms: {'met' if t_hyb <= 50 else 'MISSED'}; "
          f"woa {t_woa:.1f} ms <= 150 ms: {'met' if t_woa <= 150 else 'MISSED'}, "
          f"<= 20 ms (issue 20): {'met' if t_woa <= 20 else 'MISSED'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
