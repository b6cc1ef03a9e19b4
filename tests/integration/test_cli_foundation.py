"""The CLI of the foundation: simulate -> calibrate, and every bad input of issue 2.

Each bad input must give exit code 2, one line on stderr naming the file/row/option and the
problem, no traceback, and no output file.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from starcal.cli import main
from starcal.lab.simulate import simulate
from starcal.io.labcsv import format_lab_csv


@pytest.fixture(scope="module")
def good_csv(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    path = d / "data.csv"
    assert main(["simulate", "--preset", "paper", "--noise", "0.04", "--points", "197",
                 "--seed", "1", "-o", str(path), "--truth", str(d / "truth.json")]) == 0
    return path


def test_simulate_then_calibrate(good_csv, tmp_path, capsys):
    out = tmp_path / "calib.json"
    png = tmp_path / "res.png"
    code = main(["calibrate", str(good_csv), "--method", "lm", "-o", str(out), "--plot", str(png),
                 "--truth", str(good_csv.parent / "truth.json"), "--noise", "0.04"])
    text = capsys.readouterr().out
    assert code == 0
    assert "±" in text or "stderr" in text
    assert "statistical floor" in text
    d = json.loads(out.read_text())
    assert d["format"] == "starcal.calibration/1"
    assert d["fit"]["converged"] is True and d["fit"]["n_points"] == 197
    assert set(d["stderr"]) == {"f", "u0", "v0", "q1", "q2", "p1", "p2", "phi1", "phi2", "phi3"}
    assert abs(d["parameters"]["f"] - 35.042) < 5 * d["stderr"]["f"]
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"


def _rows(csv: Path) -> list[str]:
    return csv.read_text().splitlines()


def _write(tmp_path, lines):
    p = tmp_path / "bad.csv"
    p.write_text("\n".join(lines) + "\n")
    return p


def _bad_cases(good: list[str]):
    header = [l for l in good if not l.startswith("#")][0]
    body = [l for l in good if not l.startswith("#")][1:]
    cases = {
        "missing column": ([header.replace(",y_px", "")] + [",".join(r.split(",")[:3]) for r in body],
                           ["missing column", "y_px"]),
        "misspelt column": ([header.replace("theta1_deg", "theta_1deg")] + body,
                            ["theta_1deg", "did you mean 'theta"]),
        "non-numeric cell": ([header] + body[:5] + [body[5].replace(body[5].split(",")[2], "12,5x", 1).replace("12,5x", "abc")] + body[6:],
                             ["line", "'abc' is not a number"]),
        "nan": ([header] + body[:3] + [",".join(body[3].split(",")[:2] + ["nan"] + body[3].split(",")[3:])] + body[4:],
                ["line", "not a finite number"]),
        "inf": ([header] + body[:3] + [",".join(body[3].split(",")[:3] + ["inf"] + body[3].split(",")[4:])] + body[4:],
                ["line", "not a finite number"]),
        "duplicate position": ([header] + body + [body[10]], ["duplicate turntable position", "line"]),
        "too few points": ([header] + body[:4], ["too few", "10 free parameters"]),
        "short row": ([header] + body[:3] + [",".join(body[3].split(",")[:3])] + body[4:],
                      ["line", "fields, expected"]),
        "empty": ([], ["empty file"]),
        "header only": ([header], ["no data rows"]),
    }
    return cases


@pytest.mark.parametrize("case", ["missing column", "misspelt column", "non-numeric cell", "nan",
                                  "inf", "duplicate position", "too few points", "short row",
                                  "empty", "header only"])
def test_bad_csv(case, good_csv, tmp_path, capsys):
    lines, expected = _bad_cases(_rows(good_csv))[case]
    bad = _write(tmp_path, lines)
    out = tmp_path / "calib.json"
    code = main(["calibrate", str(bad), "-o", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1, err
    assert str(bad) in err
    for e in expected:
        assert e in err, (e, err)
    assert not out.exists()
    assert list(tmp_path.iterdir()) == [bad]  # nothing half-written either


def _csv_for(tmp_path, theta1_deg, theta2_deg, x, y):
    from starcal.lab.data import LabData

    d = LabData(np.radians(theta1_deg), np.radians(theta2_deg), np.asarray(x, float),
                np.asarray(y, float))
    p = tmp_path / "geom.csv"
    p.write_text(format_lab_csv(d))
    return p


def test_points_behind_the_sensor(tmp_path, capsys):
    sim = simulate("paper", n_points=40, noise_px=0.0, seed=0)
    t1 = np.degrees(sim.data.theta1)
    t1[7] = 120.0
    p = _csv_for(tmp_path, t1, np.degrees(sim.data.theta2), sim.data.x, sim.data.y)
    assert main(["calibrate", str(p), "-o", str(tmp_path / "c.json")]) == 2
    err = capsys.readouterr().err
    assert "line 9" in err and "behind the sensor" in err  # header is line 1, row 7 is line 9
    assert not (tmp_path / "c.json").exists()


def test_points_far_off_the_detector(tmp_path, capsys):
    sim = simulate("paper", n_points=40, noise_px=0.0, seed=0)
    x = sim.data.x.copy()
    x[3] = 5000.0
    p = _csv_for(tmp_path, np.degrees(sim.data.theta1), np.degrees(sim.data.theta2), x, sim.data.y)
    assert main(["calibrate", str(p)]) == 2
    err = capsys.readouterr().err
    assert "line 5" in err and "off the 1024x1024 detector" in err


def test_degenerate_layout_on_one_line(tmp_path, capsys):
    t1 = np.linspace(-4, 4, 30)
    x = 512 + 110 * t1
    p = _csv_for(tmp_path, t1, np.zeros(30), x, np.full(30, 512.0))
    assert main(["calibrate", str(p)]) == 2
    assert "one line" in capsys.readouterr().err


@pytest.mark.parametrize("opts, expected", [
    (["--resolution", "1024by1024"], "--resolution"),
    (["--resolution", "0x1024"], "--resolution"),
    (["--pixel-size", "-1"], "--pixel-size"),
    (["--pixel-size", "5.5"], "--pixel-size"),
    (["--focal-length", "0"], "--focal-length"),
    (["--method", "magic"], "--method"),
])
def test_bad_options(opts, expected, good_csv, tmp_path, capsys):
    out = tmp_path / "c.json"
    assert main(["calibrate", str(good_csv), "-o", str(out)] + opts) == 2
    err = capsys.readouterr().err
    assert expected in err
    assert len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_missing_file(tmp_path, capsys):
    assert main(["calibrate", str(tmp_path / "nope.csv")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_console_script_prints_no_traceback(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("theta1_deg,theta2_deg,x_px\n1,2,3\n")
    exe = Path(sys.executable).parent / "starcal"
    proc = subprocess.run([str(exe), "calibrate", str(bad)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.startswith("starcal: error:") and "y_px" in proc.stderr


def test_ftol_reaches_the_lm_stage(good_csv, tmp_path, capsys):
    # --ftol is LM's rule: the default woa-lm passes it to its LM probes, pure WOA refuses it.
    assert main(["calibrate", str(good_csv), "--ftol", "1e-8", "--seed", "1"]) == 0
    assert main(["calibrate", str(good_csv), "--method", "woa", "--ftol", "1e-8"]) == 2
    assert "no LM stage" in capsys.readouterr().err
