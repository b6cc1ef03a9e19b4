"""Run every benchmark: each ``benchmarks/bench_*.py`` in its own process, in name order.

Benchmarks print figures (medians of several runs, ratios within one run); they are never
unit tests.  Usage: ``python benchmarks/run.py [NAME ...]`` (names without ``bench_`` and ``.py``).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path


def main(argv: list[str]) -> int:
    here = Path(__file__).resolve().parent
    scripts = sorted(here.glob("bench_*.py"))
    if argv:
        scripts = [s for s in scripts if s.stem.removeprefix("bench_") in argv]
    status = 0
    for s in scripts:
        print(f"== {s.stem} ==", flush=True)
        status |= subprocess.call([sys.executable, str(s)])
        print(flush=True)
    return status


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
