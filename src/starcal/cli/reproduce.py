"""``starcal reproduce``: rerun the paper's experiments; figures and report.

Run the paper's experiments (noise sweep, data-size sweep, Table-2 style comparison, residual
map) and two beyond it (model error against its Cramér-Rao limit, success rate against the
initial-guess error) with every registered method; write PNG figures, trials.csv, summary.csv,
report.md and a self-contained report.html into DIR.  Results for a seed do not depend on
--workers or --dask.
"""

from __future__ import annotations

import sys
import time

from ..errors import InputError
from ._names import PAPER_METHODS as DEFAULT_METHODS
from ._common import ProgressBar, add_command, check_outputs, nonneg_int, positive_int, warn


def add_parser(sub) -> None:
    p = add_command(sub, "reproduce", __doc__)
    p.add_argument("--trials", type=positive_int("--trials"), default=30,
                   help="data sets per sweep point (default 30, as the paper)")
    p.add_argument("--seed", type=nonneg_int("--seed"), default=0,
                   help="seed of the whole run (default 0)")
    p.add_argument("--out", default="reproduce-output", metavar="DIR", help="output folder (default reproduce-output)")
    p.add_argument("--workers", type=positive_int("--workers"), default=None, metavar="N",
                   help="worker processes (default: the CPUs available; 1 runs in-process)")
    p.add_argument("--dask", default=None, metavar="ADDRESS",
                   help="run the trials on the Dask cluster at ADDRESS (tcp://host:8786); "
                   "needs pip install 'starcal[dask]'")
    p.add_argument("--methods", default=None, metavar="NAMES",
                   help=f"comma-separated methods (default {','.join(DEFAULT_METHODS)})")
    p.add_argument("--experiments", default=None, metavar="NAMES",
                   help="comma-separated subset of noise,size,table2,guess (default all)")
    p.set_defaults(run=run)


def _names(text: str | None, option: str) -> list[str] | None:
    if text is None:
        return None
    names = [s.strip() for s in text.split(",") if s.strip()]
    if not names:
        raise InputError(f"{option} {text!r}: expected comma-separated names")
    return names


#: Memory of a run in this process per trial of every experiment and method (rows, results
#: in transit, the CSV text and the report): measured about 300 kB, with a margin.
BYTES_PER_TRIAL = 400_000
#: Memory of a worker process of its own (forked: its pages are mostly shared with this one):
#: measured about 55 MB, with a margin.
BYTES_PER_WORKER = 100_000_000


def check_size(trials: int, workers: int | None) -> None:
    """Refuse --trials and --workers that would not fit in memory (exit 2); None: Dask."""
    from ..lab.simulate import check_memory

    pool = (workers or 0) * BYTES_PER_WORKER
    if workers:
        check_memory(f"--workers {workers}", pool, f"about {BYTES_PER_WORKER // 10**6} MB per "
                     "worker process", lambda b: f"--workers {b // BYTES_PER_WORKER:,}")
    check_memory(f"--trials {trials}", pool + trials * BYTES_PER_TRIAL,
                 f"about {BYTES_PER_TRIAL // 1000} kB per trial"
                 + (f" besides {workers} worker(s)" if workers else ""),
                 lambda b: f"--trials {max(0, b - pool) // BYTES_PER_TRIAL:,}")


def run(args) -> int:
    from ..experiments import EXPERIMENTS, default_workers, reproduce, resolve_methods
    from ..reports.experiments import check_folder, headline_check, write_outputs

    if args.trials < 1:
        raise InputError(f"--trials must be at least 1, got {args.trials}")
    workers = default_workers() if args.workers is None else args.workers
    if workers < 1:
        raise InputError(f"--workers must be at least 1, got {workers}")
    methods = resolve_methods(_names(args.methods, "--methods"))  # a typo: exit 2, now
    experiments = _names(args.experiments, "--experiments") or list(EXPERIMENTS)
    check_outputs({}, {}, folders={"--out": args.out})  # before the long run, not after it
    check_folder(args.out)
    check_size(args.trials, None if args.dask else workers)
    t0 = time.perf_counter()
    bar = ProgressBar()
    try:
        res = reproduce(args.trials, args.seed, methods=methods,
                        experiments=experiments, workers=workers, dask_address=args.dask,
                        progress=bar)
    finally:
        bar.close()
    for n in res.notes:
        print(f"note: {n}", file=sys.stderr)
    written = write_outputs(res, args.out)
    took = time.perf_counter() - t0
    where = f"Dask cluster {args.dask}" if args.dask else f"{workers} worker process(es)"
    print(f"ran {len(res.rows)} calibrations ({len(res.methods)} methods: "
          f"{', '.join(res.methods)}) on {where}")
    hc = headline_check(res)
    if hc["where"] is not None:
        e, x = hc["where"]
        ce, cx = hc["cv_where"]
        print(f"{res.headline}: worst distance from the floor over both sweeps "
              f"{hc['worst']:.2%} ({e} = {x:g}; sampling sd {hc['ratio_sd']:.2%}); "
              f"control-variate estimate of E[RMS]: worst {hc['cv_worst']:.2%} ({ce} = {cx:g}; "
              f"sd {hc['cv_ratio_sd']:.2%}) — "
              + {True: "within 2 % everywhere", False: "NOT within 2 % everywhere",
                 None: "not judged: too few trials for its sd"}[hc["cv_within"]])
    print(f"wrote {len(written)} files to {args.out}/ (report: {args.out}/report.html)")
    print(f"reproduce took {took:.1f} s (the trials {res.elapsed_s:.1f} s, the rest summary, "
          "figures and report)")
    fails = res.failures()
    if fails:
        warn(f"{len(fails)} calibration(s) raised an error and are left out of the means; "
             f"first: {fails[0]['method']}: {fails[0]['error']}")
    return 0
