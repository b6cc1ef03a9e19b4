"""The night sky's input and output at scale (issue 20, item 2): the matches CSV reader, the
calibration JSON writer, and ``calibrate-sky`` end to end.

Rows:

- ``reader``: :func:`starcal.io.matches_csv.parse_matches_csv` on the text of 10,000 images x
  20 stars (200,000 rows; the file read once, untimed); median of :data:`REPEAT` in this
  process.
- ``json``: :meth:`starcal.calibration.Calibration.to_json` of the calibration of those
  10,000 images (``--model q1 --seed 1``, Cauchy loss; fitted once, untimed).
- ``command``: ``python -m starcal calibrate-sky FILE --model q1 --seed 1 -o OUT.json`` at 2,000
  and 10,000 images, each run a fresh process (the wall time around the child), median of
  :data:`REPEAT_COMMAND`.

Only public functions that every tree since issue 10 has are timed, so the same script times an
older tree for the "before" figures (``PYTHONPATH=OLD/src python benchmarks/bench_sky_io.py``);
that the new reader and writer give the old ones' output, to the bit and to the character, is
the tests' job (``tests/unit/test_matches_csv_columnar.py``,
``tests/unit/test_calibration_json_encode.py``).

Compiled kernels are loaded by an untimed run first.  Timings on a shared machine: compare
within one run; the load average is printed.

Usage: ``python benchmarks/bench_sky_io.py [--command-only] [K ...]`` (default 2000 10000;
``--command-only``: the command rows alone).
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPEAT = 5
REPEAT_COMMAND = 3
SIZES = (2000, 10000)
STARS = 20
IO_IMAGES = 10000


def _median_time(f, n: int = REPEAT) -> tuple[float, list[float]]:
    runs = []
    for _ in range(n):
        t0 = time.perf_counter()
        f()
        runs.append(time.perf_counter() - t0)
    return statistics.median(runs), sorted(round(r, 3) for r in runs)


def _simulate(path: Path, images: int) -> None:
    subprocess.run([sys.executable, "-m", "starcal", "simulate-sky", "--images", str(images),
                    "--stars", str(STARS), "--seed", "1", "-o", str(path)], check=True,
                   capture_output=True)


def _in_process(tmp: Path) -> None:
    from starcal.io.matches_csv import parse_matches_csv
    from starcal.io.table import read_text_file
    from starcal.workflows.sky import calibrate_sky

    csv = tmp / f"sky{IO_IMAGES}.csv"
    _simulate(csv, IO_IMAGES)
    text = read_text_file(csv)
    m = parse_matches_csv(text, str(csv))
    t, runs = _median_time(lambda: parse_matches_csv(text, str(csv)))
    print(f"reader, {len(m)} rows: {t:.3f} s (runs {runs})", flush=True)
    cal = calibrate_sky(m, (1024, 768), terms="q1", seed=1, loss="cauchy").calibration
    t, runs = _median_time(cal.to_json)
    print(f"json, {IO_IMAGES} images ({len(cal.to_json()) / 1e6:.1f} MB): {t:.3f} s "
          f"(runs {runs}); load {os.getloadavg()[0]:.1f}", flush=True)


def _command(tmp: Path, sizes: list[int]) -> None:
    starcal = [sys.executable, "-m", "starcal"]
    warm = tmp / "warm.csv"
    subprocess.run(starcal + ["simulate-sky", "--images", "30", "--stars", "10", "--seed", "1",
                              "-o", str(warm)], check=True, capture_output=True)
    subprocess.run(starcal + ["calibrate-sky", str(warm), "--model", "q1", "-o",
                              str(tmp / "warm.json")], capture_output=True)
    for K in sizes:
        csv = tmp / f"cmd{K}.csv"
        _simulate(csv, K)

        def run():
            p = subprocess.run(starcal + ["calibrate-sky", str(csv), "--model", "q1", "--seed",
                                          "1", "-o", str(tmp / f"out{K}.json")],
                               capture_output=True)
            if p.returncode not in (0, 3):
                raise RuntimeError(p.stderr.decode())

        t, runs = _median_time(run, REPEAT_COMMAND)
        print(f"command, {K} images x {STARS} stars: {t:.2f} s (runs {runs}); load "
              f"{os.getloadavg()[0]:.1f}", flush=True)


def main(argv: list[str]) -> int:
    command_only = "--command-only" in argv
    sizes = [int(a) for a in argv if a != "--command-only"] or list(SIZES)
    with tempfile.TemporaryDirectory(prefix="starcal-bench-sky-io-") as tmp:
        if not command_only:
            _in_process(Path(tmp))
        _command(Path(tmp), sizes)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
