"""``starcal simulate``: simulate a turntable session (lab CSV).

Simulate a turntable calibration session: stars spread evenly over the detector (or at the
turntable angles of a positions file from starcal plan, --positions), Gaussian centroid noise,
a seed.  The CSV's first comment is the command that regenerates it (with the seed drawn, where
none was given).
"""

from __future__ import annotations

import math
import shlex

from ..errors import InputError
# The parser's names without the science stack; run() imports the library (issue 20.1).
from ._names import CAMERA_MODELS, PRESETS
from ._common import (add_command, check_outputs, data_to_stdout, destinations, is_stdout,
                      make_folder, nonneg_float, nonneg_int, parse_temperatures, positive_int,
                      write_all)


def add_parser(sub) -> None:
    p = add_command(sub, "simulate", __doc__)
    p.add_argument("--preset", choices=sorted(PRESETS), default="paper",
                   help="sensor and true parameters (paper: MODEL.md §6 as written)")
    p.add_argument("--noise", type=nonneg_float("--noise"), default=0.04, metavar="PX",
                   help="Gaussian centroid noise σ per frame and axis, px")
    p.add_argument("--points", type=positive_int("--points"), default=None, metavar="N",
                   help="turntable positions, spread evenly over the detector (default 197)")
    p.add_argument("--positions", metavar="CSV", default=None,
                   help="the turntable angles to simulate instead (theta1_deg,theta2_deg: "
                   "starcal plan's output); the preset's truth says where the star lands")
    p.add_argument("--frames", type=positive_int("--frames"), default=1, metavar="K",
                   help="frames per position (the CSV holds their mean)")
    p.add_argument("--frame-level", action="store_true",
                   help="write every frame with a position column instead of the means")
    p.add_argument("--camera-model", default="brown", choices=list(CAMERA_MODELS),
                   help="the true lens model (default brown, the preset's as MODEL.md gives "
                   "it); another model takes the preset's f in px, principal point, angles "
                   "and the distortion terms it shares with brown in pixel units")
    p.add_argument("--f", type=float, default=None, metavar="VALUE",
                   help="true focal length (brown: mm; another camera model: px; default the "
                   "preset's): a second session of a camera whose f moved (temperature)")
    for name in distortion_options():
        units = ", ".join(f"{m.name}: {m.units[name]}" for m in CAMERA_MODELS.values()
                          if name in m.distortion and m.name != "brown")
        p.add_argument(f"--{name}", type=float, default=None, metavar="VALUE",
                       help=f"true {name} of the camera model ({units}"
                       + ("; brown: MODEL.md's mm units" if name in
                          CAMERA_MODELS["brown"].distortion else "")
                       + "; default the preset's, else 0)")
    p.add_argument("--seed", type=nonneg_int("--seed"), default=None,
                   help="random seed (default: one drawn from fresh entropy, written in the "
                   "CSV and the truth)")
    p.add_argument("--temperatures", default=None, metavar="T1,T2,...",
                   help="one session per temperature (deg C), the sensor remounted each time: "
                   "-o is then a folder of session1.csv, session2.csv, ..., each with its "
                   "'# temperature_c: T' line")
    p.add_argument("--thermal-slope", default=None, metavar="NAME=VALUE,...",
                   help="with --temperatures: true slopes in the parameter's unit per deg C "
                   "(f in mm; a trailing ppm for parts per million of the value), e.g. "
                   "f=18.5ppm,u0=0.01 (default none)")
    p.add_argument("--remount-deg", type=nonneg_float("--remount-deg"), default=None,
                   metavar="DEG", help="with --temperatures: standard deviation of each "
                   "session's installation angles, deg (default 0.29, a sensor put back by "
                   "hand)")
    p.add_argument("--s-curve-px", type=nonneg_float("--s-curve-px"), default=0.0,
                   metavar="A", help="add the centroid's S-curve A sin(2 pi phi) per axis, phi "
                   "the sub-pixel phase (position mod 1, 0 at a pixel's centre), px (default 0)")
    p.add_argument("--extra-distortion-rms-px", type=nonneg_float("--extra-distortion-rms-px"),
                   default=0.0, metavar="PX", help="add a smooth distortion field the lens "
                   "model cannot express, of this RMS over the detector (both axes), px "
                   "(default 0)")
    p.add_argument("-o", "--output", required=True, metavar="CSV",
                   help="lab CSV to write (- for standard output; a folder with "
                   "--temperatures)")
    p.add_argument("--truth", metavar="JSON", help="also write the true parameters "
                   "(calibration JSON format; - for standard output)")
    p.set_defaults(run=run)


def distortion_options() -> list[str]:
    """Every registered model's distortion terms, once each (``--q3``, ``--k1``, ...)."""
    out: list[str] = []
    for m in CAMERA_MODELS.values():
        out += [n for n in m.distortion if n not in out]
    return out


def given_distortion(args) -> dict[str, float]:
    """The distortion options given, refused where the camera model has no such term."""
    from ..model.cameras import CAMERA_MODELS

    model = CAMERA_MODELS[args.camera_model]
    given = {n: getattr(args, n) for n in distortion_options() if getattr(args, n) is not None}
    wrong = [n for n in given if n not in model.distortion]
    if wrong:
        raise InputError(f"--{wrong[0]} is not a parameter of the {model.name} camera model "
                         f"({', '.join(model.names)})")
    return given


#: Memory of a frame's line of --frame-level CSV text (measured: about 300 bytes; a margin).
FRAME_LINE_BYTES = 320


def check_size(points: int, frames: int, frame_level: bool) -> None:
    """Refuse --points and --frames whose simulation would not fit in memory (exit 2)."""
    from ..lab.simulate import BYTES_PER_FRAME, BYTES_PER_POINT, check_memory

    per_frame = BYTES_PER_FRAME + (FRAME_LINE_BYTES if frame_level else 0)
    per = BYTES_PER_POINT + frames * per_frame
    if frames == 1:
        what, fits = f"--points {points}", lambda b: f"--points {b // per:,}"
    else:
        def fits(b: int) -> str:
            most = max(0, (b // points - BYTES_PER_POINT) // per_frame)
            return (f"--points {b // per:,} at --frames {frames}"
                    + (f", or --frames {most:,} at --points {points}" if most else ""))
        what = f"--points {points} --frames {frames}"
    what += " --frame-level" if frame_level else ""
    check_memory(what, points * per, f"about {BYTES_PER_POINT} bytes per position and "
                 f"{per_frame} per frame", fits)


def parse_slopes(text: str | None, values: dict[str, float]) -> dict[str, float]:
    """``--thermal-slope f=18.5ppm,u0=0.01``: slopes per deg C by name (ppm of the value)."""
    out: dict[str, float] = {}
    for item in filter(None, (t.strip() for t in (text or "").split(","))):
        name, eq, value = item.partition("=")
        name, value = name.strip(), value.strip()
        ppm = value.lower().endswith("ppm")
        try:
            v = float(value[:-3] if ppm else value)
        except ValueError:
            v = math.nan
        if not eq or name not in values or not math.isfinite(v):
            raise InputError(f"--thermal-slope {item!r}: expected NAME=VALUE with NAME a "
                             f"camera parameter ({', '.join(values)}) and VALUE a number per "
                             "deg C (or NUMBERppm)")
        out[name] = v * 1e-6 * values[name] if ppm else v
    return out


def _run_sessions(args) -> int:
    # --temperatures: one session file per temperature in the folder -o.
    from ..core.checks import resolve_seed
    from ..io.labcsv import format_lab_csv
    from ..lab.simulate import PRESETS
    from ..sessions.simulate import REMOUNT_SD_RAD, simulate_sessions

    for opt, bad in (("--positions", args.positions), ("--frame-level", args.frame_level),
                     ("--truth", args.truth)):
        if bad:
            raise InputError(f"{opt} does not go with --temperatures (one file per session)")
    if args.camera_model != "brown" or given_distortion(args):
        raise InputError("--temperatures simulates the brown model of the preset")
    temps = parse_temperatures("--temperatures", args.temperatures)
    if is_stdout(args.output):
        raise InputError("-o -: --temperatures writes one file per session; name a folder")
    values = {n: v for n, v in PRESETS[args.preset][1].items() if not n.startswith("phi")}
    slopes = parse_slopes(args.thermal_slope, values)
    seed = resolve_seed(args.seed)
    remount = REMOUNT_SD_RAD if args.remount_deg is None else math.radians(args.remount_deg)
    check_outputs({}, {}, folders={"-o": args.output})
    sim = simulate_sessions(temps, slopes=slopes, preset=args.preset,
                            n_points=args.points or 197, noise_px=args.noise,
                            n_frames=args.frames, remount_sd_rad=remount, seed=seed)
    out = make_folder("-o", args.output)
    command = (f"starcal simulate --preset {args.preset} --noise {args.noise:g} --points "
               f"{args.points or 197} --frames {args.frames} --temperatures {args.temperatures}"
               + (f" --thermal-slope {args.thermal_slope}" if args.thermal_slope else "")
               + f" --remount-deg {math.degrees(remount):g} --seed {seed}")
    texts = {}
    for s in sim.data.sessions:
        texts[str(out / f"{s.name}.csv")] = format_lab_csv(
            s.data, [command, f"temperature_c: {s.temperature_c:g}",
                     f"reference temperature {sim.reference_temperature_c:g} C; true slopes "
                     + (", ".join(f"{n} {v:.6g}/C" for n, v in slopes.items()) or "none")])
    write_all(texts, None)
    print(f"wrote {len(texts)} sessions of {len(sim.data.sessions[0].data)} positions to "
          f"{out}" + ("" if args.seed is not None else f" (seed {seed})"))
    return 0


def run(args) -> int:
    import numpy as np

    from ..calibration import Calibration
    from ..core.checks import resolve_seed
    from ..io.labcsv import format_frames_csv, format_lab_csv
    from ..lab.simulate import simulate
    from ..model.cameras import CAMERA_MODELS
    from ..model.parameters import EXTRINSIC

    if args.temperatures is not None:
        if args.s_curve_px or args.extra_distortion_rms_px:
            raise InputError("--s-curve-px and --extra-distortion-rms-px simulate one session; "
                             "leave them out with --temperatures")
        return _run_sessions(args)
    if args.thermal_slope is not None or args.remount_deg is not None:
        raise InputError("--thermal-slope and --remount-deg go with --temperatures")
    effects = {"s_curve_px": args.s_curve_px,
               "extra_distortion_rms_px": args.extra_distortion_rms_px}
    if args.positions and args.points is not None:
        raise InputError("--points and --positions both say where to measure; give one")
    check_outputs({"--positions": args.positions}, {"-o": args.output, "--truth": args.truth},
                  stdout=("-o", "--truth"))
    angles = None
    if args.positions:
        from ..io.labcsv import read_positions_csv

        angles = read_positions_csv(args.positions)
        args.points = len(angles[0])
    elif args.points is None:
        args.points = 197
    truth = given_distortion(args)
    if args.f is not None:
        if not (np.isfinite(args.f) and args.f > 0):
            raise InputError(f"--f must be a positive focal length, got {args.f!r}")
        truth = {"f": args.f, **truth}
    check_size(args.points, args.frames, args.frame_level)
    # Draw the seed here rather than leave it to numpy, so that the files can say which.
    seed = resolve_seed(args.seed)
    try:
        sim = simulate(args.preset, n_points=args.points, noise_px=args.noise,
                       n_frames=args.frames, seed=seed, angles=angles, truth=truth,
                       camera_model=args.camera_model, **effects)
    except InputError as e:
        if angles is None:
            raise
        raise InputError(f"--positions {args.positions}: {e}") from None
    if not (np.isfinite(sim.frames).all() and np.isfinite(sim.data.xy).all()):
        # numpy's overflow warning is silenced on the command line: say it plainly.
        raise InputError(f"--noise {args.noise:g} px: the noisy centroids are too large to "
                         "write as numbers (not finite); a centroid noise is a few px at most")
    where = (f"--positions {shlex.quote(args.positions)}" if args.positions
             else f"--points {args.points}")
    model = ("" if args.camera_model == "brown" else f" --camera-model {args.camera_model}")
    comments = [f"starcal simulate --preset {args.preset} --noise {args.noise:g} "
                f"{where} --frames {args.frames}{model}"
                + "".join(f" --{k} {v!r}" for k, v in truth.items()) + f" --seed {seed}"
                + (" --frame-level" if args.frame_level else "")
                + "".join(f" --{k.replace('_', '-')} {v:g}" for k, v in effects.items() if v)]
    texts = {args.output: (format_frames_csv(sim.data.theta1, sim.data.theta2, sim.frames,
                                             comments)
                           if args.frame_level else format_lab_csv(sim.data, comments))}
    if args.truth:
        # rms_px and converged as MODEL.md §8 lists them: the truth fits itself exactly.
        # A model other than brown says its units, as a calibration of it does.
        extra = ({} if args.camera_model == "brown" else
                 {"units": {**CAMERA_MODELS[args.camera_model].units,
                            **{n: "rad" for n in EXTRINSIC}}})
        texts[args.truth] = Calibration(
            sim.sensor, sim.truth.as_dict(), {},
            {"method": "simulation truth", "rms_px": 0.0, "n_points": len(sim.data),
             "converged": True, "noise_px": args.noise, "n_frames": args.frames,
             "seed": seed}, extra, camera_model=args.camera_model).to_json()
    with data_to_stdout(any(map(is_stdout, texts))) as out:
        write_all(texts, out)
        print(f"wrote {len(sim.data)} positions " + destinations(args.output, args.truth)
              + ("" if args.seed is not None else f" (seed {seed})"))
    return 0

