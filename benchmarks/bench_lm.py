"""LM on 197 points (paper preset, σ = 0.04 px) beside scipy.optimize.least_squares.

Prints medians over repeated runs in one process, so the ratios are fair on a noisy machine, on
the CPU clock of this thread (``time.thread_time``): on a machine shared with other work a call
longer than the scheduler's slice waits for the CPU, and wall time would measure the load.
Every solver starts from the nominal values and is checked to reach the same optimum.
"""

from __future__ import annotations

import statistics
import time

from scipy.optimize import least_squares

from starcal.lab.fit import calibrate
from starcal.lab.simulate import simulate
from starcal.model.parameters import Parameters
from starcal.lab.problem import LabProblem
from starcal.solvers import lm


def median_time(fn, repeat: int) -> tuple[float, object]:
    out = fn()  # warm-up (loads compiled kernels)
    ts = []
    for _ in range(repeat):
        t0 = time.thread_time()
        out = fn()
        ts.append(time.thread_time() - t0)
    return statistics.median(ts), out


def main() -> None:
    sim = simulate("paper", n_points=197, noise_px=0.04, seed=1)
    p0 = Parameters.nominal(sim.sensor)
    x0 = p0.pack()
    pb = LabProblem(sim.data, p0)

    def ours():
        return lm.solve(LabProblem(sim.data, p0), x0)

    def front_door():
        return calibrate(sim.data, "lm", sensor=sim.sensor)

    def scipy_fd():
        return least_squares(pb.residuals, x0, jac="2-point", method="trf", x_scale="jac",
                             ftol=1e-12, xtol=1e-12, gtol=1e-12)

    def scipy_lm_fd():
        return least_squares(pb.residuals, x0, jac="2-point", method="lm", x_scale="jac",
                             ftol=1e-12, xtol=1e-12, gtol=1e-12)

    def scipy_analytic():
        return least_squares(pb.residuals, x0, jac=lambda x: pb.residuals_and_jacobian(x)[1],
                             method="trf", x_scale="jac", ftol=1e-12, xtol=1e-12, gtol=1e-12)

    def ours_built_once():
        return lm.solve(pb, x0)

    rows = [("starcal lm (solver, problem built inside)", ours, 200),
            ("starcal lm (solver, problem built once)", ours_built_once, 200),
            ("starcal calibrate(method='lm') front door", front_door, 100),
            ("scipy least_squares trf, 2-point FD jac", scipy_fd, 30),
            ("scipy least_squares lm (MINPACK), 2-point FD jac", scipy_lm_fd, 30),
            ("scipy least_squares trf, our analytic jac", scipy_analytic, 30)]
    results = []
    for name, fn, rep in rows:
        t, out = median_time(fn, rep)
        cost = out.cost
        results.append((name, t, cost, rep))
    base = results[0][1]
    best = min(r[2] for r in results)
    print("LM calibration, 197 points, paper preset, sigma = 0.04 px, from nominal values")
    print(f"{'solver':<52} {'median':>10} {'ratio':>7} {'runs':>5}  cost / best - 1")
    for name, t, cost, rep in results:
        print(f"{name:<52} {t * 1e3:8.3f} ms {t / base:7.2f} {rep:5d}  {cost / best - 1:.1e}")
    print(f"budget: starcal lm <= 3 ms median and faster than scipy with a FD Jacobian: "
          f"{'met' if base <= 3e-3 and base < results[3][1] else 'NOT MET'}")
    # Issue 20, item 3: at least 2x scipy's trf given the same analytic Jacobian, at the same
    # optimum (the costs agree to the digits printed above).  Like scipy's rows, the solver
    # on the problem built once; the problem built inside it too, beside.
    same_jac = results[5]
    print(f"starcal lm vs scipy trf with the same analytic Jacobian: "
          f"{same_jac[1] / results[1][1]:.2f}x faster (problem built once; target >= 2), "
          f"{same_jac[1] / base:.2f}x (problem built inside); costs differ by "
          f"{abs(same_jac[2] - results[1][2]) / best:.1e} relative")


if __name__ == "__main__":
    main()
