"""``starcal demo``: simulate the paper's set-up and calibrate it.

Simulate the paper's set-up (MODEL.md §6), calibrate it, print the parameters with
uncertainties beside the truth and the RMS beside the statistical floor, and write a residual
plot.
"""

from __future__ import annotations

from ._names import METHODS
from ._common import (add_command, check_outputs, make_folder, nonneg_float, nonneg_int,
                      positive_int, warn)


def add_parser(sub) -> None:
    p = add_command(sub, "demo", __doc__)
    p.add_argument("--noise", type=nonneg_float("--noise"), default=0.04, metavar="PX",
                   help="centroid σ, px")
    p.add_argument("--points", type=positive_int("--points"), default=197,
                   help="turntable positions")
    p.add_argument("--seed", type=nonneg_int("--seed"), default=1, help="random seed")
    p.add_argument("--method", choices=list(METHODS), default=next(iter(METHODS)),
                   help="calibration method")
    p.add_argument("--out", default="demo-output", metavar="DIR",
                   help="folder for the residual plot")
    p.set_defaults(run=run)


#: Memory of the demo per position: the simulation and a calibration of it (Jacobian, the
#: whale population's residuals); measured 1.3-1.5 kB (the slope from 30,000 to 300,000
#: positions), with a margin.
BYTES_PER_POINT = 2000


def run(args) -> int:
    from ..lab.fit import calibrate
    from ..lab.simulate import check_memory, simulate
    from ..metrics import statistical_floor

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
        print(f"RMS {res.rms_px:.5f} px beside the statistical floor σ·sqrt((2N−P)/N) = "
              f"{fl:.5f} px (ratio {res.rms_px / fl:.4f})")
    for a, b, c in res.strongly_correlated():
        print(f"note: {a} and {b} are strongly correlated ({c:+.3f})")
    out = make_folder("--out", args.out)
    from ..plots import residual_map

    png = out / "residuals.png"
    residual_map(png, sim.data.xy, res.residuals, sim.sensor.resolution_px,
                 title=f"Residuals, {res.method}, σ = {args.noise:g} px", rms=res.rms_px)
    print(f"wrote {png}")
    if not res.success:
        warn(f"the calibration DID NOT CONVERGE: {res.message}")
        return 3
    return 0
