"""Night-sky calibration from images: the eight tetra3 images end to end, and what it found.

1. Wall time of ``starcal calibrate-sky --images DIR --fov-deg 11.4 -o ... --report ...
   --write-matches ...`` as a fresh process with an empty cache (solving included; median of 3),
   and with the cache of an earlier run (median of 3).
2. Per centroid method (and per number of more-star passes): the stars written and the
   leave-one-image-out RMS of the written matches (each image predicted by q1 intrinsics fitted
   to the other images, only its attitude fitted): on all eight images, on the five that
   cedar-solve matched (shared/data/nightsky/matches.csv; a 5-image LOIO, as cedar's own
   figure), least squares unweighted and the command's default (Cauchy, 1/σ weights).

Needs solve-field (``sudo apt-get install --no-install-recommends astrometry.net
astrometry-data-tycho2-10-19-littleendian``); prints why and stops without it.
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "nightsky"
IMAGES = DATA / "images"
CEDAR = DATA / "matches.csv"
RES = (1024, 768)


def loio(m, loss: str = "linear", weighted: bool = False) -> float:
    """Leave-one-image-out RMS (px) of matches ``m`` with the q1 model."""
    from starcal.sky import initialise, leave_one_image_out, model_free

    start = initialise(m, RES, 11.4, seed=0)
    w = None if weighted else np.ones(len(m))
    cv = leave_one_image_out(m, RES, model_free(["q1"]), start, loss=loss, weights=w, seed=0)
    return cv.rms_px


def evaluate(path: Path, cedar_names: set[str]) -> dict[str, float]:
    from starcal.io.matches_csv import read_matches_csv

    m = read_matches_csv(path)
    five = m.images([k for k, n in enumerate(m.names) if n in cedar_names])
    return {"stars": len(m), "stars5": len(five), "all8": loio(m),
            "cedar5": loio(five), "all8_default": loio(m, "cauchy", weighted=m.sigma is not None),
            "cedar5_default": loio(five, "cauchy", weighted=m.sigma is not None)}


def run_cli(args: list[str]) -> tuple[int, str]:
    from starcal.cli import main

    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        code = main(args)
    return code, out.getvalue()


def main() -> int:
    if shutil.which("solve-field") is None:
        print("solve-field not installed: skipped (sudo apt-get install "
              "--no-install-recommends astrometry.net astrometry-data-tycho2-10-19-littleendian)")
        return 0
    if not IMAGES.is_dir():
        print(f"{IMAGES} not found: skipped")
        return 0
    with open("/proc/loadavg") as f:
        print("load average:", " ".join(f.read().split()[:3]))
    tmp = Path(tempfile.mkdtemp(prefix="bench-images-"))
    try:
        starcal = [sys.executable, "-m", "starcal"]
        cold, warm = [], []
        for i in range(3):
            cache, out = tmp / f"cache{i}", tmp / f"out{i}"
            out.mkdir()
            cmd = starcal + ["calibrate-sky", "--images", str(IMAGES), "--fov-deg", "11.4",
                             "--cache", str(cache), "-o", str(out / "calib.json"),
                             "--report", str(out / "sky.html"),
                             "--write-matches", str(out / "matches.csv"), "--seed", "0"]
            for times in (cold, warm):
                t0 = time.perf_counter()
                r = subprocess.run(cmd, capture_output=True, text=True)
                times.append(time.perf_counter() - t0)
                if r.returncode != 0:
                    print(r.stdout[-2000:], r.stderr[-2000:])
                    return 1
        print(f"end to end, 8 images, fresh process, empty cache (solving included): median "
              f"{statistics.median(cold):.1f} s (runs {', '.join(f'{t:.1f}' for t in cold)})")
        print(f"the same with the cache of the run before (no solving): median "
              f"{statistics.median(warm):.1f} s; ratio {statistics.median(warm) / statistics.median(cold):.2f}")

        from starcal.io.matches_csv import read_matches_csv

        cedar = read_matches_csv(CEDAR)
        names = set(cedar.names)
        print(f"\ncedar-solve's own matches ({len(cedar)} stars, {cedar.n_images} images): "
              f"LOIO {loio(cedar):.4f} px (least squares, q1)")
        print("\nwritten matches per centroid method (LOIO px, q1 model; LS: least squares "
              "unweighted; default: Cauchy with 1/σ weights where σ is given)")
        head = (f"{'centroids':<10} {'passes':>6} {'stars':>5} {'5 img':>5} {'all8 LS':>8} "
                f"{'cedar5 LS':>9} {'all8 def':>8} {'cedar5 def':>10} {'wall s':>6}")
        print(head)
        print("-" * len(head))
        cache = tmp / "cache0"
        for method, passes in (("gaussian", 1), ("gaussian", 0), ("gaussian", 2),
                               ("sep", 1), ("solver", 1), ("solver", 0), ("auto", 1)):
            path = tmp / f"m-{method}-{passes}.csv"
            t0 = time.perf_counter()
            code, text = run_cli(["calibrate-sky", "--images", str(IMAGES), "--fov-deg", "11.4",
                                  "--cache", str(cache), "--centroids", method,
                                  "--more-stars", str(passes), "--write-matches", str(path),
                                  "--seed", "0"])
            wall = time.perf_counter() - t0
            chosen = next((ln.split()[1] for ln in text.splitlines()
                           if ln.startswith("centroids: ") and "auto" not in ln), "?")
            e = evaluate(path, names)
            label = method if method != "auto" else f"auto:{chosen}"
            print(f"{label:<10} {passes:>6} {e['stars']:>5} {e['stars5']:>5} {e['all8']:8.4f} "
                  f"{e['cedar5']:9.4f} {e['all8_default']:8.4f} {e['cedar5_default']:10.4f} "
                  f"{wall:6.1f}", flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONHASHSEED", "0")
    sys.exit(main())
