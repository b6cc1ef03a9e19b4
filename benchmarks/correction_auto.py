"""``--correction auto`` on simulated lab data: how often it turns a correction on.

1. Without either effect (Brown + noise only): the fraction of data sets in which ``auto``
   turns anything on (the rule of :mod:`starcal.core.correction` promises at most 0.05:
   1.96 one-sided per candidate, two candidates), with its binomial stderr, and each
   candidate's t over the sets (about N(≤0, 1) each).
2. With a smooth extra distortion of 0.2 px RMS and with an S-curve of 0.03 px: the fraction
   in which ``auto`` turns the right one on.

Usage: ``python benchmarks/correction_auto.py [SETS] [POSITIONS] [effects]`` (default 100 sets
of 500 positions, σ 0.05 px, and SETS/5 (at least 10) with each effect; a few minutes on one
core; ``effects``: only part 2).

Measured (2 shared cores): no effect, 100 sets of 500 positions: on in 0 (off in 100 %); t of
the spline mean −1.02, sd 1.04, of the S-curve mean −1.11, sd 1.18.  With a 0.2 px field:
spline chosen in 10 of 10 sets; with a 0.03 px S-curve: s-curve in 10 of 10 (500 positions).
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from starcal.core.correction import parse_correction
from starcal.lab.correction import correct_lab
from starcal.lab.fit import calibrate
from starcal.lab.simulate import simulate


def run(n_sets: int, n_points: int, **effects) -> tuple[list, list]:
    chosen, ts = [], []
    for s in range(n_sets):
        sim = simulate("paper", n_points=n_points, noise_px=0.05, seed=1000 + s, **effects)
        base = calibrate(sim.data, "lm", seed=0)
        lc = correct_lab(sim.data, base, parse_correction("auto"), seed=0)
        chosen.append(lc.selection["chosen"])
        ts.append([c["t"] for c in lc.selection["candidates"].values()])
    return chosen, ts


def main() -> None:
    n_sets = int(sys.argv[1]) if len(sys.argv) > 1 else 100
    n_points = int(sys.argv[2]) if len(sys.argv) > 2 else 500
    t0 = time.perf_counter()
    only_effects = len(sys.argv) > 3 and sys.argv[3] == "effects"
    chosen, ts = run(0 if only_effects else n_sets, n_points)
    if not only_effects:
        on = sum(c is not None for c in chosen)
        p = on / n_sets
        print(f"no effect, {n_sets} sets of {n_points} positions: auto turned a correction "
              f"on in {on} ({p:.3f} ± {math.sqrt(max(p * (1 - p), 1e-9) / n_sets):.3f}); "
              f"off in {1 - p:.1%}")
        t = np.array(ts)
        print(f"  t of spline: mean {t[:, 0].mean():+.2f}, sd {t[:, 0].std(ddof=1):.2f}; "
              f"t of s-curve: mean {t[:, 1].mean():+.2f}, sd {t[:, 1].std(ddof=1):.2f}")
    n_eff = max(10, n_sets // 5)
    for name, eff in (("extra distortion 0.2 px", {"extra_distortion_rms_px": 0.2}),
                      ("S-curve 0.03 px", {"s_curve_px": 0.03})):
        chosen, _ = run(n_eff, n_points, **eff)
        print(f"{name}, {n_eff} sets: chosen {dict((c, chosen.count(c)) for c in set(chosen))}")
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
