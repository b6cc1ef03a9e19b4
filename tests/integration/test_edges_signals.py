"""SIGTERM and SIGINT: worker processes end too, one line, exit 143 / 130, the folder honest.

Each test runs ``python -m starcal reproduce`` (reduced) in its own session, stops it at a known
moment with the test hook ``STARCAL_TEST_PAUSE=MOMENT:FLAGFILE`` (see
:func:`starcal.io.atomic.pause_point`) or, once, at whatever moment 30-trial run has reached,
and checks: exit code, the message, no traceback, no process of the run alive 2 s after the
exit, and the output folder either untouched, complete, or marked ``INCOMPLETE``.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

CODES = {signal.SIGTERM: 143, signal.SIGINT: 130}
WORDS = {signal.SIGTERM: "starcal: terminated", signal.SIGINT: "starcal: interrupted"}
#: A small run that still goes through the process pool: 6 data sets, one method, 2 workers.
SMALL = ["--trials", "1", "--experiments", "size", "--methods", "lm", "--workers", "2"]


def _children(pid: int) -> set[int]:
    """PIDs of every descendant of ``pid`` (psutil where installed, else /proc)."""
    try:
        import psutil
    except ImportError:
        psutil = None
    if psutil is not None:
        try:
            return {c.pid for c in psutil.Process(pid).children(recursive=True)}
        except psutil.NoSuchProcess:
            return set()
    parent: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            parent[int(d.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    found, todo = set(), [pid]
    while todo:
        p = todo.pop()
        kids = {c for c, pp in parent.items() if pp == p}
        todo += list(kids - found)
        found |= kids
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"  # a zombie has exited; only its exit status is left


class Run:
    """``python -m starcal reproduce ...`` in its own session (so killpg reaches only it)."""

    def __init__(self, args, tmp_path: Path, pause: str | None = None) -> None:
        self.flag = tmp_path / f"paused-{pause}"
        env = dict(os.environ)
        env.pop("STARCAL_TEST_PAUSE", None)
        if pause:
            env["STARCAL_TEST_PAUSE"] = f"{pause}:{self.flag}"
        self.err_path = tmp_path / "stderr.txt"
        self._err = open(self.err_path, "wb")
        self.proc = subprocess.Popen([sys.executable, "-m", "starcal", "reproduce", *args],
                                     stdout=subprocess.DEVNULL, stderr=self._err, env=env,
                                     start_new_session=True, cwd=tmp_path)
        self.kids: set[int] = set()

    def wait_for_flag(self, timeout: float = 120.0) -> None:
        t0 = time.monotonic()
        while not self.flag.exists():
            assert self.proc.poll() is None, self.stderr()
            assert time.monotonic() - t0 < timeout, "the run never reached its pause"
            time.sleep(0.02)
        self.kids |= _children(self.proc.pid)

    def wait_for_workers(self, n: int, timeout: float = 120.0) -> None:
        t0 = time.monotonic()
        while len(self.kids) < n:
            assert self.proc.poll() is None, self.stderr()
            assert time.monotonic() - t0 < timeout, "the workers never started"
            self.kids |= _children(self.proc.pid)
            time.sleep(0.05)

    def stop(self, sig: int, group: bool = False) -> tuple[int, float]:
        """Send ``sig`` (to the whole process group, as Ctrl-C does, if ``group``); return the
        exit code and the seconds from the signal to the exit."""
        self.kids |= _children(self.proc.pid)
        t0 = time.monotonic()
        if group:
            os.killpg(self.proc.pid, sig)
        else:
            self.proc.send_signal(sig)
        try:
            code = self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            raise AssertionError("the run did not exit within 30 s of the signal")
        finally:
            self._err.close()
        return code, time.monotonic() - t0

    def stderr(self) -> str:
        return self.err_path.read_text(encoding="utf-8", errors="replace")

    def check_ended(self, sig: int, code: int) -> None:
        """Exit code, one message line, no traceback, no process left 2 s later."""
        err = self.stderr()
        assert code == CODES[sig], err
        assert "Traceback" not in err, err
        # The progress bar's lines may come first; then exactly one line, the message.
        lines = [ln for ln in err.splitlines() if not (ln.startswith("[") and "data sets" in ln)]
        assert lines == [WORDS[sig]], err
        time.sleep(2.0)
        left = sorted(p for p in self.kids if _alive(p))
        assert not left, f"processes still running 2 s after the exit: {left}"


def _folder(path: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(path.iterdir())} if path.exists() else {}


def _old_run(out: Path) -> dict[str, bytes]:
    """A stand-in for an earlier run's complete folder, with a file that is not ours."""
    out.mkdir()
    for name in ("trials.csv", "summary.csv", "report.md", "report.html", "fig5_noise.png"):
        (out / name).write_text(f"old {name}")
    (out / "notes.txt").write_text("mine")
    return _folder(out)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_signal_during_the_trials_ends_the_workers(sig, tmp_path):
    out = tmp_path / "out"
    run = Run(SMALL + ["--out", str(out)], tmp_path, pause="trials")
    run.wait_for_flag()
    assert len(run.kids) >= 2, "the pool's workers should be running"  # and are recorded
    code, took = run.stop(sig)
    run.check_ended(sig, code)
    assert took < 10, took
    assert not out.exists() and [p.name for p in tmp_path.iterdir()
                                 if p.name.startswith(".")] == []


def test_ctrl_c_to_the_process_group_during_the_trials(tmp_path):
    # A terminal's Ctrl-C reaches the workers too: they ignore it and the parent ends them.
    out = tmp_path / "out"
    run = Run(SMALL + ["--out", str(out)], tmp_path, pause="trials")
    run.wait_for_flag()
    code, _ = run.stop(signal.SIGINT, group=True)
    run.check_ended(signal.SIGINT, code)
    assert not out.exists()


@pytest.mark.slow
def test_sigterm_in_the_middle_of_a_long_run(tmp_path):
    # No hook: a 30-trial run (a minute of work), stopped once its workers are busy.
    out = tmp_path / "out"
    run = Run(["--trials", "30", "--workers", "2", "--out", str(out)], tmp_path)
    run.wait_for_workers(2)
    time.sleep(1.0)
    code, took = run.stop(signal.SIGTERM)
    run.check_ended(signal.SIGTERM, code)
    assert took < 10, f"took {took:.2f} s to stop"  # about 0.1-0.3 s on an idle machine
    assert not out.exists()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_signal_while_writing_leaves_a_new_folder_absent(sig, tmp_path):
    out = tmp_path / "out"
    run = Run(SMALL + ["--out", str(out)], tmp_path, pause="write")
    run.wait_for_flag()
    code, _ = run.stop(sig)
    run.check_ended(sig, code)
    # Nothing new: no out folder, no temporary folder beside it.
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "paused-write", "stderr.txt"]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_signal_while_writing_leaves_an_old_folder_as_it_was(sig, tmp_path):
    out = tmp_path / "out"
    before = _old_run(out)
    run = Run(SMALL + ["--out", str(out)], tmp_path, pause="write")
    run.wait_for_flag()
    code, _ = run.stop(sig)
    run.check_ended(sig, code)
    assert _folder(out) == before  # the earlier run's files, whole; no .partial-* folder


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_signal_while_replacing_marks_the_folder_incomplete(sig, tmp_path):
    out = tmp_path / "out"
    _old_run(out)
    run = Run(SMALL + ["--out", str(out)], tmp_path, pause="commit")
    run.wait_for_flag()
    code, _ = run.stop(sig)
    run.check_ended(sig, code)
    files = _folder(out)
    assert "INCOMPLETE" in files and b"INCOMPLETE" in files["INCOMPLETE"]
    assert files["notes.txt"] == b"mine"
    assert not [n for n in files if n.startswith(".")]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_signal_during_the_command_imports(sig, tmp_path):
    run = Run(SMALL + ["--out", str(tmp_path / "out")], tmp_path, pause="imports")
    run.wait_for_flag()
    code, _ = run.stop(sig)
    run.check_ended(sig, code)
    assert not (tmp_path / "out").exists()


def test_rerun_replaces_stale_files_and_completes(tmp_path):
    # An earlier run's figure of an experiment not run now must go; a file not ours stays.
    out = tmp_path / "out"
    _old_run(out)
    (out / "INCOMPLETE").write_text("left by an interrupted run")
    r = subprocess.run([sys.executable, "-m", "starcal", "reproduce", *SMALL, "--out", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in out.iterdir()) == [
        "fig6_size.png", "model_error.png", "notes.txt", "report.html", "report.md",
        "summary.csv", "trials.csv"]
    assert (out / "notes.txt").read_text() == "mine"
    assert (out / "trials.csv").read_text().startswith("experiment,point")


@pytest.mark.slow
def test_a_killed_worker_ends_the_run_with_one_line(tmp_path):
    # Not a signal to starcal but to one of its workers (the OOM killer does this).
    out = tmp_path / "out"
    run = Run(["--trials", "30", "--workers", "2", "--out", str(out)], tmp_path)
    run.wait_for_workers(2)
    time.sleep(0.5)
    os.kill(min(run.kids), signal.SIGKILL)
    code = run.proc.wait(timeout=60)
    run._err.close()
    err = run.stderr()
    lines = [ln for ln in err.splitlines() if not (ln.startswith("[") and "data sets" in ln)]
    assert code == 1 and "Traceback" not in err, err
    assert lines == ["starcal: error: a worker process died (killed from outside, or by the "
                     "system when memory ran out); nothing was written: run again, perhaps "
                     "with fewer --workers"]
    time.sleep(2.0)
    assert not [p for p in run.kids if _alive(p)]
    assert not out.exists()


def test_out_file_that_cannot_be_replaced_is_refused_before_the_run(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    os.mkfifo(out / "trials.csv")
    r = subprocess.run([sys.executable, "-m", "starcal", "reproduce", *SMALL, "--out", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "data sets" not in r.stderr  # before the trials
    assert r.stderr == (f"starcal: error: --out {out}: cannot write {out / 'trials.csv'}: it is "
                        "a FIFO (named pipe), not a regular file; only regular files are "
                        "written\n")
    assert [p.name for p in out.iterdir()] == ["trials.csv"]


def test_rerun_writes_through_links_and_keeps_permission_bits(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    elsewhere = tmp_path / "www"
    elsewhere.mkdir()
    (elsewhere / "report.html").write_text("old")
    (out / "report.html").symlink_to(elsewhere / "report.html")
    (out / "summary.csv").write_text("old")
    os.chmod(out / "summary.csv", 0o640)
    r = subprocess.run([sys.executable, "-m", "starcal", "reproduce", *SMALL, "--out", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert (out / "report.html").is_symlink()
    assert (elsewhere / "report.html").read_text().startswith("<!DOCTYPE html>")
    assert os.stat(out / "summary.csv").st_mode & 0o777 == 0o640
    assert (out / "summary.csv").read_text().startswith("experiment,point")


@pytest.mark.parametrize("delay", [0.3, 0.6, 0.9, 1.2])
def test_ctrl_c_in_the_first_moments_is_one_line(delay, tmp_path):
    # The package loads its modules lazily, so the command installs its handlers before numpy,
    # scipy and numba are imported: Ctrl-C while they load ends like Ctrl-C anywhere else.  (The
    # later moments caught CPython re-raising SIGINT at exit, exit -2, before cli.entry ended
    # the process with os._exit.)
    p = subprocess.Popen([sys.executable, "-m", "starcal", "demo", "--points", "40", "--out",
                          str(tmp_path / "out")], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    time.sleep(delay)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    if p.returncode == 0:  # finished before the signal: nothing to judge
        pytest.skip("the command finished before the signal")
    assert p.returncode == 130, err
    assert "Traceback" not in err and err.strip().splitlines() == ["starcal: interrupted"]


def test_a_signal_printed_by_a_compiled_import_says_nothing(capsys, monkeypatch):
    # What failed once in CI, 0.3 s into ``demo``: the KeyboardInterrupt landed while a compiled
    # module ran numpy's import_array, whose PyErr_Print wrote it as a traceback.  Here the same
    # C call, made directly: silent for the signal's exception, a traceback for anything else.
    import ctypes

    from starcal import cli

    def printed(exc) -> str:
        # PyRun_SimpleString reports the exception with PyErr_Print, as import_array does.
        capsys.readouterr()
        ctypes.pythonapi.PyRun_SimpleString(f"raise {exc}".encode())
        return capsys.readouterr().err

    monkeypatch.setattr(cli, "_RECEIVED", [])
    seen = []  # what reached the hook beneath (pytest's own one would only warn)
    monkeypatch.setattr(sys, "unraisablehook", lambda u: seen.append(u.exc_type))
    beneath = sys.unraisablehook
    with cli._signals():
        assert "ValueError" in printed("ValueError")
        assert "KeyboardInterrupt" in printed("KeyboardInterrupt")  # no signal: not ours to hide
        cli._RECEIVED.append(signal.SIGINT)
        assert printed("KeyboardInterrupt") == ""
        assert printed("__import__('starcal.cli').cli.Terminated()") == ""
        assert "ValueError" in printed("ValueError")

        class Finalised:
            def __init__(self, exc):
                self.exc = exc

            def __del__(self):
                raise self.exc

        Finalised(KeyboardInterrupt())
        Finalised(ValueError("kept"))
        assert seen == [ValueError]
    assert sys.excepthook is sys.__excepthook__ and sys.unraisablehook is beneath


HANGING_SOLVER = """#!/bin/sh
[ "$1" = "--version" ] && { echo 0.93; exit 0; }
sleep 60 & echo $! > "$FAKE_PID"; wait
"""


def test_sighup_while_solving_leaves_no_temporary_folder(tmp_path):
    """Issue 21, item 6: SIGHUP (a closed terminal) killed ``calibrate-sky --images`` without
    cleanup, leaving ``CACHE/.IMAGE-*`` behind; now it ends as SIGTERM does: solve-field's
    process group killed, the folder removed, one line, exit 129."""
    import numpy as np
    import tifffile

    bin_dir, idx, cache = tmp_path / "bin", tmp_path / "index", tmp_path / "cache"
    bin_dir.mkdir()
    idx.mkdir()
    (idx / "index-tycho2-10.fits").write_bytes(b"")
    for name in ("solve-field", "query-starkd"):
        (bin_dir / name).write_text(HANGING_SOLVER)
        (bin_dir / name).chmod(0o755)
    rng = np.random.default_rng(0)
    for k in range(2):  # not blank (a blank frame is not solved), not the same pixels
        tifffile.imwrite(tmp_path / f"im{k}.tiff",
                         rng.integers(1000, 1100, (48, 64)).astype(np.uint16))
    env = dict(os.environ, PATH=f"{bin_dir}{os.pathsep}{os.environ['PATH']}",
               FAKE_PID=str(tmp_path / "pid"))
    env.pop("STARCAL_TEST_PAUSE", None)
    code = ("import sys; from pathlib import Path; import starcal.imaging.platesolve as PS; "
            f"PS.index_dirs = lambda: [Path({str(idx)!r})]; from starcal.cli import entry; "
            "entry()")
    proc = subprocess.Popen([sys.executable, "-c", code, "calibrate-sky", "--images",
                             tmp_path / "im0.tiff", tmp_path / "im1.tiff", "--cache", cache],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env,
                            start_new_session=True, cwd=tmp_path)
    deadline = time.monotonic() + 60
    while (not (tmp_path / "pid").exists() and proc.poll() is None
           and time.monotonic() < deadline):
        time.sleep(0.05)
    if not (tmp_path / "pid").exists():
        proc.kill()
        pytest.fail(f"the fake solve-field never started: {proc.communicate()[1].decode()}")
    assert [p for p in cache.iterdir() if p.name.startswith(".")]  # solving in its folder
    proc.send_signal(signal.SIGHUP)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 129, err
    assert err.decode().strip().splitlines()[-1] == "starcal: hung up"
    assert b"Traceback" not in err
    assert not [p for p in cache.iterdir() if p.name.startswith(".")]
    sleeper = int((tmp_path / "pid").read_text())
    deadline = time.monotonic() + 5
    while _alive(sleeper) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _alive(sleeper), "solve-field's child outlived the hang-up"
