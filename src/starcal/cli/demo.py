"""``starcal demo``: simulate the paper's set-up, calibrate it, compare with the truth."""

from __future__ import annotations

from ..calibrate import calibrate
from ..data.simulate import check_memory, simulate
from ..metrics import statistical_floor
from ..solvers import SOLVERS
from ._common import (HelpFormatter, check_outputs, make_folder, nonneg_float, nonneg_int,
                      positive_int, warn)


def add_parser(sub) -> None:
    p = sub.add_parser("demo", help="simulate the paper's set-up and calibrate it",
                       description="Simulate the paper's set-up (MODEL.md §6), calibrate it, "
                       "print the parameters with uncertainties beside the truth and the RMS "
                       "beside the statistical floor, and write a residual plot.",
                       formatter_class=HelpFormatter)
    p.add_argument("--noise", type=nonneg_float("--noise"), default=0.04, metavar="PX",
                   help="centroid σ, px")
    p.add_argument("--points", type=positive_int("--points"), default=197,
                   help="turntable positions")
    p.add_argument("--seed", type=nonneg_int("--seed"), default=1, help="random seed")
    p.add_argument("--method", choices=sorted(SOLVERS), default=_default_method(),
                   help="calibration method")
    p.add_argument("--out", default="demo-output", metavar="DIR",
                   help="folder for the residual plot")
    p.set_defaults(run=run)


def _default_method() -> str:
    return "woa-lm" if "woa-lm" in SOLVERS else "lm"


#: Memory of the demo per position: the simulation and a calibration of it (Jacobian, the
#: whale population's residuals); measured 1.3-1.5 kB (the slope from 30,000 to 300,000
#: positions), with a margin.
BYTES_PER_POINT = 2000


def run(args) -> int:
    check_outputs({}, {}, folders={"--out": args.out})  # checked now, created after the fit
    check_memory(f"--points {args.points}", args.points * BYTES_PER_POINT,
                 f"about {BYTES_PER_POINT} bytes per position",
                 lambda b: f"--points {b // BYTES_PER_POINT:,}")
    sim = simulate("paper", n_points=args.points, noise_px=args.noise, seed=args.seed)
    res = calibrate(sim.data, args.method, sensor=sim.sensor, seed=args.seed)
    print(f"Simulated the paper's sensor: {len(sim.data)} positions, centroid noise "
          f"σ = {args.noise:g} px, seed {args.seed}.\n")
    print(res.table(sim.truth.as_dict()))
    print()
    print(res.summary())
    if args.noise > 0:
        fl = statistical_floor(args.noise, res.n_points, res.n_free)
        print(f"RMS {res.rms:.5f} px beside the statistical floor σ·sqrt((2N−P)/N) = "
              f"{fl:.5f} px (ratio {res.rms / fl:.4f})")
    for a, b, c in res.strongly_correlated():
        print(f"note: {a} and {b} are strongly correlated ({c:+.3f})")
    out = make_folder("--out", args.out)
    from ..plots import residual_map

    png = out / "residuals.png"
    residual_map(png, sim.data.xy, res.residuals, sim.sensor.resolution_px,
                 title=f"Residuals, {res.method}, σ = {args.noise:g} px", rms=res.rms)
    print(f"wrote {png}")
    if not res.success:
        warn(f"the calibration DID NOT CONVERGE: {res.message}")
        return 3
    return 0
