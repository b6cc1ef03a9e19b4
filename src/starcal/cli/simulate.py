"""``starcal simulate``: simulate a turntable session (lab CSV).

Simulate a turntable calibration session: stars spread evenly over the detector (or at the
turntable angles of a positions file from starcal plan, --positions), Gaussian centroid noise,
a seed.  The CSV's first comment is the command that regenerates it (with the seed drawn, where
none was given).
"""

from __future__ import annotations

import shlex

import numpy as np

from ..calibration import Calibration
from ..errors import InputError
from ..lab.simulate import BYTES_PER_FRAME, BYTES_PER_POINT, PRESETS, check_memory, simulate
from ..io.labcsv import format_frames_csv, format_lab_csv
from ._common import (add_command, check_outputs, data_to_stdout, destinations, is_stdout,
                      nonneg_float, nonneg_int, positive_int, write_all)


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
    p.add_argument("--seed", type=nonneg_int("--seed"), default=None,
                   help="random seed (default: one drawn from fresh entropy, written in the "
                   "CSV and the truth)")
    p.add_argument("-o", "--output", required=True, metavar="CSV",
                   help="lab CSV to write (- for standard output)")
    p.add_argument("--truth", metavar="JSON", help="also write the true parameters "
                   "(calibration JSON format; - for standard output)")
    p.set_defaults(run=run)


#: Memory of a frame's line of --frame-level CSV text (measured: about 300 bytes; a margin).
FRAME_LINE_BYTES = 320


def check_size(points: int, frames: int, frame_level: bool) -> None:
    """Refuse --points and --frames whose simulation would not fit in memory (exit 2)."""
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


def run(args) -> int:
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
    check_size(args.points, args.frames, args.frame_level)
    # Draw the seed here rather than leave it to numpy, so that the files can say which.
    seed = (args.seed if args.seed is not None
            else int(np.random.SeedSequence().generate_state(1)[0]))
    try:
        sim = simulate(args.preset, n_points=args.points, noise_px=args.noise,
                       n_frames=args.frames, seed=seed, angles=angles)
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
    comments = [f"starcal simulate --preset {args.preset} --noise {args.noise:g} "
                f"{where} --frames {args.frames} --seed {seed}"
                + (" --frame-level" if args.frame_level else "")]
    texts = {args.output: (format_frames_csv(sim.data.theta1, sim.data.theta2, sim.frames,
                                             comments)
                           if args.frame_level else format_lab_csv(sim.data, comments))}
    if args.truth:
        # rms_px and converged as MODEL.md §8 lists them: the truth fits itself exactly.
        texts[args.truth] = Calibration(
            sim.sensor, sim.truth.as_dict(), {},
            {"method": "simulation truth", "rms_px": 0.0, "n_points": len(sim.data),
             "converged": True, "noise_px": args.noise, "n_frames": args.frames,
             "seed": seed}).to_json()
    with data_to_stdout(any(map(is_stdout, texts))) as out:
        write_all(texts, out)
        print(f"wrote {len(sim.data)} positions " + destinations(args.output, args.truth)
              + ("" if args.seed is not None else f" (seed {seed})"))
    return 0

