"""``starcal calibrate-sky --dask ADDRESS``: the joint sky fit of Parquet matches on a Dask
cluster (:mod:`starcal.workflows.fleet`): what it takes, what it prints, the JSON it writes."""

from __future__ import annotations

import math

from ..errors import InputError

#: What the distributed fit does and does not do, printed and written into the JSON.
SCOPE = ("distributed: the start (per-image pinhole fits), every LM step's per-image "
         "reduction and back-substitution, the covariance (R factors of the projected "
         "Jacobian); gathered: the reduced p x p system, gradient and cost per partition, one "
         "focal length and hash per image at the start.  Not done with --dask: robust loss, "
         "model selection and cross-validation, the diagnosis, apparent places and "
         "refraction, the per-image table (the attitudes stay on the workers)")


def check_fleet_options(args) -> None:
    """Refuse, before any work, what ``--dask`` does not do (one line naming the option)."""
    from ..io.matches_parquet import is_parquet

    refused = (("--images", args.images), ("--refraction", args.refraction),
               ("--site", getattr(args, "site", None)), ("--plot", args.plot),
               ("--report", args.report), ("--write-matches", args.write_matches),
               ("--thermal", args.thermal), ("--temperatures", args.temperatures),
               ("--choose", args.choose), ("--loss-scale", args.loss_scale),
               ("--correction", args.correction is not None
                and args.correction.kind != "none"))
    for opt, given in refused:
        if given:
            raise InputError(f"{opt} does not go with --dask yet (the distributed fit is the "
                             "least-squares joint fit of one model)")
    if args.loss != "linear":
        raise InputError(f"--dask fits least squares only: add --loss linear (the {args.loss} "
                         "loss's scale is a median of every residual and its outlier flags a "
                         "global threshold, not distributed yet)")
    if args.model == "auto":
        raise InputError("--dask fits one model: name its terms with --model (e.g. --model "
                         "full); the choice by held-out error is not distributed")
    if args.camera_model != "brown":
        raise InputError(f"--camera-model {args.camera_model} does not go with --dask (its "
                         "start is Brown's pinhole)")
    if args.method != "lm":
        raise InputError(f"--method {args.method} does not go with --dask (it runs LM)")
    if not args.data:
        raise InputError("--dask needs Parquet matches (files or folders the workers see)")
    for d in args.data:
        if not is_parquet(d):
            raise InputError(f"{d}: --dask reads Parquet matches (.parquet files or folders "
                             "of them); convert a CSV with starcal.io.matches_parquet or "
                             "simulate-sky -o X.parquet")


def run_fleet(args, out) -> int:
    """Fit, print the parameters and what was distributed, write ``-o``; the exit code."""
    from ..calibration import Calibration
    from ..core.checks import resolve_seed
    from ..model.cameras import CAMERA_MODELS
    from ..model.sensor import Sensor, parse_resolution
    from ..sky.fit import model_free
    from ..workflows.fleet import fit_fleet
    from ._common import check_outputs, is_stdout, warn, write_output

    check_fleet_options(args)
    check_outputs({f"MATCHES ({d})": d for d in args.data}, {"-o": args.output},
                  stdout=("-o",))
    model = CAMERA_MODELS[args.camera_model]
    free = model_free(model.candidates[args.model], camera_model=model.name)
    resolution = parse_resolution(args.resolution) if args.resolution else None
    seed = resolve_seed(args.seed)
    fit = fit_fleet(args.data, free, resolution=resolution, address=args.dask,
                    fov_deg=args.fov_deg, seed=seed,
                    progress=lambda s: print(f"  {s}", flush=True))
    try:
        fit.client.close()
    except Exception:  # the answer is in hand; a cluster closing badly changes nothing
        pass
    print(f"{'parameter':<10}{'value':>18}{'stderr':>14}")
    for n in fit.free_names:
        print(f"{n:<10}{fit.parameters[n]:>18.10g}{fit.stderr[n]:>14.4g}")
    print(f"{fit.message} after {fit.nit} iterations; {fit.n_images} images, {fit.n_stars} "
          f"stars in {fit.n_partitions} partitions; RMS {fit.rms_px:.4f} px; start "
          f"{fit.timings['start_s']:.1f} s, solve {fit.timings['solve_s']:.1f} s, covariance "
          f"{fit.timings['covariance_s']:.1f} s")
    print(SCOPE)
    for w in fit.warnings:
        warn(w)
    for n in fit.notes:
        warn(n)
    if args.output:
        sigma = math.sqrt(fit.s2)
        scale_key = "residual_scale" if fit.weighted else "sigma_px"
        cal = Calibration(
            Sensor((1.0, 1.0), tuple(fit.resolution), float(fit.parameters["f"])),
            {n: float(fit.parameters[n]) for n in fit.parameters.names},
            {n: fit.stderr[n] for n in fit.free_names},
            {"method": "lm", "kind": "sky", "rms_px": fit.rms_px, "n_points": fit.n_stars,
             "converged": fit.success, "solver_converged": fit.success,
             "status": fit.status, "message": fit.message, "n_free": len(fit.free_names)
             + 3 * fit.n_images, "seed": seed, "weights": "sigma" if fit.weighted else None,
             scale_key: sigma, "iterations": fit.nit, "function_evaluations": fit.nfev,
             "jacobian_evaluations": fit.njev, "loss": "linear", "n_images": fit.n_images},
            {"units": dict(model.units),
             "covariance": {"names": list(fit.free_names),
                            "matrix": [[float(v) for v in row] for row in fit.covariance]},
             "distributed": {"engine": "dask", "partitions": fit.n_partitions,
                             "f_start_px": fit.f_start, "scope": SCOPE,
                             "timings_s": dict(fit.timings)}},
            camera_model=model.name)
        write_output(args.output, cal.to_json(), out)
        if not is_stdout(args.output):
            print(f"wrote {args.output}")
    return 0 if fit.success else 3


__all__ = ["SCOPE", "check_fleet_options", "run_fleet"]
