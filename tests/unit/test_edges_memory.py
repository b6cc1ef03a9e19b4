"""Size options bounded by memory: --points, --frames (simulate, demo), --trials, --workers.

A size whose estimated peak memory exceeds half of the memory available (``MemAvailable``,
lowered by a cgroup limit) is refused before anything is allocated: exit 2, one line saying
the estimate, the memory available and the largest size that fits.  The estimates are
checked against the real growth of the peak resident set (VmHWM, reset just before) of a
simulation, within [0.5, 1.0]: an upper bound that is not absurdly pessimistic.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time

import pytest

import starcal.lab.simulate as sim_mod
from starcal.cli import main
from starcal.cli import reproduce as reproduce_cli
from starcal.cli import simulate as simulate_cli
from starcal.cli.demo import BYTES_PER_POINT as DEMO_BYTES
from starcal.errors import InputError

GB = 10**9


def _refused(argv, capsys, *words):
    capsys.readouterr()
    t0 = time.perf_counter()
    code = main([str(a) for a in argv])
    took = time.perf_counter() - t0
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in err, (w, err)
    assert took < 5, f"refusing took {took:.1f} s: was something allocated first?"
    return err


@pytest.fixture
def one_gb(monkeypatch):
    """Pretend 1 GB is available: the budget is then 0.5 GB."""
    monkeypatch.setattr(sim_mod, "available_memory", lambda: 1 * GB)
    return GB // 2


# -- on this machine, whatever its size: sizes no machine has memory for ----------------------
@pytest.mark.parametrize("argv, words", [
    (["simulate", "--points", "1000000000000"], ["--points 1000000000000", "TB of memory",
                                                 "available here", "at most --points"]),
    (["simulate", "--points", "197", "--frames", "10000000000000"],
     ["--points 197 --frames 10000000000000", "at most", "--frames"]),
    (["simulate", "--points", "100000", "--frames", "100000000", "--frame-level"],
     ["--frame-level", "360 per frame"]),
    (["demo", "--points", "1000000000000"], ["--points 1000000000000", "at most --points"]),
    (["reproduce", "--trials", "10000000000"], ["--trials 10000000000", "kB per trial",
                                                "at most --trials"]),
    (["reproduce", "--workers", "10000000"], ["--workers 10000000", "MB per worker",
                                              "at most --workers"]),
])
def test_sizes_beyond_any_memory_are_refused(argv, words, tmp_path, capsys):
    out = {"simulate": ["-o", tmp_path / "s.csv"], "demo": ["--out", tmp_path / "d"],
           "reproduce": ["--out", tmp_path / "r"]}[argv[0]]
    _refused(argv + out, capsys, *words)
    assert list(tmp_path.iterdir()) == []


def test_library_simulate_refuses_before_allocating():
    t0 = time.perf_counter()
    with pytest.raises(InputError, match=r"^1000000000000 positions of 1 frame\(s\): would "
                                         r"need about 490 TB of memory"):
        sim_mod.simulate(n_points=10**12)
    assert time.perf_counter() - t0 < 1


def test_cv_is_bounded_by_the_positions(tmp_path, capsys):
    data = tmp_path / "d.csv"
    assert main(["simulate", "--points", "30", "--seed", "1", "-o", str(data)]) == 0
    _refused(["calibrate", data, "--cv", "1000000000"], capsys,
             "--cv 1000000000: K must be from 2 to 30")


# -- the arithmetic of the limit, with 1 GB available ------------------------------------------
def test_simulate_limit_is_the_budget_over_the_bytes_per_position(one_gb, capsys, tmp_path):
    per = sim_mod.BYTES_PER_POINT + sim_mod.BYTES_PER_FRAME
    most = one_gb // per
    simulate_cli.check_size(most, 1, False)  # fits exactly
    with pytest.raises(InputError) as e:
        simulate_cli.check_size(most + 1, 1, False)
    assert str(e.value) == (f"--points {most + 1}: would need about 500 MB of memory (about "
                            f"450 bytes per position and 40 per frame); starcal takes at most "
                            f"50% of the 1.0 GB available here, so at most --points {most:,}")
    _refused(["simulate", "--points", most + 1, "-o", tmp_path / "s.csv"], capsys,
             f"at most --points {most:,}")


def test_frames_limit_names_both_ways_out(one_gb):
    with pytest.raises(InputError) as e:
        simulate_cli.check_size(1000, 100000, True)
    per_frame = sim_mod.BYTES_PER_FRAME + simulate_cli.FRAME_LINE_BYTES
    frames = (one_gb // 1000 - sim_mod.BYTES_PER_POINT) // per_frame
    assert f"or --frames {frames:,} at --points 1000" in str(e.value)
    simulate_cli.check_size(1000, frames, True)


def test_demo_and_reproduce_limits(one_gb, tmp_path, capsys):
    most = one_gb // DEMO_BYTES
    _refused(["demo", "--points", most + 1, "--out", tmp_path / "d"], capsys,
             f"--points {most + 1}:", f"at most --points {most:,}")
    reproduce_cli.check_size(30, 2)  # the defaults fit easily
    most = (one_gb - 2 * reproduce_cli.BYTES_PER_WORKER) // reproduce_cli.BYTES_PER_TRIAL
    reproduce_cli.check_size(most, 2)
    _refused(["reproduce", "--trials", most + 1, "--workers", "2", "--out", tmp_path / "r"],
             capsys, f"at most --trials {most:,}")
    _refused(["reproduce", "--workers", "6", "--out", tmp_path / "r"], capsys,
             "at most --workers 5")
    # With Dask the workers are elsewhere: only the trials count here.
    reproduce_cli.check_size(one_gb // reproduce_cli.BYTES_PER_TRIAL, None)
    assert list(tmp_path.iterdir()) == []


def test_unknown_memory_checks_nothing(monkeypatch):
    monkeypatch.setattr(sim_mod, "available_memory", lambda: None)
    simulate_cli.check_size(10**12, 1, False)


def test_available_memory_is_plausible():
    avail = sim_mod.available_memory()
    if avail is None:
        pytest.skip("this system tells no available memory")
    assert 10**7 < avail < 10**15


# -- the estimates against the real peak --------------------------------------------------------
_PEAK = textwrap.dedent("""
    import sys
    from starcal.cli import _commands, main
    _commands()  # the imports (and any compiling) are not the simulation's
    # Nor what the command loads when it runs (the parsers import no science, issue 20.1; the
    # compiled kernels' runtime): a small run of it first.
    import contextlib, io, os  # noqa: E401
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        main([*sys.argv[1:sys.argv.index("--points") + 1], "20",
              *sys.argv[sys.argv.index("--points") + 2:sys.argv.index("-o")], "-o", os.devnull])

    def status(key):
        for line in open("/proc/self/status"):
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024

    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")  # reset the peak resident set (VmHWM) to the current one
    except OSError:
        print("skip 0")
        sys.exit()
    base = status("VmRSS")
    code = main(sys.argv[1:])
    print(code, status("VmHWM") - base)
""")


@pytest.mark.parametrize("points, frames, frame_level", [(300_000, 1, False),
                                                         (50_000, 10, True),
                                                         (50_000, 30, False)])
def test_estimate_bounds_the_real_peak(points, frames, frame_level, tmp_path):
    argv = ["simulate", "--points", str(points), "--frames", str(frames), "--seed", "1", "-o",
            str(tmp_path / "s.csv")] + (["--frame-level"] if frame_level else [])
    r = subprocess.run([sys.executable, "-c", _PEAK, *argv], capture_output=True, text=True,
                       timeout=300)
    code, grown = r.stdout.split()[-2:]
    if code == "skip":
        pytest.skip("no /proc/self/clear_refs to reset the peak resident set with")
    code, grown = int(code), int(grown)
    assert code == 0, r.stderr
    per_frame = sim_mod.BYTES_PER_FRAME + (simulate_cli.FRAME_LINE_BYTES if frame_level else 0)
    estimate = points * (sim_mod.BYTES_PER_POINT + frames * per_frame)
    assert 0.5 * estimate <= grown <= estimate, (grown, estimate)
