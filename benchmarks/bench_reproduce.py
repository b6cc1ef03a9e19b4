"""``starcal reproduce`` wall time: the full run (--trials 30, the issue's <= 120 s on 2 cores)
and how the trials scale with worker processes.

Prints: the full run's time (one run: it is the figure the issue asks for), the median time of
one calibration per method from that run's trials.csv, and the medians of the trials' time in
three reduced runs (--trials 3) with 1 and 2 workers and their ratio (the summary, figures and
report are serial and left out of that ratio).  The load average is printed too: other
work on the machine slows every figure here.
"""

from __future__ import annotations

import csv
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

BUDGET_S = 120.0


def _starcal() -> list[str]:
    return [sys.executable, "-m", "starcal"]


def _run(trials: int, workers: int, out: Path) -> tuple[float, float]:
    """(wall time of the command, time of its trials as it reports them), s."""
    t0 = time.perf_counter()
    p = subprocess.run(_starcal() + ["reproduce", "--trials", str(trials), "--workers",
                                     str(workers), "--out", str(out)], check=True,
                       capture_output=True, text=True)
    wall = time.perf_counter() - t0
    m = re.search(r"the trials ([0-9.]+) s", p.stdout)
    return wall, float(m.group(1)) if m else float("nan")


def main() -> None:
    print(f"load average before: {os.getloadavg()[0]:.2f} (CPUs: {os.cpu_count()})")
    with tempfile.TemporaryDirectory() as tmp:
        full = Path(tmp) / "full"
        t, trials_t = _run(30, 2, full)
        print(f"starcal reproduce --trials 30 --workers 2: {t:.1f} s "
              f"({'within' if t <= BUDGET_S else 'OVER'} the {BUDGET_S:.0f} s budget; "
              f"the trials {trials_t:.1f} s of it)")
        per = defaultdict(list)
        with open(full / "trials.csv", newline="") as f:
            for r in csv.DictReader(f):
                per[r["method"]].append(float(r["time_ms"]))
        for m, v in per.items():
            print(f"  {m:<9} median {statistics.median(v):8.2f} ms per calibration, "
                  f"{sum(v) / 1e3:7.1f} s in all ({len(v)} calibrations)")
        times = {}
        for w in (1, 2):
            runs = [_run(3, w, Path(tmp) / f"w{w}-{k}")[1] for k in range(3)]
            times[w] = statistics.median(runs)
            print(f"--trials 3 --workers {w}: trials median {times[w]:.1f} s of "
                  f"{', '.join(f'{r:.1f}' for r in runs)}")
        print(f"speed-up of the trials with 2 workers: {times[1] / times[2]:.2f}x")
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
