"""``starcal calibrate-sky``: calibrate from night-sky star matches and write the calibration JSON."""

from __future__ import annotations

import math

import numpy as np

from ..calibration import Calibration
from ..errors import InputError
from ..model.sensor import parse_resolution
from ..sky.data import read_matches_csv
from ..sky.fit import (ARCSEC_PER_RAD, SkyFit, check_sky_data, fit_sky, leave_one_image_out,
                       model_free)
from ..sky.init import initialise
from ..sky.select import CANDIDATES, select_model
from ..solvers import SOLVERS
from ._common import (HelpFormatter, check_outputs, data_to_stdout, is_stdout, nonneg_int,
                      positive_float, warn, write_output)

#: Units of the intrinsics in pixel units (Dx = Dy = 1), written into the JSON.
UNITS_PX = {"f": "px", "u0": "px", "v0": "px", "q1": "px^-2", "q2": "px^-4", "p1": "px^-1",
            "p2": "px^-1"}


def add_parser(sub) -> None:
    p = sub.add_parser("calibrate-sky", help="calibrate from night-sky star matches",
                       description="Calibrate a star sensor's intrinsics from stars matched in "
                       "night-sky images by a plate solver (CSV: image,x_px,y_px,ra_deg,dec_deg"
                       "[,mag]).  Shared intrinsics in pixel units (f in px), one attitude per "
                       "image.  By default every candidate distortion model is fitted and the "
                       "one with the least leave-one-image-out error is kept.  Exit code 2 for "
                       "bad input, 3 when the calibration did not converge (the JSON is still "
                       "written, marked \"converged\": false).",
                       formatter_class=HelpFormatter)
    p.add_argument("data", metavar="MATCHES.csv", help="plate-solver matches")
    p.add_argument("--resolution", default=None, metavar="WxH",
                   help="image size in px (required unless the file has width_px,height_px)")
    p.add_argument("--fov-deg", type=positive_float("--fov-deg"), default=None, metavar="DEG",
                   help="rough horizontal field of view (default: estimated from star pairs)")
    p.add_argument("--model", default="auto", choices=["auto", *CANDIDATES],
                   help="distortion model; auto chooses by leave-one-image-out error")
    p.add_argument("--method", choices=sorted(SOLVERS), default="lm",
                   help="solver of the joint fit")
    p.add_argument("--seed", type=nonneg_int("--seed"), default=None,
                   help="seed for randomised methods (default: one drawn and written in the "
                   "JSON)")
    p.add_argument("-o", "--output", metavar="JSON", help="calibration JSON to write (- for "
                   "standard output; the tables then go to standard error)")
    p.set_defaults(run=run)


def run(args) -> int:
    with data_to_stdout(is_stdout(args.output)) as out:
        return _run(args, out)


def _run(args, out) -> int:
    check_outputs({"MATCHES.csv": args.data}, {"-o": args.output}, stdout=("-o",))
    matches = read_matches_csv(args.data)
    if args.resolution:
        resolution = parse_resolution(args.resolution)
    elif matches.resolution_px is not None:
        resolution = matches.resolution_px
    else:
        raise InputError(f"{args.data}: the file gives no image size; pass --resolution WxH")
    n_intr = max(len(model_free(d)) for d in CANDIDATES.values()) if args.model == "auto" \
        else len(model_free(CANDIDATES[args.model]))
    check_sky_data(matches, resolution, n_intr)
    # Draw the seed here rather than leave it to numpy, so that the JSON can say which.
    seed = (args.seed if args.seed is not None
            else int(np.random.SeedSequence().generate_state(1)[0]))
    start = initialise(matches, resolution, args.fov_deg, seed=seed)
    selection = None
    if args.model == "auto":
        selection = select_model(matches, resolution, start=start, method=args.method,
                                 seed=seed)
        fit = selection.best.fit
        cv = selection.best.cv
        print("model selection (LOIO: leave-one-image-out RMS; dBIC: BIC minus the least):")
        print(selection.table())
        print(f"chosen: {selection.chosen} (least LOIO RMS); BIC prefers {selection.by_bic}")
        print()
    else:
        free = model_free(CANDIDATES[args.model])
        fit = fit_sky(matches, resolution, free, method=args.method, seed=seed, start=start)
        cv = (leave_one_image_out(matches, resolution, free, start, method=args.method)
              if matches.n_images >= 2 else None)
    print(_table(fit))
    print()
    print(fit.summary())
    print(f"RMS {fit.rms_px:.4f} px = {fit.rms_arcsec:.2f} arcsec; implied centroid noise "
          f"{fit.sigma_px:.4f} px")
    if cv is not None:
        print(f"leave-one-image-out RMS {cv.rms_px:.4f} px ~ "
              f"{cv.rms_px / fit.params['f'] * ARCSEC_PER_RAD:.2f} arcsec")
    print()
    print(_images(fit, cv))
    for w in fit.warnings:
        warn(w)
    if args.output:
        write_output(args.output, _calibration(fit, cv, selection, seed).to_json(), out)
        if not is_stdout(args.output):
            print(f"wrote {args.output}")
    not_converged = not fit.success or (cv is not None and not cv.converged)
    if not_converged:
        warn(f"the calibration DID NOT CONVERGE: {fit.message}")
        return 3
    return 0


def _table(fit: SkyFit) -> str:
    head = f"{'parameter':<10} {'value':>16} {'± stderr':>12}  unit"
    lines = [head, "-" * len(head)]
    for n, v in fit.params.items():
        se = fit.stderr.get(n)
        se_txt = f"{se:12.3g}" if se is not None else f"{'(fixed)':>12}"
        lines.append(f"{n:<10} {v:16.9g} {se_txt}  {UNITS_PX[n]}")
    return "\n".join(lines)


def _images(fit: SkyFit, cv) -> str:
    ra, dec = fit.boresights()
    counts = fit.matches.stars_per_image()
    head = (f"{'image':<40} {'stars':>5} {'RMS px':>8} {'arcsec':>7} {'LOIO px':>8} "
            f"{'RA deg':>9} {'Dec deg':>8}")
    lines = [head, "-" * len(head)]
    for k, name in enumerate(fit.matches.names):
        lo = f"{cv.image_rms_px[k]:8.4f}" if cv is not None else f"{'-':>8}"
        lines.append(f"{name[:40]:<40} {counts[k]:5d} {fit.image_rms_px[k]:8.4f} "
                     f"{fit.image_rms_arcsec[k]:7.2f} {lo} {math.degrees(ra[k]):9.4f} "
                     f"{math.degrees(dec[k]):8.4f}")
    return "\n".join(lines)


def _calibration(fit: SkyFit, cv, selection, seed: int | None = None) -> Calibration:
    ra, dec = fit.boresights()
    attitudes = []
    for k, name in enumerate(fit.matches.names):
        attitudes.append({
            "image": name, "n_stars": int(fit.matches.stars_per_image()[k]),
            "R_sky_to_sensor": fit.attitudes[k].tolist(),
            "boresight_ra_deg": math.degrees(ra[k]), "boresight_dec_deg": math.degrees(dec[k]),
            "stderr_arcsec": fit.attitude_stderr_arcsec[k].tolist(),
            "rms_px": float(fit.image_rms_px[k]), "rms_arcsec": float(fit.image_rms_arcsec[k]),
            "loio_rms_px": float(cv.image_rms_px[k]) if cv is not None else None})
    fit_info = {"method": fit.method, "model": list(fit.free), "rms_px": fit.rms_px,
                "rms_arcsec": fit.rms_arcsec, "n_points": fit.n_points,
                "n_images": len(fit.attitudes), "converged": bool(fit.success),
                "status": fit.status, "message": fit.message, "n_free": fit.n_free,
                "sigma_px": fit.sigma_px, "bic": fit.bic, "iterations": fit.nit,
                "loio_rms_px": cv.rms_px if cv is not None else None,
                "loio_converged": bool(cv.converged) if cv is not None else None,
                "seed": seed}
    extra = {"units": dict(UNITS_PX, note="pixel units: the pixel size is unknown, so "
                           "pixel_size_mm is [1, 1] and f is in px"),
             "attitudes": attitudes,
             "attitude_convention": "V_sensor = R_sky_to_sensor @ s_J2000; sensor x along "
                                    "columns, y along rows, z the optical axis"}
    if selection is not None:
        extra["model_selection"] = {
            "chosen": selection.chosen, "by_bic": selection.by_bic, "rule": "least LOIO RMS",
            "candidates": [{"name": c.name, "free": list(c.fit.free), "n_free": c.fit.n_free,
                            "rms_px": c.fit.rms_px, "loio_rms_px": c.loio_rms_px,
                            "bic": c.fit.bic, "converged": bool(c.fit.success)}
                           for c in selection.candidates]}
    stderr = {n: float(v) for n, v in fit.stderr.items()}
    return Calibration(fit.sensor, dict(fit.params), stderr, fit_info, extra)


__all__ = ["add_parser", "run"]
