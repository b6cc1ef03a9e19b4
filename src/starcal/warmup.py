"""Compile starcal's kernels once, ahead of the first calibration (``python -m
starcal.warmup``; ``make`` runs it after installing).

numba compiles each kernel at its first call and caches the machine code beside the package
(``cache=True``); without this the first calibration after an install spends about 9 s
compiling.  One small lab calibration and one small night-sky calibration per registered
camera model call every kernel those paths use.  What remains on first use: a kernel that
takes a compiled function as an argument is compiled again in each new process (numba does
not cache those: about 0.5 s).
"""

from __future__ import annotations

import time


def warm_up() -> float:
    """Run the small calibrations (every camera model, lab and sky); return the seconds."""
    from .lab.fit import calibrate
    from .lab.simulate import simulate
    from .model.cameras import CAMERA_MODELS
    from .sky.fit import fit_sky, model_free
    from .sky.simulate import simulate_sky

    t0 = time.perf_counter()
    for name in CAMERA_MODELS:
        lab = simulate("paper", n_points=30, noise_px=0.04, seed=0, camera_model=name)
        calibrate(lab.data, "lm", sensor=lab.sensor, seed=0, camera_model=name)
        if name == "brown":  # the command's default method and WOA alone: their compiled
            # loops (over the lab model's kernel) and the diagnosis's neighbours
            for method in ("woa-lm", "woa"):
                calibrate(lab.data, method, sensor=lab.sensor, seed=0, camera_model=name)
        sky = simulate_sky(3, 15, 0.1, seed=0, camera_model=name,
                           fov_deg=None if name != "kannala-brandt" else 40.0)
        fit_sky(sky.matches, (1024, 768), model_free(camera_model=name), seed=0,
                camera_model=name)
    return time.perf_counter() - t0


def main() -> int:
    print(f"starcal: kernels compiled and cached in {warm_up():.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
