"""Fleet scale: 10⁶ images × 20 stars from Parquet, fitted through a real ``dask scheduler`` and
two ``dask worker`` processes on localhost (started here as subprocesses, torn down at the end).

Prints the wall time of each stage, the workers' CPU time in the start and after it, the load
average, the peak memory (VmHWM) of the scheduler, each worker and
this client, and the answer beside the one-process fit of a 10⁵-image subset fitted both ways
(one process cannot hold 10⁶ images × 20 stars in the block path's arrays on this machine's
share) from the same start: the largest relative difference of the intrinsics and their stderr.

    PYTHONPATH=src python benchmarks/bench_fleet.py [--images 1000000] [--stars 20]
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RES = (1024, 768)
CHUNK = 50_000  # images per simulated file (one row group: one partition)


def _simulate(folder: Path, images: int, stars: int, seed: int, group: int) -> None:
    # In a child process, so that the client's peak memory is the fit's alone.
    code = f"""
import numpy as np
from dataclasses import replace
from starcal.sky.simulate import simulate_sky
from starcal.io.matches_parquet import write_matches_parquet
truth = None
for j, a in enumerate(range(0, {images}, {CHUNK})):
    k = min({CHUNK}, {images} - a)
    sim = simulate_sky(k, {stars}, 0.1, resolution={RES}, seed={seed} + j,
                       truth=truth)
    truth = {{n: sim.truth[n] for n in sim.truth.names}} if truth is None else truth
    m = sim.matches
    m = replace(m, names=tuple(f"c{{j:03d}}_{{n}}" for n in m.names), resolution_px={RES})
    write_matches_parquet(m, f"{folder}/part{{j:03d}}.parquet", images_per_group={group})
"""
    subprocess.run([sys.executable, "-c", code], check=True)


def _peak_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _cpu_s(pid: int) -> float:
    # user + system CPU time of a process, s (less sensitive than wall time to the machine's
    # other load).
    f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--images", type=int, default=1_000_000)
    ap.add_argument("--stars", type=int, default=20)
    ap.add_argument("--subset", type=int, default=100_000,
                    help="images fitted both ways (0: none)")
    ap.add_argument("--group", type=int, default=CHUNK,
                    help="images per row group: a partition of the distributed fit")
    ap.add_argument("--data", default=None, help="folder to keep the Parquet files in")
    args = ap.parse_args()
    from starcal.io.matches_parquet import read_matches_parquet
    from starcal.sky.fit import fit_from_start, model_free
    from starcal.workflows.fleet import fit_fleet

    free = model_free(("q1", "q2", "p1", "p2"))
    tmp = tempfile.TemporaryDirectory()
    data = Path(args.data or tmp.name) / "fleet"
    data.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    if not any(data.glob("*.parquet")):
        _simulate(data, args.images, args.stars, seed=7, group=args.group)
    print(f"data: {args.images} images x {args.stars} stars in {len(list(data.glob('*.parquet')))}"
          f" Parquet files of {args.group} images per row group, {sum(p.stat().st_size for p in data.glob('*.parquet')) / 1e6:.0f} MB"
          f" ({time.perf_counter() - t:.0f} s to simulate and write)")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    bin_ = Path(sys.executable).parent
    procs = {"scheduler": subprocess.Popen(
        [str(bin_ / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
         "--no-dashboard"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)}
    time.sleep(3)
    for w in (1, 2):
        procs[f"worker {w}"] = subprocess.Popen(
            [str(bin_ / "dask"), "worker", address, "--nthreads", "1", "--no-nanny",
             "--no-dashboard", "--memory-limit", "0"], env=env,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        from distributed import Client

        client = Client(address, timeout=30)
        client.wait_for_workers(2, timeout=60)
        workers = [p.pid for k, p in procs.items() if k.startswith("worker")]
        cpu = {"before": [_cpu_s(w) for w in workers]}

        def progress(line: str) -> None:
            print("  " + line)
            if line.startswith("start"):
                cpu["start"] = [_cpu_s(w) for w in workers]

        t = time.perf_counter()
        fit = fit_fleet([data], free, client=client, seed=1, progress=progress)
        wall = time.perf_counter() - t
        cpu["end"] = [_cpu_s(w) for w in workers]
        load = os.getloadavg()
        peaks = {k: _peak_mb(p.pid) for k, p in procs.items()}
        peaks["client"] = _peak_mb(os.getpid())
        print(f"\n{fit.n_images} images, {fit.n_stars} stars: {fit.message}, {fit.nit} iterations, "
              f"wall {wall:.1f} s (start {fit.timings['start_s']:.1f}, solve "
              f"{fit.timings['solve_s']:.1f}, covariance {fit.timings['covariance_s']:.1f})")
        for n in free:
            print(f"  {n:<4} {fit.parameters[n]:.10g} ± {fit.stderr[n]:.3g}")
        print("peak memory (VmHWM), MB: " + ", ".join(f"{k} {v:.0f}" for k, v in peaks.items()))
        c0, c1, c2 = (np.array(cpu[k]) for k in ("before", "start", "end"))
        print(f"workers' CPU time, s (summed over both): start {np.sum(c1 - c0):.1f}, solve and "
              f"covariance {np.sum(c2 - c1):.1f}; load average at the end "
              f"{load[0]:.2f}, {load[1]:.2f}, {load[2]:.2f}")
        fit.release()
        if args.subset <= 0:
            client.close()
            return
        # The subset fitted both ways, from the same start.
        sub = sorted(data.glob("*.parquet"))[: max(1, args.subset // CHUNK)]
        t = time.perf_counter()
        small = fit_fleet(sub, free, client=client, seed=1)
        t_dask = time.perf_counter() - t
        R0, _ = small.attitudes(start=True)
        m = read_matches_parquet(sub)
        t = time.perf_counter()
        one = fit_from_start(m, RES, free, small.f_start, R0, check=False)
        t_one = time.perf_counter() - t
        v = np.array([one.params[n] for n in free])
        s = np.array([one.stderr[n] for n in free])
        dx = np.max(np.abs(small.x - v) / np.abs(v))
        ds = np.max(np.abs(np.array([small.stderr[n] for n in free]) - s) / s)
        print(f"\n{small.n_images} images both ways: dask {t_dask:.1f} s (start included), one "
              f"process {t_one:.1f} s (fit and covariance from the same start); largest "
              f"relative difference: intrinsics {dx:.2e}, stderr {ds:.2e}; iterations "
              f"{small.nit} and {one.nit}")
        client.close()
    finally:
        for p in procs.values():
            p.terminate()
        for p in procs.values():
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        tmp.cleanup()


if __name__ == "__main__":
    main()
