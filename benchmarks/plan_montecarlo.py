"""The README's figures of ``starcal plan`` (not a unit test).

    python benchmarks/plan_montecarlo.py [--points 197] [--trials 1000]

The paper preset's truth as the nominal values (a prior calibration's role): the even and the
optimal design of N positions (time of each), the smallest N of the optimal design that
matches the even grid, then a Monte Carlo of each design (σ 0.04 px, seeds 0 .. T-1, LM from
the truth): the mean and worst over the 17 x 17 grid of the actual relative errors' RMS
against the prediction.
"""

from __future__ import annotations

import argparse
import time

from starcal.experiments.pointing import lab_trials
from starcal.lab.plan import Planner
from starcal.lab.simulate import simulate
from starcal.model.parameters import DEFAULT_FREE


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=197)
    ap.add_argument("--trials", type=int, default=1000)
    a = ap.parse_args()
    sim = simulate("paper")
    t0 = time.perf_counter()
    planner = Planner(sim.truth.with_free(DEFAULT_FREE), sim.sensor)
    even = planner.even(a.points)
    opt = planner.optimal(a.points)
    print(f"even {a.points}: mean {even.mean_arcsec:.4f}, worst {even.worst_arcsec:.4f} arcsec "
          f"({even.time_s:.3f} s)")
    gain = opt.mean_arcsec / even.mean_arcsec - 1
    print(f"optimal {a.points}: mean {opt.mean_arcsec:.4f} ({gain:+.1%}), "
          f"worst {opt.worst_arcsec:.4f} ({opt.worst_arcsec / even.worst_arcsec - 1:+.1%}) arcsec "
          f"({opt.time_s:.2f} s; passes {[round(h, 4) for h in opt.history_arcsec]})")
    t = time.perf_counter()
    n, match = planner.smallest_matching(even.mean_arcsec, a.points)
    print(f"smallest optimal N matching the even {a.points}: {n} (mean {match.mean_arcsec:.4f}, "
          f"worst {match.worst_arcsec:.4f}; search {time.perf_counter() - t:.1f} s; all "
          f"{time.perf_counter() - t0:.1f} s)", flush=True)
    for name, p in (("even", even), ("optimal", opt), (f"optimal {n}", match)):
        c = lab_trials(a.trials, noise_px=0.04, angles=(p.theta1, p.theta2))
        e = c.empirical_relative
        print(f"Monte Carlo {name} ({c.trials} calibrations, {c.failed} failed): empirical mean "
              f"{e.mean():.4f} (predicted/empirical {p.mean_arcsec / e.mean():.3f}), worst "
              f"{e.max():.4f} ({p.worst_arcsec / e.max():.3f}) arcsec", flush=True)


if __name__ == "__main__":
    main()
