"""No numpy RuntimeWarning (with its source path) before the one clear message.

Extreme but well-formed numbers (a pixel at 1e300, a noise of 1e300 px) used to make numpy
print ``.../camera.py:228: RuntimeWarning: overflow encountered in multiply`` before
starcal's own error.  The command line silences numpy's floating-point warnings and checks its
results itself; under ``python -W error`` (every warning an exception) the output is the same.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from starcal.cli import main


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("warn")
    assert main(["simulate", "--points", "60", "--seed", "3", "-o", str(d / "data.csv"),
                 "--truth", str(d / "truth.json")]) == 0
    (d / "far.csv").write_text("x_px,y_px\n1e300,1e300\n")
    return d


def _cases(d):
    return {
        "apply far pixel": (["apply", d / "truth.json", "--to-vectors", d / "far.csv"], 2,
                            "cannot be inverted"),
        "simulate overflowing noise": (["simulate", "--noise", "1e308", "--points", "10",
                                        "--frames", "3", "-o", d / "n.csv"], 2, "not finite"),
        "validate huge noise": (["validate", d / "truth.json", d / "data.csv", "--noise",
                                 "1e300"], 2, "from 1e-09 to 1e+06"),
        "calibrate tiny loss scale": (["calibrate", d / "data.csv", "--method", "lm", "--loss",
                                       "huber", "--loss-scale", "1e-300"], 3, "DID NOT CONVERGE"),
    }


CASES = ["apply far pixel", "simulate overflowing noise", "validate huge noise",
         "calibrate tiny loss scale"]


def _check(code, err, want_code, words):
    assert code == want_code, err
    assert "Warning" not in err and "Traceback" not in err and ".py:" not in err, err
    if words:
        assert len(err.strip().splitlines()) == 1 and words in err, err
    else:
        assert err == ""


@pytest.mark.parametrize("case", CASES)
def test_one_clean_line_in_process(case, files, capsys):
    argv, want, words = _cases(files)[case]
    capsys.readouterr()
    code = main([str(a) for a in argv])
    _check(code, capsys.readouterr().err, want, words)


@pytest.mark.parametrize("case", CASES)
def test_one_clean_line_with_python_W_error(case, files):
    argv, want, words = _cases(files)[case]
    r = subprocess.run([sys.executable, "-W", "error", "-m", "starcal", *map(str, argv)],
                       capture_output=True, text=True, timeout=300)
    _check(r.returncode, r.stderr, want, words)
