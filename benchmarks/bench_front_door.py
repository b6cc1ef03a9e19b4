"""The lab front door, ``calibrate(data, "lm")``, beside the LM solve it wraps (issue 20, item 3:
at most 20 % over the solve), and where the rest of its time goes.

197 points, paper preset, σ = 0.04 px, from the nominal values.  "the solve" is
``lm.solve(problem, x0)`` on a problem built once; "the front door" is everything a user's call
costs (checks, the problem, the solve, outliers, covariance, result, diagnosis).  Medians over
repeated runs in one process (ratios within one run), on the CPU clock of this thread
(``time.thread_time``): on a machine shared with other work a call longer than the scheduler's
slice waits for the CPU, and wall time then measures the load, not the code (wall medians
beside).  The breakdown times each stage inside the front door by wrapping its function (each
wrapper adds about a microsecond).
"""

from __future__ import annotations

import statistics
import time
from collections import defaultdict

from starcal.core import runner
from starcal.lab import fit
from starcal.lab.fit import calibrate
from starcal.lab.problem import LabProblem
from starcal.lab.simulate import simulate
from starcal.model.parameters import Parameters
from starcal.solvers import lm

REPEAT = 300


CLOCK = time.thread_time


def median_time(fn, repeat: int, clock=CLOCK) -> float:
    fn()  # warm-up (loads compiled kernels)
    ts = []
    for _ in range(repeat):
        t0 = clock()
        fn()
        ts.append(clock() - t0)
    return statistics.median(ts)


def breakdown(fn, repeat: int) -> dict[str, float]:
    """Median time of each wrapped stage per call of ``fn``."""
    stages = {"checks (check_lab_data)": (fit, "check_lab_data"),
              "problem (lab_problem)": (fit, "lab_problem"),
              "warm-up (lm.warm_up)": (runner.lm, "warm_up"),
              "outliers (robust.assess)": (runner.robust, "assess"),
              "result (build_result)": (runner, "build_result"),
              "diagnosis (diagnose)": (runner, "diagnose")}
    spent: dict[str, list[float]] = defaultdict(list)
    originals = {}
    for label, (mod, name) in stages.items():
        orig = getattr(mod, name)
        originals[label] = (mod, name, orig)

        def timed(*a, _orig=orig, _label=label, **k):
            t0 = CLOCK()
            try:
                return _orig(*a, **k)
            finally:
                spent[_label].append(CLOCK() - t0)
        setattr(mod, name, timed)
    try:
        fn()
        spent.clear()
        for _ in range(repeat):
            fn()
    finally:
        for mod, name, orig in originals.values():
            setattr(mod, name, orig)
    # A stage called k times per front door: its median per call times k.
    return {label: statistics.median(v) * len(v) / repeat for label, v in spent.items()}


def main() -> None:
    sim = simulate("paper", n_points=197, noise_px=0.04, seed=1)
    p0 = Parameters.nominal(sim.sensor)
    x0 = p0.pack()
    problem = LabProblem(sim.data, p0)

    def solve():
        return lm.solve(problem, x0)

    def front_door():
        return calibrate(sim.data, "lm", sensor=sim.sensor, seed=0)

    t_solve = median_time(solve, REPEAT)
    t_door = median_time(front_door, REPEAT)
    w_solve = median_time(solve, REPEAT, time.perf_counter)
    w_door = median_time(front_door, REPEAT, time.perf_counter)
    res, sol = front_door(), solve()
    print("calibrate(method='lm') beside its solve: 197 points, paper preset, sigma = 0.04 px")
    print(f"  {'':42} {'CPU':>9} {'wall':>10}")
    print(f"  {'the solve (lm.solve, problem built once)':42} {t_solve * 1e3:6.3f} ms "
          f"{w_solve * 1e3:7.3f} ms")
    print(f"  {'the front door (calibrate)':42} {t_door * 1e3:6.3f} ms {w_door * 1e3:7.3f} ms")
    print(f"  front door / solve: {t_door / t_solve:.2f} CPU, {w_door / w_solve:.2f} wall "
          f"(target <= 1.20); same optimum: cost {res.cost:.12g} vs {sol.cost:.12g}")
    print(f"  median of {REPEAT} calls each; inside the front door (CPU, median per call):")
    for label, t in breakdown(front_door, REPEAT).items():
        print(f"    {label:<30} {t * 1e3:7.3f} ms")


if __name__ == "__main__":
    main()
