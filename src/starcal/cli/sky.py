"""``starcal calibrate-sky``: calibrate from night-sky star matches or images.

Calibrate a star sensor's intrinsics from stars matched in night-sky images by a plate solver: a
matches CSV (image,x_px,y_px,ra_deg,dec_deg[,mag][,sigma_px][,width_px,height_px][,time_utc]),
astrometry.net correspondence files (.corr, one per image, or a folder of them), or the images
themselves (--images: solved with astrometry.net's solve-field, each star re-measured in the
image, more catalogue stars found through the fitted model).  Shared intrinsics in pixel units (f in px), one attitude per
image.  By default every candidate distortion model is fitted and the one with the least
held-out error is kept (leave-one-image-out up to 20 images, 10-fold by images above), with a
robust (Cauchy) loss because plate solvers mismatch stars.  With a time_utc column (ISO 8601
UTC), or the images' own times (FITS DATE-OBS, EXIF DateTimeOriginal; --utc-offset for a camera
clock on local time), and --site, the stars' apparent places (precession-nutation,
aberration, refraction from the weather) come from astropy and each attitude maps the
observed local frame to the sensor;
--refraction fit fits the refraction and the zenith instead, for data without times or site.
Exit code 2 for bad input, 3 when the calibration did not converge or is not believable
(systematic residuals: units, a mirrored image; parameters on their bounds: the JSON is still
written, marked "converged": false).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

from ..errors import InputError
# The parser's names without the science stack; run() imports the library (issue 20.1).
from ._names import CAMERA_MODELS, CANDIDATES, LOSSES, describe, sky_methods
from ._common import (add_command, check_distinct_files, check_outputs, data_to_stdout,
                      finite_float, is_stdout, make_folder, nonneg_int, positive_float,
                      positive_int, ProgressBar, utc_offset_type, warn, write_output)
from .calibrate import (add_correction_option, check_plot, exit_code, print_outliers,
                        write_outputs)


#: The loss calibrate-sky uses unless told otherwise (see the README: plate solvers mismatch).
DEFAULT_LOSS = "cauchy"


def add_parser(sub) -> None:
    from ._names import (CENTROID_METHODS, DEFAULT_CENTROIDS, DEFAULT_MORE_STARS,
                         MAX_UTC_OFFSET_H, TIMEOUT_S)

    p = add_command(sub, "calibrate-sky", __doc__)
    p.add_argument("data", nargs="*", metavar="MATCHES",
                   help="a matches CSV, or .corr files, or a folder of .corr files (or give "
                   "--images)")
    p.add_argument("--images", nargs="+", default=None, metavar="IMAGE",
                   help="night-sky images (FITS, TIFF, PNG, JPEG; 16-bit kept, colour to "
                   "luminance) or folders of them, at least two, one sensor: plate-solved with "
                   "astrometry.net's solve-field (sudo apt-get install "
                   "--no-install-recommends astrometry.net "
                   "astrometry-data-tycho2-10-19-littleendian); an image that does not solve "
                   "is listed and skipped")
    p.add_argument("--centroids", choices=["auto", *CENTROID_METHODS], default=None,
                   help="--images: how each star's centroid is measured: gaussian (2-D Gaussian "
                   "fit, 7x7 px, weighted by its σ with the scatter the fit does not see "
                   "added), sep (windowed, sep.winpos), solver "
                   "(astrometry.net's own); auto chooses by leave-one-image-out error "
                   f"(default {DEFAULT_CENTROIDS}, the least on the tetra3 images)")
    p.add_argument("--more-stars", type=nonneg_int("--more-stars"), default=None,
                   metavar="N", help="--images: passes that project the catalogue through the "
                   "fitted model, match detected sources and refit (0: only the solver's "
                   f"matches; default {DEFAULT_MORE_STARS}: a second pass added 1 star to 366 in the fit "
                   "on the tetra3 images)")
    p.add_argument("--cache", default=None, metavar="DIR",
                   help="--images: folder for solve-field's work files, so that a second run "
                   "does not solve again (default $XDG_CACHE_HOME/starcal, ~/.cache/starcal; "
                   "never beside the images)")
    p.add_argument("--solve-timeout", type=positive_float("--solve-timeout"),
                   default=None, metavar="S",
                   help="--images: wall-clock limit of solve-field per image, s, after which "
                   f"it is killed (default {TIMEOUT_S:g})")
    p.add_argument("--solve-crop", type=positive_int("--solve-crop"), default=None, metavar="PX",
                   help="with --images: plate-solve only the central PX x PX pixels (a "
                   "fisheye's centre: astrometry.net cannot solve a whole 180 deg frame; "
                   "about a third of the image height), then grow the matches outward through "
                   "the fitted --camera-model")
    p.add_argument("--utc-offset", type=utc_offset_type("--utc-offset", MAX_UTC_OFFSET_H),
                   default=None, metavar="HOURS",
                   help="with --images: the camera clock's offset from UTC, h (2 for a clock "
                   "on UTC+2, -5 for UTC-5), for image times that do not say their zone: EXIF "
                   "DateTimeOriginal without OffsetTimeOriginal (not used without it), FITS "
                   "DATE-OBS without TIMESYS (else UTC, as the FITS standard says).  With "
                   "--site each image's time gives its apparent places")
    p.add_argument("--thermal", default=None, metavar="NAMES",
                   help="sessions (several matches CSVs, one per night): intrinsics polynomial "
                   "in temperature, NAME or NAME:DEGREE; each file needs a '# temperature_c:' "
                   "line, or --temperatures")
    p.add_argument("--temperatures", default=None, metavar="T1,T2,...",
                   help="sessions: each file's temperature (the camera's), deg C, in the "
                   "files' order")
    p.add_argument("--choose", default=None, metavar="NAMES",
                   help="sessions: for each of NAMES choose shared or linear in temperature by "
                   "how well the other nights predict one held out; prints the table")
    p.add_argument("--write-matches", default=None, metavar="CSV",
                   help="write the stars the fit used (its unflagged stars) and their centroids "
                   "as a matches CSV")
    p.add_argument("--resolution", default=None, metavar="WxH",
                   help="image size in px (required unless the CSV has width_px,height_px or "
                   "each .corr has its .wcs beside it; --images reads it from the images)")
    p.add_argument("--fov-deg", type=positive_float("--fov-deg"), default=None, metavar="DEG",
                   help="rough horizontal field of view (default: estimated from star pairs; "
                   "with --images also solve-field's scale hint, ±15 %%, else it searches "
                   "1-60 deg)")
    p.add_argument("--camera-model", default="brown", metavar="NAME",
                   choices=["auto", "list", *CAMERA_MODELS],
                   help="lens model: " + ", ".join(CAMERA_MODELS) + " (default brown); auto "
                   "chooses among them and their distortion terms by the held-out error (with "
                   "--images on the last pass's stars); list prints each model's parameters")
    p.add_argument("--model", default="auto", metavar="TERMS",
                   choices=["auto", *dict.fromkeys(c for m in CAMERA_MODELS.values()
                                                   for c in m.candidates)],
                   help="distortion terms of the camera model (brown: "
                   + ", ".join(CANDIDATES) + "; kannala-brandt: "
                   + ", ".join(CAMERA_MODELS["kannala-brandt"].candidates)
                   + "); auto chooses by leave-one-image-out error")
    p.add_argument("--method", choices=sky_methods(), default="lm",
                   help=f"solver of the joint fit ({describe(sky_methods())})")
    p.add_argument("--loss", choices=LOSSES, default=DEFAULT_LOSS,
                   help="linear: least squares; huber, cauchy: robust against mismatched stars "
                   f"(default {DEFAULT_LOSS})")
    p.add_argument("--loss-scale", type=positive_float("--loss-scale"), default=None,
                   metavar="PX", help="robust loss scale in px (default: 1.345 (huber) or 2.385 "
                   "(cauchy) robust σ of a preliminary least-squares fit)")
    p.add_argument("--seed", type=nonneg_int("--seed"), default=None,
                   help="seed for randomised methods (default: one drawn and written in the "
                   "JSON)")
    add_apparent_options(p)
    p.add_argument("--refraction", choices=["fit"], default=None,
                   help="fit: fit the refraction constant (R tan z) and the zenith direction "
                   "(local sidereal time and latitude; one for all images: taken together) with "
                   "the intrinsics, for data without times or site; the output compares the "
                   "fit without refraction")
    p.add_argument("-o", "--output", metavar="JSON", help="calibration JSON to write")
    p.add_argument("--dask", default=None, metavar="ADDRESS",
                   help="fit Parquet matches on the Dask cluster whose scheduler is at ADDRESS "
                   "(tcp://host:8786): the per-image reduction on the workers, only the reduced "
                   "system gathered; least squares of one --model, no cross-validation (see "
                   "the README); needs pip install 'starcal[dask,parquet]'")
    p.add_argument("--plot", metavar="PNG", help="residual map of all stars to write")
    p.add_argument("--report", metavar="HTML", help="self-contained HTML report to write")
    add_correction_option(p)
    p.set_defaults(run=run)


def add_apparent_options(p) -> None:
    """--site and the weather options (calibrate-sky, simulate-sky)."""
    from ._names import DEFAULT_HUMIDITY, DEFAULT_TEMPERATURE_C, DEFAULT_WAVELENGTH_UM

    p.add_argument("--site", default=None, metavar="LAT,LON[,HEIGHT_M]",
                   help="observer: geodetic latitude and longitude in deg (longitude east "
                   "positive) and height in m (default 0); with the images' times it gives "
                   "apparent places (south and west negative: --site -33.9,18.5)")
    p.add_argument("--pressure-hpa", type=finite_float("--pressure-hpa"), default=None, metavar="HPA",
                   help="air pressure at the site, hPa (default: the standard atmosphere's at "
                   "the site's height; 0 switches refraction off)")
    p.add_argument("--temperature-c", type=finite_float("--temperature-c"), default=None,
                   metavar="C", help=f"air temperature, deg C (default {DEFAULT_TEMPERATURE_C:g})")
    p.add_argument("--humidity", type=finite_float("--humidity"), default=None, metavar="RH",
                   help=f"relative humidity, 0-1 (default {DEFAULT_HUMIDITY:g})")
    p.add_argument("--wavelength-um", type=finite_float("--wavelength-um"), default=None,
                   metavar="UM", help=f"effective wavelength, um (default "
                   f"{DEFAULT_WAVELENGTH_UM:g})")


WEATHER_OPTIONS = ("pressure_hpa", "temperature_c", "humidity", "wavelength_um")


def site_and_weather(args):
    """The ``Site`` and ``Weather`` of the options (None, None without --site).

    Raises
    ------
    InputError
        A malformed or out-of-range site or weather; weather without a site.
    """
    from ..sky.apparent import Site, Weather

    given = [f"--{n.replace('_', '-')}" for n in WEATHER_OPTIONS if getattr(args, n) is not None]
    if args.site is None:
        if given:
            raise InputError(f"{given[0]} needs --site LAT,LON[,HEIGHT_M]: the weather is "
                             "the site's, for the refraction of apparent places")
        return None, None
    site = Site.parse(args.site)
    return site, Weather.at(site, args.pressure_hpa, args.temperature_c, args.humidity,
                            args.wavelength_um)


def read_matches(inputs: list[str], resolution: tuple[int, int] | None):
    """The matches of ``inputs``: one matches CSV, Parquet files and folders of them, or
    ``.corr`` files and folders of them."""
    from ..io.corr import SUFFIX, read_corr_files
    from ..io.matches_csv import read_matches_csv
    from ..io.matches_parquet import is_parquet, read_matches_parquet

    if all(map(is_parquet, inputs)):
        return read_matches_parquet(inputs)
    paths = [Path(s) for s in inputs]
    corr = [p for p in paths if p.suffix == SUFFIX or p.is_dir()]
    other = [p for p in paths if p not in corr]
    if corr and other:
        raise InputError(f"{other[0]}: give either one matches CSV or astrometry.net .corr "
                         f"files (or folders of them), not both (also given: {corr[0]})")
    if corr:
        return read_corr_files(corr, resolution)
    if len(other) > 1:
        raise InputError(f"{other[1]}: give one matches CSV (merge the files, or name each "
                         "image's .corr file)")
    return read_matches_csv(other[0])


def input_files(inputs: list[str]) -> dict[str, Path]:
    """Every file the inputs name, by label: the CSV, the Parquet files, or each .corr
    (folders expanded) and the .wcs beside it, so that no output can overwrite any of them."""
    from ..io.corr import SUFFIX

    out: dict[str, Path] = {}
    for s in inputs:
        p = Path(s)
        files = ([q for q in sorted(p.iterdir()) if q.suffix in (SUFFIX, ".wcs")]
                 + sorted(p.rglob("*.parquet"))
                 if p.is_dir() else [p, p.with_suffix(".wcs")] if p.suffix == SUFFIX else [p])
        for q in files:
            out[f"MATCHES ({q})" if len(inputs) > 1 or p.is_dir() else "MATCHES"] = q
    return out


def run(args) -> int:
    with data_to_stdout(is_stdout(args.output) or is_stdout(args.write_matches)) as out:
        return _run(args, out)


def _run(args, out) -> int:
    import numpy as np

    from ..core.checks import resolve_seed
    from ..metrics import ARCSEC_PER_RAD
    from ..model.cameras import describe_models
    from ..model.sensor import parse_resolution
    from ..sky.fit import LOIO_MAX_IMAGES
    from ..workflows.sky import calibrate_sky, check_options

    if args.camera_model == "list":
        print(describe_models())
        return 0
    # Option mistakes now, not after every image is solved.
    if args.fov_deg is not None and not args.fov_deg < 179:
        raise InputError(f"--fov-deg {args.fov_deg:g}: expected a field of view in (0, 179) deg")
    if args.dask:
        from .sky_fleet import run_fleet

        return run_fleet(args, out)
    site, weather = site_and_weather(args)
    check_options(args.camera_model, args.model, method=args.method, loss=args.loss,
                  loss_scale=args.loss_scale, refraction=args.refraction, site=site)
    if _is_sessions(args):
        if args.correction is not None and args.correction.kind != "none":
            raise InputError("--correction with sessions is not supported yet: calibrate one "
                             "night (one matches file) with it")
        return _run_sessions(args, out, site, weather)
    if args.images and args.data:
        raise InputError(f"{args.data[0]}: give either matches (a CSV or .corr files) or "
                         "--images, not both")
    if not args.images and not args.data:
        raise InputError("nothing to calibrate: give a matches CSV, .corr files, or --images")
    if not args.images:
        for opt, given in (("--centroids", args.centroids), ("--more-stars", args.more_stars),
                           ("--cache", args.cache), ("--solve-timeout", args.solve_timeout),
                           ("--solve-crop", args.solve_crop),
                           ("--utc-offset", args.utc_offset)):
            if given is not None:
                raise InputError(f"{opt} applies to --images only")
    outputs = {"-o": args.output, "--plot": args.plot, "--report": args.report,
               "--write-matches": args.write_matches}
    resolution = parse_resolution(args.resolution) if args.resolution else None
    images = None
    if args.images:
        from ..imaging.matches import default_cache_dir, image_paths

        paths = image_paths(args.images)
        inputs = {f"--images ({p})": p for p in paths}
        cache = args.cache if args.cache is not None else (
            default_cache_dir() if paths else None)
        # A cache folder that cannot be written may still hold every entry the run needs
        # (solve_image says so, naming the image, where one is missing).
        read_only = cache is not None and Path(cache).is_dir() and not os.access(
            cache, os.W_OK | os.X_OK)
        check_outputs(inputs, outputs, folders={"--cache": None if read_only else cache},
                      stdout=("-o", "--write-matches"))
        check_plot(args)
        images = _from_images(args, paths, cache, resolution)
        matches, resolution = images.matches, images.resolution
    else:
        check_outputs(input_files(args.data), outputs, stdout=("-o", "--write-matches"))
        check_plot(args)
        matches = read_matches(args.data, resolution)
        if resolution is None and matches.resolution_px is None:
            raise InputError(f"{args.data[0]}: the file gives no image size; pass "
                             "--resolution WxH")
    outcome = calibrate_sky(matches, resolution, camera_model=args.camera_model,
                            terms=args.model, fov_deg=args.fov_deg, site=site, weather=weather,
                            refraction=args.refraction, method=args.method,
                            seed=resolve_seed(args.seed), loss=args.loss,
                            loss_scale=args.loss_scale, images=images,
                            correction=args.correction)
    fit, cv, selection = outcome.result, outcome.cv, outcome.selection
    print_apparent(outcome)
    if outcome.camera_model_table is not None:
        print(f"camera model selection ({_cv_words(outcome.matches.n_images)}; each model's "
              "own choice of terms):")
        print(outcome.camera_model_table)
        print(f"chosen: {fit.parameters.camera_model} {selection.chosen} ({selection.rule})")
        print()
    elif selection is not None:
        words = _cv_words(outcome.matches.n_images, fit.parameters.camera_model)
        print(f"model selection ({words}; dBIC: BIC minus the least):")
        print(selection.table())
        print(f"chosen: {selection.chosen} ({selection.rule}); BIC prefers {selection.by_bic}")
        print()
    print(fit.table())
    print()
    print(fit.summary())
    if fit.loss != "linear":
        print(f"loss {fit.loss}, scale {fit.loss_scale:.4g} px")
    if cv is not None:
        lo = cv.rms_inliers_px
        print(f"{cv.name} RMS {lo:.4f} px ~ {lo / fit.params['f'] * ARCSEC_PER_RAD:.2f} "
              "arcsec" + ("" if cv.inliers.all() else
                          f" over the {int(cv.inliers.sum())} stars "
                          + ("the fit does not flag" if np.array_equal(cv.inliers, ~fit.flagged)
                             else "a robust fit of the richest model does not flag (the model "
                             "selection's common set)") + " "
                          f"({cv.rms_px:.4f} px over all)")
              + ("" if cv.scheme == "leave-one-image-out" else
                 f" (cross-validation: {cv.k}-fold by stars of the one all-sky image)"
                 if cv.scheme == "k-fold by stars" else
                 f" (cross-validation: {cv.k}-fold by images, since there are more than "
                 f"{LOIO_MAX_IMAGES} images)"))
    if outcome.refraction_check is not None:
        print(refraction_comparison(outcome))
    if outcome.correction is not None:
        print(outcome.correction.summary())
    print(outcome.pointing.summary())
    print()
    print(image_table(fit, cv))
    print_outliers(fit)
    for w in fit.warnings:
        warn(w)
    write_outputs(outcome, args, out)
    if args.write_matches:
        write_output(args.write_matches, matches_text(fit, images), out)
        if not is_stdout(args.write_matches):
            print(f"wrote {args.write_matches} ({int((~fit.flagged).sum())} stars)")
    return exit_code(fit, cv)


def _is_sessions(args) -> bool:
    """Several matches CSVs (not .corr files), or a session option: one camera, many nights."""
    from ..io.corr import SUFFIX

    csvs = [d for d in (args.data or []) if not (d.endswith(SUFFIX) or Path(d).is_dir()
                                                  or d.endswith(".parquet"))]
    return (len(csvs) > 1 or args.thermal is not None or args.temperatures is not None
            or args.choose is not None)


def _run_sessions(args, out, site, weather) -> int:
    # Several nights of one camera (starcal.sessions.sky_fit), each file one session.
    from ..core.checks import resolve_seed
    from ..model.sensor import parse_resolution
    from ..io.matches_csv import read_matches_session
    from ..sessions.sky_problem import SkySession
    from ..workflows.sky import calibrate_sky_sessions
    from .calibrate import (declarations_text, names_option, read_temperatures,
                            sessions_text, thermal_option)

    if args.images:
        raise InputError("--images with sessions: write each night's matches "
                         "(--write-matches) and give the files")
    for opt, given in (("--refraction", args.refraction), ("--write-matches",
                                                           args.write_matches)):
        if given:
            raise InputError(f"{opt} does not go with sessions yet")
    outputs = {"-o": args.output, "--plot": args.plot, "--report": args.report}
    check_outputs({f"MATCHES ({d})": d for d in args.data}, outputs, stdout=("-o",))
    check_plot(args)
    check_distinct_files(args.data, "night")
    temps = read_temperatures(args.temperatures, len(args.data))
    stems = [Path(d).stem for d in args.data]
    sessions = []
    for k, d in enumerate(args.data):
        m, t = read_matches_session(d)
        name = stems[k] if stems.count(stems[k]) == 1 else str(d)
        sessions.append(SkySession(name, m, temps[k] if temps is not None else t))
    resolution = parse_resolution(args.resolution) if args.resolution else None
    outcome = calibrate_sky_sessions(
        sessions, resolution, camera_model=args.camera_model,
        terms="full" if args.model == "auto" else args.model,
        thermal=thermal_option(args.thermal),
        choose=names_option("--choose", args.choose) or (), fov_deg=args.fov_deg, site=site,
        weather=weather, method=args.method, seed=resolve_seed(args.seed), loss=args.loss,
        loss_scale=args.loss_scale)
    fit = outcome.result
    print_apparent(outcome)
    if args.model == "auto":
        print(f"sessions: the {fit.parameters.camera_model} model's full terms "
              f"({','.join(fit.parameters.free_names)}); name others with --model")
    print(fit.table())
    print()
    print(fit.summary())
    print(sessions_text(fit))
    if fit.details.sessions.declarations:
        print(declarations_text(fit.details.sessions.declarations))
    if fit.loss != "linear":
        print(f"loss {fit.loss}, scale {fit.loss_scale:.4g} px")
    print(outcome.pointing.summary())
    print()
    print(image_table(fit, None))
    print_outliers(fit)
    for w in fit.warnings:
        warn(w)
    write_outputs(outcome, args, out)
    return exit_code(fit, None)


def print_apparent(outcome) -> None:
    """What was applied to the catalogue places (or that nothing was), and the transforms'
    notes as warnings."""
    app = outcome.apparent
    if app is not None:
        print(app.describe())
        for n in app.notes:
            warn(n)
    elif outcome.refraction == "fit":
        print("apparent places: refraction fitted (--refraction fit); aberration not corrected "
              "(give a time_utc column for the annual aberration)")
    else:
        print("apparent places: refraction and aberration were not corrected (no time_utc "
              "column); give the images' times and --site LAT,LON for apparent places, or "
              "--refraction fit")
    if app is not None and outcome.refraction == "fit":
        print("refraction: fitted (--refraction fit), with the zenith")


def refraction_comparison(outcome) -> str:
    """The fitted refraction beside the same model fitted without it: R, the zenith, the change
    in f (in the plain fit's stderr) and both held-out errors."""
    from ..sky.apparent import Weather

    fit, cv = outcome.result, outcome.cv
    plain, cvp = outcome.refraction_check.plain, outcome.refraction_check.plain_cv
    p, se = fit.params, fit.stderr
    std = Weather().refraction_constants_arcsec()[0]
    lines = [f"refraction constant {p['refraction']:.1f} ± {se['refraction']:.1f} arcsec (the "
             f"standard atmosphere at sea level, 10 C: {std:.1f}); zenith RA "
             f"{p['zenith_ra']:.2f} ± {se['zenith_ra']:.2f} deg, Dec {p['zenith_dec']:.2f} ± "
             f"{se['zenith_dec']:.2f} deg (about the local sidereal time "
             f"{p['zenith_ra'] / 15:.2f} h and the latitude, in the axes of the star directions)"]
    df = p["f"] - plain.params["f"]
    lines.append(f"without refraction (same model): f = {plain.params['f']:.3f} ± "
                 f"{plain.stderr['f']:.3f} px; refraction moves f by {df:+.3f} px = "
                 f"{df / plain.stderr['f']:+.1f} of its stderr")
    if cvp is not None:
        lines.append(f"{cv.name} RMS with refraction {cv.rms_inliers_px:.4f} px, without "
                     f"{cvp.rms_inliers_px:.4f} px")
    return "\n".join(lines)


def _cv_words(n_images: int, camera_model: str | None = None) -> str:
    """What the model table's held-out column means for ``n_images`` images."""
    from ..sky.fit import LOIO_MAX_IMAGES, STAR_FOLDS, cross_validation_scheme, splits_stars

    if splits_stars(n_images, camera_model):
        return f"CV: {STAR_FOLDS}-fold-by-stars held-out RMS of the one all-sky image"
    if n_images < 2:
        return "held: no image to hold out in one image, so BIC chooses"
    scheme, k = cross_validation_scheme(n_images)
    if scheme == "leave-one-image-out":
        return "LOIO: leave-one-image-out RMS"
    return (f"CV: {k}-fold-by-images held-out RMS, since there are more than "
            f"{LOIO_MAX_IMAGES} images")


def _from_images(args, paths, cache, resolution):
    """The matches of ``--images``: solve, measure, more stars; prints what each step did."""
    from ..core.checks import resolve_seed
    from ..model.cameras import CAMERA_MODELS
    from ..sky.fit import model_free
    from ..imaging.matches import DEFAULT_CENTROIDS, DEFAULT_MORE_STARS, matches_from_images
    from ..imaging.platesolve import TIMEOUT_S

    if len(paths) >= 2:
        make_folder("--cache", cache)
    seed = resolve_seed(args.seed)
    args.seed = seed  # the same seed for the fits that follow
    bar = ProgressBar(noun="images solved")
    # The fits between passes: the model asked for, else the richest (the choice comes after).
    model = CAMERA_MODELS[passes_camera_model(args.camera_model, args.fov_deg, args.solve_crop)]
    working = model_free(model.candidates["full" if args.model == "auto" else args.model],
                         camera_model=model.name)
    res = matches_from_images(paths, fov_deg=args.fov_deg, cache_dir=cache,
                              working_model=working,
                              centroids=args.centroids or DEFAULT_CENTROIDS,
                              more_stars=(DEFAULT_MORE_STARS if args.more_stars is None
                                          else args.more_stars),
                              method=args.method, loss=args.loss, loss_scale=args.loss_scale,
                              seed=seed, progress=bar,
                              timeout_s=TIMEOUT_S if args.solve_timeout is None
                              else args.solve_timeout, resolution=resolution,
                              camera_model=model.name, solve_crop_px=args.solve_crop,
                              utc_offset_h=args.utc_offset,
                              require_times=args.site is not None)
    print(f"solve-field work files in {cache}")
    print(solve_table(res))
    print(times_text(res))
    print()
    if res.choice is not None:
        print(f"centroids: auto; leave-one-image-out RMS of each method over the "
              f"{res.choice.stars} stars every method measured and no fit flagged:")
        print(res.choice.table())
    print(f"centroids: {res.centroids}" + (
        f" (σ per star: the fit's own, with {res.sigma_extra_px:.4f} px per axis added: the "
        "scatter the first fit shows beyond it)" if math.isfinite(res.sigma_extra_px) else
        " (no σ per star: unweighted)"))
    for p in res.passes:
        what = ("solve-field's matches" if p.number == 0 else
                f"more stars pass {p.number}: +{p.added} (catalogue stars on the detectors "
                f"{p.counts.get('catalogue on detector', 0)}, matched one to one "
                f"{p.counts.get('matched one to one', 0)}, new {p.counts.get('new', 0)}, "
                f"centroid refused {p.counts.get('centroid refused', 0)}, magnitude refused "
                f"{p.counts.get('magnitude refused', 0)})")
        print(f"pass {p.number}: {p.stars} stars, {p.flagged} flagged, RMS {p.rms_px:.4f} px "
              f"(working model {','.join(res.fit.free_names)}); {what}")
    for r in res.skipped:
        warn(f"image {r.name} skipped: {r.note}")
    print()
    return res


#: ``--fov-deg`` beyond which ``--images --camera-model auto`` runs its passes with the widest
#: registered model (a fisheye's field; a pinhole's distortion runs away there).
WIDE_FOV_DEG = 100.0


def passes_camera_model(camera_model: str, fov_deg: float | None,
                        solve_crop: int | None) -> str:
    """The camera model of the fits between the passes of ``--images``.

    The one asked for; with ``auto``, the default (Brown) for a narrow field and the
    registered model of the widest valid field for a fisheye's (``--solve-crop``, or
    ``--fov-deg`` beyond :data:`WIDE_FOV_DEG`).  The choice among every model comes after, on
    the last pass's stars.
    """
    from ..model.cameras import CAMERA_MODELS, DEFAULT_CAMERA_MODEL

    if camera_model != "auto":
        return camera_model
    if solve_crop is not None or (fov_deg is not None and fov_deg > WIDE_FOV_DEG):
        return max(CAMERA_MODELS.values(), key=lambda m: m.max_field_rad).name
    return DEFAULT_CAMERA_MODEL


def solve_table(res) -> str:
    """One line per image given: solved, solve time, stars matched, measured, used."""
    head = (f"{'image':<40} {'solved':>6} {'solve s':>7} {'matched':>7} {'measured':>8} "
            f"{'added':>5} {'stars':>5}  note")
    lines = [head, "-" * len(head)]
    for r in res.rows():
        t = f"{r['solve_s']:7.2f}" if r["solve_s"] is not None else f"{'-':>7}"
        note = r["note"] or ("cached" if r["cached"] else "")
        lines.append(f"{r['image'][:40]:<40} {'yes' if r['solved'] else 'no':>6} {t} "
                     f"{r['matched']:7d} {r['measured']:8d} {r['added']:5d} {r['stars']:5d}  "
                     f"{note}")
    return "\n".join(lines)


def times_text(res) -> str:
    """The images' times: their span and where they came from (each image's is in the JSON);
    warns where only some of the images used have one (the matches then get none)."""
    used = [r for r in res.images if r.used]
    timed = [r for r in used if r.time_utc is not None]
    if not timed:
        why = sorted({r.time_note for r in used if r.time_note})
        return ("image times: none" + (f" ({'; '.join(why)})" if why else
                                       " (no DATE-OBS, MJD-OBS or EXIF DateTimeOriginal)"))
    if len(timed) < len(used):
        r = next(r for r in used if r.time_utc is None)
        warn(f"only {len(timed)} of the {len(used)} images used have a time (image {r.name}: "
             f"{r.time_note or 'no DATE-OBS, MJD-OBS or EXIF DateTimeOriginal'}); the matches "
             "get none, so no apparent places are applied")
    times = sorted(r.time_utc.replace(".000000", "") for r in timed)
    sources: dict[str, int] = {}
    for r in timed:
        sources[r.time_note] = sources.get(r.time_note, 0) + 1
    return (f"image times (UTC): {times[0]}" + (f" to {times[-1]}" if len(times) > 1 else "")
            + f", {len(timed)} of {len(used)} images; from "
            + "; ".join(f"{n} ({k})" for n, k in sources.items()))


def matches_text(fit, images=None) -> str:
    """The matches CSV of the stars ``fit`` used: every star it did not flag."""
    import numpy as np

    from ..io.matches_csv import format_matches_csv

    m = fit.data
    keep = np.flatnonzero(~fit.flagged)
    comments = [f"stars of a starcal {fit.method} fit ({fit.loss} loss): the {keep.size} of "
                f"{len(m)} it did not flag as outliers"]
    if images is not None:
        comments.append(f"from {len(m.names)} images, centroids {images.centroids}"
                        + (f", sigma_px = sqrt(fit sigma^2 + {images.sigma_extra_px:.4f}^2)"
                           if math.isfinite(images.sigma_extra_px) else ""))
    return format_matches_csv(m.subset(keep), comments)


#: Up to this many images the table lists every image; above it, the worst ones.
TABLE_MAX_IMAGES = 50
#: How many images (largest RMS first) a long table lists.
TABLE_WORST = 10


def image_table(fit, cv) -> str:
    """One line per image: stars, flagged, RMS, held-out RMS, boresight (above
    :data:`TABLE_MAX_IMAGES` images only the :data:`TABLE_WORST` of largest RMS; the JSON
    lists every image)."""
    import numpy as np

    sky, m = fit.details, fit.data
    ra, dec = sky.boresights()
    loio = cv.rms_by(m.image, m.n_images) if cv is not None else None
    held = "LOIO px" if cv is None or cv.scheme == "leave-one-image-out" else "CV px"
    flags = np.bincount(m.image[fit.flagged], minlength=m.n_images)
    head = (f"{'image':<40} {'stars':>5} {'flag':>4} {'RMS px':>8} {'arcsec':>7} {held:>8} "
            f"{'RA deg':>9} {'Dec deg':>8}")
    lines = [head, "-" * len(head)]
    K = len(sky.image_names)
    shown = range(K)
    if K > TABLE_MAX_IMAGES:
        worst = -np.nan_to_num(sky.image_rms_px, nan=np.inf)
        shown = np.argsort(worst, kind="stable")[:TABLE_WORST]
        lines.insert(0, f"{K} images; the {TABLE_WORST} of largest RMS (the JSON lists every "
                     f"image; median RMS {np.nanmedian(sky.image_rms_px):.4f} px):")
    for k in shown:
        name = sky.image_names[k]
        lo = f"{loio[k]:8.4f}" if loio is not None else f"{'-':>8}"
        nflag = int(flags[k])
        lines.append(f"{name[:40]:<40} {sky.stars_per_image[k]:5d} {nflag:4d} "
                     f"{sky.image_rms_px[k]:8.4f} {sky.image_rms_arcsec[k]:7.2f} {lo} "
                     f"{math.degrees(ra[k]):9.4f} {math.degrees(dec[k]):8.4f}")
    return "\n".join(lines)


__all__ = ["DEFAULT_LOSS", "TABLE_MAX_IMAGES", "add_parser", "image_table", "matches_text",
           "read_matches", "run", "solve_table", "times_text"]
