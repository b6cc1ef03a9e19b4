"""``starcal simulate-sky``: simulate night-sky star matches (a matches CSV).

Simulate what a plate solver matches in night-sky images: stars uniform over the detector,
random attitudes, Gaussian centroid noise, the intrinsics given (pixel units: f in px, q1 in
px^-2, ...), optionally mismatched stars.  With --site and --time-utc the images are taken from
the ground: each boresight at a random altitude within --alt-deg, and each star's catalogue
position is its observed place taken back through astropy's AltAz frame (refraction from the
weather, aberration, precession-nutation); with --time-utc alone the positions are
geocentric apparent ones taken back (annual aberration).  The CSV gets a time_utc column
then.  The CSV's first comment is the command that regenerates it (with the seed drawn, where
none was given).
"""

from __future__ import annotations

import datetime as _dt
from dataclasses import replace

from ..errors import InputError
# The parser's names without the science stack; run() imports the library (issue 20.1).
from ._names import CAMERA_MODELS, DEFAULT_TRUTH, UNITS_PX
from ._common import (add_command, check_outputs, data_to_stdout, destinations, is_stdout,
                      make_folder, nonneg_float, nonneg_int, parse_temperatures, positive_float,
                      positive_int, warn, write_all)
from .sky import add_apparent_options, site_and_weather

#: Memory per simulated star (arrays, astropy's transform of ground images, the CSV text):
#: measured about 1 kB at 200,000 stars; a margin.
BYTES_PER_STAR = 2000


def add_parser(sub) -> None:
    p = add_command(sub, "simulate-sky", __doc__)
    p.add_argument("--images", type=positive_int("--images"), default=10, metavar="K",
                   help="images (each its own random attitude)")
    p.add_argument("--stars", type=positive_int("--stars"), default=20, metavar="N",
                   help="matched stars per image")
    p.add_argument("--noise", type=nonneg_float("--noise"), default=0.1, metavar="PX",
                   help="Gaussian centroid noise σ per axis, px")
    p.add_argument("--resolution", default="1024x768", metavar="WxH", help="detector size, px")
    p.add_argument("--camera-model", default="brown", choices=list(CAMERA_MODELS),
                   help="the true lens model (default brown)")
    p.add_argument("--fov-deg", type=positive_float("--fov-deg"), default=None, metavar="DEG",
                   help="horizontal field of view across the width, deg: sets the true f "
                   "(required for a fisheye model unless --f is given)")
    for name, unit in UNITS_PX.items():
        p.add_argument(f"--{name}", type=float, default=None, metavar=unit.upper(),
                       help=f"true {name}, {unit} (brown's default {DEFAULT_TRUTH[name]:g}, "
                       "the real tetra3 camera's at 1024x768, scaled to --resolution)")
    for m in CAMERA_MODELS.values():
        for name in m.distortion:
            if name not in UNITS_PX:
                p.add_argument(f"--{name}", type=float, default=None, metavar=m.units[name].upper(),
                               help=f"true {name} of {m.name}, {m.units[name]} (default 0)")
    p.add_argument("--mismatch-fraction", type=nonneg_float("--mismatch-fraction"), default=0.0,
                   metavar="F", help="fraction of the matches whose centroid belongs to another "
                   "star 5-30 px away")
    p.add_argument("--time-utc", default=None, metavar="ISO",
                   help="time of the first image, ISO 8601 UTC (e.g. 2019-07-29T20:47:26); "
                   "writes a time_utc column")
    p.add_argument("--cadence-s", type=nonneg_float("--cadence-s"), default=60.0, metavar="S",
                   help="time between images, s")
    p.add_argument("--alt-deg", default=None, metavar="LO,HI",
                   help="with --site: boresight altitudes drawn uniformly in this range, deg "
                   "(default 25,70)")
    add_apparent_options(p)
    p.add_argument("--seed", type=nonneg_int("--seed"), default=None,
                   help="random seed (default: one drawn from fresh entropy, written in the CSV)")
    p.add_argument("--temperatures", default=None, metavar="T1,T2,...",
                   help="one night (session) per temperature (deg C), the camera's intrinsics "
                   "moved by --thermal-slope: -o is then a folder of night1.csv, night2.csv, "
                   "..., each with its '# temperature_c: T' line")
    p.add_argument("--thermal-slope", default=None, metavar="NAME=VALUE,...",
                   help="with --temperatures: true slopes in the parameter's unit (px) per "
                   "deg C, or NUMBERppm of its value, e.g. f=185ppm")
    p.add_argument("-o", "--output", required=True, metavar="CSV",
                   help="matches CSV to write (- for standard output; a name ending in "
                   ".parquet: Parquet, for calibrate-sky --dask)")
    p.add_argument("--truth", metavar="JSON", help="also write the true intrinsics (calibration "
                   "JSON, pixel units; - for standard output)")
    p.set_defaults(run=run)


def _alt_range(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"--alt-deg {text!r}: expected LO,HI in deg, e.g. 25,70") from None
    if not 10.0 <= lo <= hi <= 90.0:
        raise InputError(f"--alt-deg {text}: expected 10 <= LO <= HI <= 90 deg")
    return lo, hi


def given_truth(args, model) -> dict[str, float]:
    """The true parameters given as options, refused where ``model`` has no such parameter,
    and a wide-field model's need of --fov-deg (or --f)."""
    from ..model.cameras import CAMERA_MODELS

    given = {k: getattr(args, k) for m in CAMERA_MODELS.values() for k in m.names
             if getattr(args, k, None) is not None}
    wrong = [k for k in given if k not in model.names]
    if wrong:
        raise InputError(f"--{wrong[0]} is not a parameter of the {model.name} camera model "
                         f"({', '.join(model.names)})")
    if (model.max_field_rad > CAMERA_MODELS["brown"].max_field_rad and args.fov_deg is None
            and "f" not in given):
        raise InputError(f"--camera-model {model.name} needs --fov-deg (or --f)")
    return given


def command_head(args, model, truth, resolution) -> str:
    """The start of the command a simulated file says made it: sizes, noise, model, truth."""
    return (f"starcal simulate-sky --images {args.images} --stars {args.stars} "
            f"--noise {args.noise:g} --resolution {resolution[0]}x{resolution[1]}"
            + ("" if model.name == "brown" else f" --camera-model {model.name}")
            + ("" if args.fov_deg is None else f" --fov-deg {args.fov_deg:g}")
            + "".join(f" --{k} {v!r}" for k, v in truth.items())
            + (f" --mismatch-fraction {args.mismatch_fraction:g}"
               if args.mismatch_fraction else ""))


def _run_sessions(args) -> int:
    # --temperatures: one matches file per night in the folder -o (catalogue places).
    import numpy as np

    from ..core.checks import resolve_seed
    from ..io.matches_csv import format_matches_csv
    from ..model.cameras import CAMERA_MODELS
    from ..model.sensor import parse_resolution
    from ..sky.simulate import simulate_sky
    from .simulate import parse_slopes

    for opt, bad in (("--site", args.site), ("--time-utc", args.time_utc),
                     ("--truth", args.truth)):
        if bad:
            raise InputError(f"{opt} does not go with --temperatures (one file per night, "
                             "catalogue places)")
    temps = parse_temperatures("--temperatures", args.temperatures)
    if is_stdout(args.output):
        raise InputError("-o -: --temperatures writes one file per night; name a folder")
    model = CAMERA_MODELS[args.camera_model]
    given = given_truth(args, model)
    resolution = parse_resolution(args.resolution)
    seed = resolve_seed(args.seed)
    base = simulate_sky(1, 8, 0.0, resolution=resolution, truth=given, seed=seed,
                        camera_model=model.name, fov_deg=args.fov_deg).truth.as_dict()
    slopes = parse_slopes(args.thermal_slope, base)
    T0 = float(np.mean(temps))
    check_outputs({}, {}, folders={"-o": args.output})
    rng = np.random.default_rng(seed)
    texts = {}
    command = (command_head(args, model, given, resolution)
               + f" --temperatures {args.temperatures}"
               + (f" --thermal-slope {args.thermal_slope}" if args.thermal_slope else "")
               + f" --seed {seed}")
    for k, T in enumerate(temps):
        truth = {n: v + slopes.get(n, 0.0) * (T - T0) for n, v in base.items()}
        try:
            sim = simulate_sky(args.images, args.stars, args.noise, resolution=resolution,
                               truth=truth, seed=int(rng.integers(2**31)),
                               mismatch_fraction=args.mismatch_fraction,
                               camera_model=model.name, fov_deg=args.fov_deg)
        except InputError as e:
            raise InputError(f"--thermal-slope {args.thermal_slope}: at {T:g} deg C the "
                             f"camera is not one ({e})") from None
        m = replace(sim.matches, resolution_px=tuple(resolution))
        texts[f"night{k + 1}.csv"] = format_matches_csv(
            m, [command, f"temperature_c: {T:g}",
                f"reference temperature {T0:g} C; true slopes "
                + (", ".join(f"{n} {v:.6g}/C" for n, v in slopes.items()) or "none")])
    folder = make_folder("-o", args.output)  # after every night is simulated
    write_all({str(folder / name): text for name, text in texts.items()}, None)
    print(f"wrote {len(texts)} nights of {args.images} images to {folder}"
          + ("" if args.seed is not None else f" (seed {seed})"))
    return 0


def run(args) -> int:
    from ..calibration import Calibration
    from ..core.checks import resolve_seed
    from ..io.matches_csv import format_matches_csv, parse_time_utc
    from ..lab.simulate import check_memory
    from ..model.cameras import CAMERA_MODELS
    from ..model.sensor import Sensor, parse_resolution
    from ..sky.apparent import effects, place_json
    from ..sky.fit import MIN_STARS_PER_IMAGE
    from ..sky.problem import attitude_key
    from ..sky.simulate import simulate_sky

    if args.stars < MIN_STARS_PER_IMAGE:
        # Fewer stars than a fit accepts: refused here, not by the fit of the file written.
        raise InputError(f"--stars {args.stars}: a fit needs at least {MIN_STARS_PER_IMAGE} "
                         f"matched stars per image; give --stars {MIN_STARS_PER_IMAGE} or more")
    if args.temperatures is not None:
        return _run_sessions(args)
    if args.thermal_slope is not None:
        raise InputError("--thermal-slope goes with --temperatures")
    check_outputs({}, {"-o": args.output, "--truth": args.truth}, stdout=("-o", "--truth"))
    site, weather = site_and_weather(args)
    if site is not None and args.time_utc is None:
        raise InputError("--site needs --time-utc: ground images are taken at some time")
    if not 0.0 <= args.mismatch_fraction <= 1.0:
        raise InputError(f"--mismatch-fraction {args.mismatch_fraction:g}: expected 0 to 1")
    resolution = parse_resolution(args.resolution)
    if args.alt_deg is not None and site is None:
        raise InputError("--alt-deg needs --site: altitudes are of ground images")
    alt = _alt_range(args.alt_deg or "25,70")
    n = args.images * args.stars
    check_memory(f"--images {args.images} --stars {args.stars}", n * BYTES_PER_STAR,
                 f"about {BYTES_PER_STAR} bytes per star",
                 lambda b: f"{b // BYTES_PER_STAR:,} stars in all")
    times = None
    if args.time_utc is not None:
        t0 = _dt.datetime.fromisoformat(parse_time_utc(args.time_utc, "--time-utc"))
        times = [(t0 + _dt.timedelta(seconds=k * args.cadence_s)).isoformat(timespec="microseconds")
                 for k in range(args.images)]
    seed = resolve_seed(args.seed)
    model = CAMERA_MODELS[args.camera_model]
    given = given_truth(args, model)
    truth = given
    sim = simulate_sky(args.images, args.stars, args.noise, resolution=resolution, truth=truth,
                       seed=seed, mismatch_fraction=args.mismatch_fraction, times_utc=times,
                       site=site, weather=weather, alt_range_deg=alt,
                       camera_model=model.name, fov_deg=args.fov_deg)
    m = replace(sim.matches, resolution_px=tuple(resolution))
    if site is not None and times is not None:
        _warn_daylight(times, site)
    command = (command_head(args, model, truth, resolution)
               + (f" --time-utc {args.time_utc} --cadence-s {args.cadence_s:g}"
                  if times is not None else "")
               + (f" --site {site.lat_deg:g},{site.lon_deg:g},{site.height_m:g} --alt-deg "
                  f"{alt[0]:g},{alt[1]:g} --pressure-hpa {weather.pressure_hpa:g} "
                  f"--temperature-c {weather.temperature_c:g} --humidity "
                  f"{weather.relative_humidity:g} --wavelength-um {weather.wavelength_um:g}"
                  if site is not None else "")
               + f" --seed {seed}")
    parquet = str(args.output).endswith(".parquet")
    texts = {} if parquet else {args.output: format_matches_csv(m, [command])}
    if args.truth:
        values = {k: sim.truth[k] for k in model.names}
        key = attitude_key(sim.frame)
        # What the true attitudes map, as a calibration says it: export can take them back.
        applied, not_corrected = effects(sim.frame, sim.weather)
        refr = "refraction" in applied
        apparent = {**place_json(sim.frame, applied, not_corrected, m.time_utc, site,
                                 sim.weather),
                    "refraction": "weather" if refr else "none",
                    "refraction_constant_arcsec":
                        sim.weather.refraction_constants_arcsec()[0] if refr else None,
                    "notes": []}
        texts[args.truth] = Calibration(
            Sensor((1.0, 1.0), tuple(resolution), values["f"]), values, {},
            {"method": "simulation truth", "kind": "sky", "rms_px": 0.0, "n_points": len(m),
             "converged": True, "noise_px": args.noise, "seed": seed},
            {"units": dict(model.units),
             "attitude_frame": sim.frame, "apparent_place": apparent,
             "attitudes": [{"image": name,
                            **({} if m.time_utc is None else {"time_utc": m.time_utc[k]}),
                            key: sim.attitudes[k].tolist()}
                           for k, name in enumerate(m.names)]},
            camera_model=model.name).to_json()
    writers = {}
    if parquet:  # by suffix: columnar, whole images per row group (the --dask partitions)
        from ..io.matches_parquet import write_matches_parquet

        writers[args.output] = lambda tmp: write_matches_parquet(m, tmp, atomic=False)
    with data_to_stdout(any(map(is_stdout, texts))) as out:
        write_all(texts, out, writers)
        print(f"wrote {len(m)} stars in {args.images} images "
              + destinations(args.output, args.truth)
              + ("" if args.seed is not None else f" (seed {seed})"))
    return 0


def _warn_daylight(times: list[str], site) -> None:
    # The simulation draws stars whatever the Sun does; a real camera would see a bright sky.
    import numpy as np

    from ..sky.apparent import TWILIGHT_SUN_ALT_DEG, sun_altitudes_deg

    sun = sun_altitudes_deg(times, site)
    up = np.flatnonzero(sun > TWILIGHT_SUN_ALT_DEG)
    if up.size:
        k = int(up[np.argmax(sun[up])])
        warn(f"the Sun is above {TWILIGHT_SUN_ALT_DEG:g} deg at {up.size} of the "
             f"{len(times)} image times (up to {sun[k]:+.1f} deg at {times[k][:19]} UTC, "
             f"site {site.lat_deg:g}, {site.lon_deg:g}): no star would show in a real sky "
             "then; give a --time-utc after dusk at the site (times are UTC)")


__all__ = ["BYTES_PER_STAR", "add_parser", "run"]
