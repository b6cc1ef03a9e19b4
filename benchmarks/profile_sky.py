"""Where ``calibrate-sky`` spends its time and memory, stage by stage (issue 20, item 2).

Simulates ``K`` images x 20 stars (``starcal simulate-sky``: the q1 camera of
:mod:`bench_sky_scale`, σ 0.1 px, seed 11), reads them, and runs the command's work
(:func:`starcal.workflows.sky.calibrate_sky`, ``--model q1``, Cauchy loss) and the JSON once in
this process after an untimed warm-up on 50 images (compiled kernels loaded).  Prints each
stage's wall time and this process's peak memory after it (``ru_maxrss``: it only grows, so a
stage that raises it holds the peak), then the functions of the largest cumulative time under
cProfile (a second run; profiling slows Python-level code, not the compiled kernels).

Usage: ``python benchmarks/profile_sky.py [K] [--top N]`` (default 10000, 40).  Timings on a
shared machine: compare within one run; the load average is printed.
"""

from __future__ import annotations

import cProfile
import os
import pstats
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main(argv: list[str]) -> int:
    top = 40
    if "--top" in argv:
        i = argv.index("--top")
        top = int(argv[i + 1])
        argv = argv[:i] + argv[i + 2:]
    K = int(argv[0]) if argv else 10000
    import numpy as np

    import starcal.workflows.sky as workflow
    from starcal.io.matches_csv import read_matches_csv

    with tempfile.TemporaryDirectory(prefix="starcal-profile-sky-") as tmp:
        csv = Path(tmp) / "sky.csv"
        subprocess.run([sys.executable, "-m", "starcal", "simulate-sky", "--images", str(K),
                        "--stars", "20", "--noise", "0.1", "--q2", "0", "--p1", "0", "--p2",
                        "0", "--seed", "11", "-o", str(csv)], check=True, capture_output=True)
        print(f"{K} images x 20 stars; imports: peak {_peak_mb():.0f} MB")
        t0 = time.perf_counter()
        m = read_matches_csv(csv)
        print(f"  read: {time.perf_counter() - t0:.2f} s, peak {_peak_mb():.0f} MB", flush=True)
        workflow.calibrate_sky(m.images(np.arange(min(50, m.n_images))), (1024, 768),
                               terms="q1", seed=1, loss="cauchy")

        def staged(name):  # the workflow's own reference to a stage, timed
            f = getattr(workflow, name)

            def timed(*a, **k):
                t = time.perf_counter()
                out = f(*a, **k)
                print(f"  {name}: {time.perf_counter() - t:.2f} s, peak {_peak_mb():.0f} MB",
                      flush=True)
                return out
            return f, timed

        stages = ("check_sky_data", "check_distinct_views", "initialise", "fit_sky",
                  "cross_validate_images", "judge_clock", "judge_weather")
        originals = {}
        for name in stages:
            originals[name], timed = staged(name)
            setattr(workflow, name, timed)
        t0 = time.perf_counter()
        out = workflow.calibrate_sky(m, (1024, 768), terms="q1", seed=1, loss="cauchy")
        t1 = time.perf_counter()
        text = out.calibration.to_json()
        t2 = time.perf_counter()
        print(f"  calibrate_sky: {t1 - t0:.2f} s; JSON ({len(text) / 1e6:.1f} MB): "
              f"{t2 - t1:.2f} s; peak {_peak_mb():.0f} MB; load {os.getloadavg()[0]:.1f}")
        for name, f in originals.items():
            setattr(workflow, name, f)
        prof = cProfile.Profile()
        prof.enable()
        workflow.calibrate_sky(m, (1024, 768), terms="q1", seed=1, loss="cauchy")
        prof.disable()
        pstats.Stats(prof).sort_stats("cumulative").print_stats(top)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
