"""The night sky at scale: ``calibrate-sky --model q1`` on 200, 2,000, 10,000 and 100,000 images
x 20 stars, beside scipy's sparse least squares on the same data in the same run.

Every measurement is a fresh process: its wall time (the command's, measured by this parent
around the child) and its peak memory (the child's ``ru_maxrss`` from ``os.wait4``).  Medians of
:data:`REPEAT` runs.  The data come from ``starcal simulate-sky`` (q1 camera like the real
tetra3 one, σ 0.1 px, seed 11), written once per size; compiled kernels are loaded by a small
untimed run first, so no compilation is timed.

Rows:

- ``command``: ``starcal calibrate-sky FILE --model q1 -o OUT.json`` end to end: reading the CSV,
  checks, start, the robust (Cauchy) fit with its covariance and diagnosis, 10-fold
  cross-validation by images (leave-one-image-out at 200 images would be 200 fits), the JSON.
- ``fit``: the joint least-squares fit alone inside a worker, from the same start
  (``starcal.sky.initialise``): our LM (Schur-complement steps), and scipy's
  ``least_squares(method="trf", tr_solver="lsmr")`` with a finite-difference Jacobian over
  ``jac_sparsity`` (as the issue ran it) and with our analytic Jacobian as a CSR matrix; scipy's
  default tolerances stop short of the optimum (its cost excess over ours is printed), so the
  analytic variant runs again with ``lsmr``'s tolerances at 1e-12, which reaches our optimum:
  the like-for-like comparison.

Targets: issue 10, 10,000 images within 20 s and 2 GB; 2,000 images at least 10x faster than
scipy; time per image within 2x from 200 to 10,000 images.  Issue 20: 10,000 images end to end
within 3 s, 100,000 within 30 s and 2 GB.  At :data:`ONCE_FROM` images and above every row runs
once (a command of 100,000 images takes tens of seconds) and scipy's finite-difference variant
not at all (:data:`SCIPY_FD_MAX`: its Jacobian of 6 million columns' groups is the slow part, as
at 10,000 images).  Timings on a shared machine: compare ratios within one run; the load average
is printed.

Usage: ``python benchmarks/bench_sky_scale.py [--no-scipy] [K ...]`` (default 200 2000 10000
100000; ``--no-scipy``: the command and our fit alone).  ``PYTHONPATH=OLD/src`` times an older
tree with the same script (the "before" figures).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve()
REPEAT = 3
SIZES = (200, 2000, 10000, 100000)
STARS = 20
RES = (1024, 768)
#: scipy's finite-difference variant at this many images and above runs once (it takes long).
SCIPY_ONCE_ABOVE = 5000
#: From this many images every row runs once.
ONCE_FROM = 50000
#: scipy's finite-difference variant runs up to this many images.
SCIPY_FD_MAX = 10000


def _spawn(args: list[str]) -> dict:
    """Run ``args`` in a fresh process: its wall time, its own peak memory (MB, ``ru_maxrss``
    from ``os.wait4``) and its last stdout line (JSON, where it prints one)."""
    t0 = time.perf_counter()
    p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    out = p.stdout.read()
    _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    p.returncode = os.waitstatus_to_exitcode(status)
    if p.returncode not in (0, 3):
        raise RuntimeError(f"{' '.join(args)}: exit {p.returncode}")
    last = out.strip().splitlines()[-1] if out.strip() else ""
    d = json.loads(last) if last.startswith("{") else {}
    d.update(wall_s=wall, peak_mb=ru.ru_maxrss / 1024, code=p.returncode)
    return d


def _median(runs: list[dict], key: str) -> dict:
    runs = sorted(runs, key=lambda d: d[key])
    d = dict(runs[len(runs) // 2])
    d["all"] = [round(r[key], 3) for r in runs]
    return d


def worker(mode: str, path: str) -> None:
    """One fit in this process; prints one JSON line."""
    import numpy as np

    from starcal.io.matches_csv import read_matches_csv
    from starcal.sky.fit import model_free
    from starcal.sky.init import initialise, sky_parameters
    from starcal.sky.problem import SkyProblem
    from starcal.sky.simulate import simulate_sky
    from starcal.solvers import lm

    free = model_free(["q1"])
    # Compiled kernels loaded (and the code paths run) on a tiny problem first, untimed.
    small = simulate_sky(3, 10, 0.1, seed=0).matches
    s0 = initialise(small, RES)
    p0 = SkyProblem(small, sky_parameters(RES, s0.f, free=free), s0.R0)
    lm.solve(p0, p0.x0())
    m = read_matches_csv(path)
    st = initialise(m, RES)
    prob = SkyProblem(m, sky_parameters(RES, st.f, free=free), st.R0)
    x0 = prob.x0()
    out = {"mode": mode, "K": m.n_images}
    t0 = time.perf_counter()
    if mode == "lm":
        res = lm.solve(prob, x0)
        out.update(t_fit=time.perf_counter() - t0, cost=res.cost, nit=res.nit,
                   status=res.status)
    else:
        import scipy.sparse as sp
        from scipy.optimize import least_squares

        n, p = prob.n_points, prob.n_calibration
        img2 = np.concatenate([m.image, m.image])
        cols = np.empty((2 * n, p + 3), dtype=np.int64)
        cols[:, :p] = np.arange(p)
        cols[:, p:] = p + 3 * img2[:, None] + np.arange(3)
        indptr = np.arange(0, 2 * n * (p + 3) + 1, p + 3)

        def csr(data):
            return sp.csr_matrix((data.ravel(), cols.ravel(), indptr), shape=(2 * n, prob.n_free))

        kw = dict(method="trf", tr_solver="lsmr", x_scale="jac")
        if mode == "scipy-tight":
            kw["tr_options"] = {"atol": 1e-12, "btol": 1e-12}
        if mode == "scipy-fd":
            kw.update(jac="2-point", jac_sparsity=csr(np.ones((2 * n, p + 3))))
        else:  # our analytic Jacobian, assembled as CSR
            def jac(x):
                _, Js, Jb = prob.residuals_and_blocks(x)
                return csr(np.concatenate([Js, Jb], axis=1))

            kw.update(jac=jac)
        res = least_squares(prob.residuals, x0, **kw)
        out.update(t_fit=time.perf_counter() - t0, cost=float(res.cost), nfev=int(res.nfev),
                   status=int(res.status))
    print(json.dumps(out))


def main(argv: list[str]) -> int:
    if argv[:1] == ["--worker"]:
        worker(argv[1], argv[2])
        return 0
    scipy_rows = "--no-scipy" not in argv
    sizes = [int(a) for a in argv if a != "--no-scipy"] or list(SIZES)
    starcal = str(Path(sys.executable).with_name("starcal"))
    py = sys.executable
    print(f"calibrate-sky --model q1 at scale; {STARS} stars per image, sigma 0.1 px; medians of "
          f"{REPEAT} fresh processes (one from {ONCE_FROM} images); peak memory = the child's "
          "ru_maxrss")
    rows = []
    none = {"t_fit": math.nan, "cost": math.nan, "all": []}
    with tempfile.TemporaryDirectory(prefix="starcal-bench-sky-") as tmp:
        warm = Path(tmp) / "warm.csv"
        subprocess.run([starcal, "simulate-sky", "--images", "30", "--stars", "10", "--seed",
                        "1", "-o", str(warm)], check=True, capture_output=True)
        _spawn([starcal, "calibrate-sky", str(warm), "--model", "q1", "-o",
                str(Path(tmp) / "warm.json")])
        for K in sizes:
            csv = Path(tmp) / f"sky{K}.csv"
            subprocess.run([starcal, "simulate-sky", "--images", str(K), "--stars", str(STARS),
                            "--noise", "0.1", "--q2", "0", "--p1", "0", "--p2", "0", "--seed",
                            "11", "-o", str(csv)], check=True, capture_output=True)
            n = 1 if K >= ONCE_FROM else REPEAT
            cmd = _median([_spawn([starcal, "calibrate-sky", str(csv), "--model", "q1", "-o",
                                   str(Path(tmp) / f"out{K}.json")]) for _ in range(n)],
                          "wall_s")
            ours = _median([_spawn([py, str(HERE), "--worker", "lm", str(csv)])
                            for _ in range(n)], "t_fit")
            fd = an = ti = none
            if scipy_rows:
                if K <= SCIPY_FD_MAX:
                    n_fd = 1 if K >= SCIPY_ONCE_ABOVE else REPEAT
                    fd = _median([_spawn([py, str(HERE), "--worker", "scipy-fd", str(csv)])
                                  for _ in range(n_fd)], "t_fit")
                an = _median([_spawn([py, str(HERE), "--worker", "scipy-jac", str(csv)])
                              for _ in range(n)], "t_fit")
                ti = _median([_spawn([py, str(HERE), "--worker", "scipy-tight", str(csv)])
                              for _ in range(n)], "t_fit")
            r = dict(K=K, cmd=cmd, ours=ours, fd=fd, an=an, ti=ti, load=os.getloadavg()[0])
            rows.append(r)
            print(f"K={K}: command {cmd['wall_s']:.2f} s (runs {cmd['all']}), peak "
                  f"{cmd['peak_mb']:.0f} MB; our LM fit {ours['t_fit']:.3f} s ({ours['nit']} "
                  f"iterations, peak {ours['peak_mb']:.0f} MB), scipy FD+jac_sparsity "
                  f"{fd['t_fit']:.2f} s (runs {fd['all']}), scipy analytic {an['t_fit']:.2f} s, "
                  f"converged {ti['t_fit']:.2f} s; load {r['load']:.1f}", flush=True)
    print()
    print("| images | stars | command wall s | ms per image | peak MB | our LM fit s | "
          "scipy FD+jac_sparsity s | ratio | cost excess | scipy analytic jac s | ratio | "
          "cost excess | scipy converged s | ratio | cost excess | load |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")

    def cell(d, o, fmt):
        # time, ratio to our fit, cost excess over ours ("-" where not run)
        if not math.isfinite(d["t_fit"]):
            return "- | - | -"
        return (f"{d['t_fit']:{fmt}} | {d['t_fit'] / o['t_fit']:.0f}x | "
                f"{(d['cost'] - o['cost']) / o['cost']:.1e}")

    for r in rows:
        c, o = r["cmd"], r["ours"]
        print(f"| {r['K']} | {r['K'] * STARS} | {c['wall_s']:.2f} | "
              f"{1e3 * c['wall_s'] / r['K']:.2f} | {c['peak_mb']:.0f} | {o['t_fit']:.3f} | "
              f"{cell(r['fd'], o, '.2f')} | {cell(r['an'], o, '.2f')} | "
              f"{cell(r['ti'], o, '.2f')} | {r['load']:.1f} |")
    by = {r["K"]: r for r in rows}
    if 200 in by and 10000 in by:
        a, b = by[200], by[10000]
        cmd_ratio = (b["cmd"]["wall_s"] / 10000) / (a["cmd"]["wall_s"] / 200)
        fit_ratio = (b["ours"]["t_fit"] / 10000) / (a["ours"]["t_fit"] / 200)
        print(f"time per image, 10,000 / 200 images: command {cmd_ratio:.2f}, fit alone "
              f"{fit_ratio:.2f} (target: within 2)")
    for K, target in ((10000, "3 s"), (100000, "30 s, 2 GB")):
        if K in by:
            b = by[K]
            print(f"{K:,} images: {b['cmd']['wall_s']:.1f} s, {b['cmd']['peak_mb']:.0f} MB, "
                  f"{b['cmd']['wall_s'] / b['ours']['t_fit']:.0f}x the fit alone "
                  f"(target: {target})")
    if 2000 in by and scipy_rows:
        b = by[2000]
        t = b["ours"]["t_fit"]
        print(f"2,000 images: our fit {b['fd']['t_fit'] / t:.0f}x faster than scipy "
              f"FD+jac_sparsity, {b['an']['t_fit'] / t:.0f}x than scipy with the analytic "
              f"Jacobian (both stop short), {b['ti']['t_fit'] / t:.0f}x than scipy converged to "
              "the same optimum (target: 10x)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
