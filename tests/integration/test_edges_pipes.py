"""Standard output that goes away: a closed pipe (``| head -1``) or a full disk (``> /dev/full``).

Promised (README, "Outputs and signals"): a broken pipe ends the command quietly, no message, exit
141 (128 + SIGPIPE, what a shell shows for a Unix tool killed by SIGPIPE); any other failed
write to standard output is one line on stderr and exit 2, like a failed ``-o`` file; never a
traceback, never a temporary file left.
"""

from __future__ import annotations

import io
import os
import subprocess
import sys
from pathlib import Path

import pytest

from starcal.cli import main


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("pipes")
    assert main(["simulate", "--points", "60", "--seed", "3", "-o", str(d / "data.csv"),
                 "--truth", str(d / "truth.json")]) == 0
    rows = "\n".join(f"{x},{y}" for x in range(0, 1000, 10) for y in range(0, 1000, 50))
    (d / "px.csv").write_text("x_px,y_px\n" + rows + "\n")  # 2000 rows: ~130 kB of output
    from starcal.io.matches_csv import format_matches_csv
    from starcal.sky.simulate import simulate_sky

    (d / "m.csv").write_text(format_matches_csv(simulate_sky(n_images=3, stars_per_image=20,
                                                             noise_px=0.1, seed=5).matches))
    return d


def _commands(d: Path) -> dict[str, list[str]]:
    return {
        "calibrate": ["calibrate", str(d / "data.csv"), "--method", "lm", "-o", "c.json"],
        "calibrate -o -": ["calibrate", str(d / "data.csv"), "--method", "lm", "-o", "-"],
        "calibrate-sky": ["calibrate-sky", str(d / "m.csv"), "--resolution", "1024x1024",
                          "--model", "q1", "-o", "k.json"],
        "apply": ["apply", str(d / "truth.json"), "--to-vectors", str(d / "px.csv")],
        "simulate -o -": ["simulate", "--points", "30", "--seed", "1", "-o", "-"],
        "--help": ["--help"],
    }


def _starcal(argv, cwd, stdout):
    return subprocess.run([sys.executable, "-m", "starcal", *argv], stdout=stdout,
                          stderr=subprocess.PIPE, text=True, cwd=cwd, timeout=300)


@pytest.mark.parametrize("which", ["calibrate", "calibrate -o -", "calibrate-sky", "apply",
                                   "simulate -o -", "--help"])
def test_closed_pipe_ends_quietly(which, files, tmp_path):
    # The reader is gone before the first byte (like "| true"): every write must fail.
    r, w = os.pipe()
    os.close(r)
    try:
        res = _starcal(_commands(files)[which], tmp_path, w)
    finally:
        os.close(w)
    assert res.returncode == 141, res.stderr
    if "-o -" in which:  # the table and "wrote" lines go to stderr then, by design
        assert "Traceback" not in res.stderr and "Exception" not in res.stderr, res.stderr
        assert "error" not in res.stderr
    else:
        assert res.stderr == "", res.stderr  # no traceback, no "Exception ignored" at exit
    # The command stopped at its first write: no output file, no temporary file either.
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("argv", [["simulate", "--points", "100000", "--seed", "1", "-o", "-"],
                                  ["apply", "truth.json", "--to-vectors", "px.csv"]])
def test_a_reader_that_stops_early_is_never_a_silent_cut(argv, files, tmp_path):
    # The reader takes 100 bytes and closes: larger than a pipe's 64 KiB, the output must fail
    # (exit 141), not end "successfully" with most of it lost (a text stream ignores a short
    # write of a large piece; starcal writes in pieces that a pipe takes whole).
    argv = [str(files / a) if a in ("truth.json", "px.csv") else a for a in argv]
    if argv[0] == "apply":  # 100 000 pixels: several MB of vectors
        big = tmp_path / "big.csv"
        big.write_text("x_px,y_px\n" + "\n".join(f"{i % 1000},{i // 1000}"
                                                   for i in range(100_000)) + "\n")
        argv[-1] = str(big)
    p = subprocess.Popen([sys.executable, "-m", "starcal", *argv], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, cwd=tmp_path)
    head = p.stdout.read(100)
    p.stdout.close()
    err = p.stderr.read().decode()
    p.wait(timeout=300)
    assert len(head) == 100
    assert p.returncode == 141, err
    assert "Traceback" not in err and "wrote" not in err


def test_head_one_in_a_shell(files, tmp_path):
    # The user's own case: output read by head -1; pipefail shows starcal's code.  Whether the
    # write fails depends on timing (the pipe may take the whole output before head exits:
    # exit 0, correctly); test_closed_pipe_ends_quietly is the deterministic version.
    cmd = (f"set -o pipefail; {sys.executable} -m starcal apply {files / 'truth.json'} "
           f"--to-vectors {files / 'px.csv'} | head -1")
    res = subprocess.run(["bash", "-c", cmd], capture_output=True, text=True, cwd=tmp_path,
                         timeout=300)
    assert res.stdout == "v1,v2,v3\n"
    assert res.returncode in (0, 141) and res.stderr == "", res.stderr


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="no /dev/full on this system")
@pytest.mark.parametrize("which", ["calibrate", "calibrate -o -", "calibrate-sky", "apply",
                                   "simulate -o -", "--help"])
def test_full_disk_behind_stdout_is_one_line_exit_2(which, files, tmp_path):
    with open("/dev/full", "w") as full:
        res = _starcal(_commands(files)[which], tmp_path, full)
    assert res.returncode == 2, res.stderr
    last = "starcal: error: cannot write to standard output: No space left on device\n"
    if "-o -" in which:  # the messages were on stderr before the data failed
        assert res.stderr.endswith(last) and res.stderr.count("error") == 1, res.stderr
        assert "Traceback" not in res.stderr
    else:
        assert res.stderr == last, res.stderr
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


class _Broken(io.StringIO):
    def __init__(self, error):
        super().__init__()
        self.error = error

    def write(self, s):
        raise self.error


def test_main_in_process_broken_pipe_and_full_disk(files, monkeypatch, capsys):
    argv = ["apply", str(files / "truth.json"), "--to-vectors", str(files / "px.csv")]
    monkeypatch.setattr(sys, "stdout", _Broken(BrokenPipeError(32, "Broken pipe")))
    assert main(argv) == 141
    assert capsys.readouterr().err == ""
    monkeypatch.setattr(sys, "stdout", _Broken(OSError(28, "No space left on device")))
    assert main(argv) == 2
    assert capsys.readouterr().err == ("starcal: error: cannot write to standard output: No "
                                       "space left on device\n")


def test_stderr_gone_too_still_no_traceback(files, tmp_path):
    # Both streams closed: nothing can be said, but the exit code still tells.
    r, w = os.pipe()
    os.close(r)
    try:
        res = subprocess.run([sys.executable, "-m", "starcal", *_commands(files)["apply"]],
                             stdout=w, stderr=w, cwd=tmp_path, timeout=300)
    finally:
        os.close(w)
    assert res.returncode == 141
