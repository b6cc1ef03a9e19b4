"""``starcal simulate``: write a simulated turntable session as lab CSV."""

from __future__ import annotations


from ..calibration import Calibration
from ..data.simulate import PRESETS, simulate
from ..io.atomic import write_text
from ..io.labcsv import format_frames_csv, write_lab_csv

from ._common import HelpFormatter


def add_parser(sub) -> None:
    p = sub.add_parser("simulate", help="simulate a turntable session (lab CSV)",
                       description="Simulate a turntable calibration session: stars spread "
                       "evenly over the detector, Gaussian centroid noise, a seed.",
                       formatter_class=HelpFormatter)
    p.add_argument("--preset", choices=sorted(PRESETS), default="paper",
                   help="sensor and true parameters (paper: MODEL.md §6 as written)")
    p.add_argument("--noise", type=float, default=0.04, metavar="PX",
                   help="Gaussian centroid noise σ per frame and axis, px")
    p.add_argument("--points", type=int, default=197, metavar="N",
                   help="turntable positions, spread evenly over the detector")
    p.add_argument("--frames", type=int, default=1, metavar="K",
                   help="frames per position (the CSV holds their mean)")
    p.add_argument("--frame-level", action="store_true",
                   help="write every frame with a position column instead of the means")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: fresh entropy)")
    p.add_argument("-o", "--output", required=True, metavar="CSV", help="lab CSV to write")
    p.add_argument("--truth", metavar="JSON", help="also write the true parameters "
                   "(calibration JSON format)")
    p.set_defaults(run=run)


def run(args) -> int:
    from ..errors import InputError

    if args.points < 1:
        raise InputError(f"--points must be at least 1, got {args.points}")
    if args.noise < 0:
        raise InputError(f"--noise must be >= 0 px, got {args.noise:g}")
    sim = simulate(args.preset, n_points=args.points, noise_px=args.noise,
                   n_frames=args.frames, seed=args.seed)
    comments = [f"starcal simulate --preset {args.preset} --noise {args.noise:g} "
                f"--points {args.points} --frames {args.frames} --seed {args.seed}"]
    if args.frame_level:
        write_text(args.output, format_frames_csv(sim.data.theta1, sim.data.theta2,
                                                  sim.frames, comments))
    else:
        write_lab_csv(args.output, sim.data, comments)
    if args.truth:
        Calibration(sim.sensor, sim.truth.as_dict(), {},
                    {"method": "simulation truth", "noise_px": args.noise,
                     "n_points": args.points, "seed": args.seed}).save(args.truth)
    print(f"wrote {len(sim.data)} positions to {args.output}"
          + (f" and the truth to {args.truth}" if args.truth else ""))
    return 0
