"""The fleet fit's start and evaluations on one partition, in one process (quick to iterate on):
each piece the way it was and the way it is now, medians of ``--repeat`` runs in one run, and
optionally the profile of the whole start (:func:`starcal.workflows.fleet.open_part`).

    PYTHONPATH=src python benchmarks/bench_fleet_start.py [--images 50000] [--stars 20]
        [--repeat 3] [--profile]

Pieces: the duplicate check (k-d trees, as it was, against sorting,
:func:`starcal.sky.data.check_duplicates`); the names' numbers (a Python
dict over the rows against arrow's dictionary encoding); the images' times (each row parsed
against each distinct text); every image's pinhole start
(:func:`starcal.sky.init.initialise`, now only: its NumPy rows are gone);
the whole start task; one evaluation of the fit re-reading the partition against one from the
worker's cache (:mod:`starcal.workflows.partition_cache`).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

RES = (1024, 768)


def _median_s(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def _k_d_trees(m):
    # The duplicate check as it was (one k-d tree per kind), for the "before" column.
    import math

    from scipy.spatial import cKDTree

    from starcal.sky.data import DUPLICATE_PIXEL_PX, DUPLICATE_SKY_DEG

    for pts, tol in ((m.catalogue_directions, math.radians(DUPLICATE_SKY_DEG)),
                     (m.xy, DUPLICATE_PIXEL_PX)):
        cKDTree(np.column_stack([pts, m.image * (4.0 * tol)])).query_pairs(
            tol, output_type="ndarray")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--images", type=int, default=50_000)
    ap.add_argument("--stars", type=int, default=20)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--profile", action="store_true", help="print open_part's profile")
    args = ap.parse_args()
    import pyarrow.parquet as pq

    from starcal.io.matches_parquet import partitions, read_partition, write_matches_parquet
    from starcal.sky.data import check_duplicates
    from starcal.sky.init import initialise
    from starcal.sky.simulate import simulate_sky
    from starcal.workflows.fleet import FleetSpec, _evaluate, open_part
    from starcal.workflows.partition_cache import CACHE

    tmp = tempfile.TemporaryDirectory()
    path = Path(tmp.name) / "p.parquet"
    sim = simulate_sky(args.images, args.stars, 0.1, resolution=RES, seed=7)
    m = replace(sim.matches, names=tuple(f"c000_{n}" for n in sim.matches.names),
                resolution_px=RES)
    write_matches_parquet(m, path, images_per_group=args.images)
    where = partitions([path])[0]
    free = ("f", "u0", "v0", "q1", "q2", "p1", "p2")
    spec0 = FleetSpec(None, free, 0.0, "brown")
    open_part(where, spec0, len(free), None, 1)  # compiled kernels loaded
    m = read_partition(*where)
    print(f"one partition: {m.n_images} images x {args.stars} stars ({len(m)} rows); medians "
          f"of {args.repeat}, s")

    rows = []
    rows.append(("duplicate check", _median_s(lambda: _k_d_trees(m), args.repeat),
                 _median_s(lambda: check_duplicates(m), args.repeat)))
    col = pq.read_table(path, columns=["image"]).column("image").combine_chunks()

    def by_dict():
        names: dict[str, int] = {}
        img = col.to_pylist()
        np.fromiter(map(names.setdefault, img, iter(lambda: len(names), None)),
                    dtype=np.int64, count=len(img))

    def by_arrow():
        codes = col.dictionary_encode()
        np.asarray(codes.indices, dtype=np.int64), codes.dictionary.to_pylist()

    rows.append(("names' numbers", _median_s(by_dict, args.repeat),
                 _median_s(by_arrow, args.repeat)))
    # one time per image, on each of its rows: the CSV reader's loop against one parse per text
    import pyarrow as pa

    from starcal.io.matches_csv import _image_times
    from starcal.io.matches_parquet import _times_per_image

    texts = [f"2021-03-{1 + k % 28:02d}T{k % 24:02d}:{k % 60:02d}:{k % 59:02d}Z"
             for k in range(m.n_images)]
    cells = [texts[k] for k in m.image]
    first = np.searchsorted(m.image, np.arange(m.n_images))  # rows sorted by image
    label = lambda i: f"file, row {i + 1}"  # noqa: E731
    arrow = pa.array(cells, pa.large_string())
    rows.append(("times per image",
                 _median_s(lambda: _image_times(cells, m.image, list(m.names), label),
                           args.repeat),
                 _median_s(lambda: _times_per_image(arrow, m.image, first, m.names, label),
                           args.repeat)))
    part = open_part(where, spec0, len(free), None, 1, fit_id="bench")
    spec = FleetSpec(RES, free, float(np.median(part.info["f_images"])), "brown")
    x = spec.parameters().pack()
    uncached = replace(part, fit_id="")
    _evaluate(part, spec, x)  # into the cache
    rows.append(("one evaluation", _median_s(lambda: _evaluate(uncached, spec, x), args.repeat),
                 _median_s(lambda: _evaluate(part, spec, x), args.repeat)))
    print(f"{'':<18} {'before':>8} {'now':>8} {'ratio':>6}")
    for name, a, b in rows:
        print(f"{name:<18} {a:8.3f} {b:8.3f} {a / b:6.1f}")
    # (The pinhole start's NumPy rows are gone, replaced by the compiled pass: "now" only.)
    print(f"{'pinhole start':<18} {'':>8} "
          f"{_median_s(lambda: initialise(m, RES, seed=1), args.repeat):8.3f}")
    t = _median_s(lambda: open_part(where, spec0, len(free), None, 1), args.repeat)
    print(f"the start task (open_part, now): {t:.3f} s; the cached problem "
          f"{CACHE.used_bytes / 1e6:.0f} MB")
    if args.profile:
        pr = cProfile.Profile()
        pr.enable()
        open_part(where, spec0, len(free), None, 1)
        pr.disable()
        out = io.StringIO()
        pstats.Stats(pr, stream=out).sort_stats("cumulative").print_stats(18)
        print(out.getvalue())
    tmp.cleanup()


if __name__ == "__main__":
    main()
