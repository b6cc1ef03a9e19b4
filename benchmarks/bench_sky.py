"""Night-sky calibration timings: start, joint fit, model selection, problem evaluations.

Medians of several runs on the real matches (shared/data/nightsky, 116 stars in 5 images) where
present, else on simulated matches of the same size; ratios within this one run.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import numpy as np

from starcal.io.matches_csv import read_matches_csv
from starcal.sky import fit_sky, initialise, model_free, select_model
from starcal.sky.init import sky_parameters
from starcal.sky.problem import SkyProblem
from starcal.sky.simulate import simulate_sky
from starcal.solvers import METHODS

MATCHES = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "nightsky" / "matches.csv"
RES = (1024, 768)


def _median(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    if MATCHES.is_file():
        m, what = read_matches_csv(MATCHES), f"real matches {MATCHES.name}"
    else:
        m, what = simulate_sky(5, 24, 0.15, seed=0).matches, "simulated matches (5 x 24)"
    print(f"data: {what}, {len(m)} stars in {m.n_images} images")
    st = initialise(m, RES)
    q1 = model_free(["q1"])
    full = model_free(["q1", "q2", "p1", "p2"])
    prob = SkyProblem(m, sky_parameters(RES, st.f, free=full), st.R0)
    x = prob.x0()
    X = np.tile(x, (30, 1))
    t_r = _median(lambda: prob.residuals(x), 200)
    t_j = _median(lambda: prob.residuals_and_jacobian(x), 200)
    t_b = _median(lambda: prob.residuals_batch(X), 50)
    print(f"residuals {t_r * 1e6:.0f} us; residuals+Jacobian {t_j * 1e6:.0f} us; "
          f"batch of 30 {t_b * 1e6:.0f} us ({t_b / (30 * t_r):.2f} x 30 single calls)")
    t_init = _median(lambda: initialise(m, RES), 5)
    t_q1 = _median(lambda: fit_sky(m, RES, q1, start=st), 10)
    t_full = _median(lambda: fit_sky(m, RES, full, start=st), 10)
    t_sel = _median(lambda: select_model(m, RES, start=st), 3)
    print(f"start (pair f, Kabsch, per-image LM) {t_init * 1e3:.1f} ms")
    print(f"joint LM fit: q1 model {t_q1 * 1e3:.1f} ms, full model {t_full * 1e3:.1f} ms")
    print(f"model selection (6 models, each fit + 5 leave-one-image-out fits) {t_sel:.2f} s")
    if "woa-lm" in METHODS:
        t_h = _median(lambda: fit_sky(m, RES, q1, start=st, method="woa-lm", seed=1), 3)
        print(f"joint fit by woa-lm (q1 model) {t_h * 1e3:.0f} ms = {t_h / t_q1:.0f} x LM")


if __name__ == "__main__":
    main()
