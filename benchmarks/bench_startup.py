"""How fast the ``starcal`` command starts: ``--help`` of each command and an argument error.

Each figure is the median wall time of ``RUNS`` fresh processes (``python -m starcal ...``), so
it includes the interpreter's own start, printed beside for reference (issue 20, item 1: every
one under 0.3 s).  Usage: ``python benchmarks/bench_startup.py [RUNS]``.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time

from starcal.cli import COMMAND_MODULES

RUNS = 7


def median_s(argv: list[str], runs: int) -> float:
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        subprocess.run(argv, capture_output=True)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(runs: int = RUNS) -> int:
    py = [sys.executable]
    bare = median_s([*py, "-c", "pass"], runs)
    print(f"python -c pass                       {bare * 1e3:7.0f} ms  (the interpreter alone)")
    rows = [("--help", ["--help"])]
    for name in COMMAND_MODULES:
        rows.append((f"{name} --help", [name, "--help"]))
        rows.append((f"{name} --no-such-option", [name, "--no-such-option"]))
    worst = 0.0
    for label, args in rows:
        t = median_s([*py, "-m", "starcal", *args], runs)
        worst = max(worst, t)
        print(f"starcal {label:<30} {t * 1e3:7.0f} ms")
    print(f"slowest: {worst * 1e3:.0f} ms (target 300 ms); median of {runs} processes each")
    return 0


if __name__ == "__main__":
    sys.exit(main(int(sys.argv[1]) if len(sys.argv) > 1 else RUNS))
