"""starcal plan end to end: positions written, simulated and calibrated give the uncertainty the
plan predicted; bad input."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from starcal.cli import main
from starcal.experiments.pointing import lab_trials
from starcal.io.labcsv import read_positions_csv

from ..cli import run_cli as _run

N = 60  # a reduced size (the README's figures are for 197)


@pytest.fixture(scope="module")
def truth(tmp_path_factory):
    d = tmp_path_factory.mktemp("plan")
    assert main(["simulate", "--seed", "0", "-o", str(d / "unused.csv"), "--truth",
                 str(d / "truth.json")]) == 0
    return d / "truth.json"


def _predicted(csv_text):
    m = re.search(r"mean ([0-9.]+) arcsec, worst ([0-9.]+) arcsec", csv_text)
    return float(m.group(1)), float(m.group(2))


@pytest.mark.slow
def test_planned_positions_give_the_predicted_uncertainty(truth, tmp_path, capsys):
    # The plan aims with the paper preset's true values (a prior calibration's role), the
    # simulator measures with them: the prediction is the Cramér-Rao bound at σ = 0.04 px.
    results = {}
    for design in ("even", "optimal"):
        pos = tmp_path / f"{design}.csv"
        code, out, err = _run(["plan", "--calibration", truth, "--points", N, "--design",
                               design, "-o", pos], capsys)
        assert code == 0 and err == "", err
        assert re.search(r"even grid: 60 positions, predicted relative pointing uncertainty "
                         r"mean [0-9.]+ arcsec, worst [0-9.]+ arcsec", out)
        if design == "optimal":
            # Both designs' figures, the gain (whatever it is), the matching N.
            assert re.search(r"optimal: 60 positions, .* \(-[0-9.]+% mean, -[0-9.]+% worst "
                             r"against the even grid\)", out), out
            assert re.search(r"the optimal design matches the even 60-position grid \(mean "
                             r"[0-9.]+ arcsec\) with [0-9]+ positions", out), out
        mean, worst = _predicted(pos.read_text())
        # Written, simulated (the CLI, once) and calibrated.
        data = tmp_path / f"{design}-data.csv"
        assert main(["simulate", "--positions", str(pos), "--seed", "1", "-o", str(data)]) == 0
        assert main(["calibrate", str(data), "--method", "lm", "-o",
                     str(tmp_path / f"{design}-cal.json")]) == 0
        # ... and 300 times (LM from the truth, seeds 0-299): the actual relative errors' RMS
        # on the 17 x 17 grid against the plan's prediction.  At 300 trials the RMS at one
        # point has a relative standard error <= 1/sqrt(600) = 4 %, its mean over the grid
        # less; 10 % is the bound.
        check = lab_trials(300, seed0=0, noise_px=0.04, angles=read_positions_csv(pos))
        emp = check.empirical_relative
        assert check.failed == 0
        assert abs(emp.mean() / mean - 1) < 0.10, (design, emp.mean(), mean)
        assert abs(emp.max() / worst - 1) < 0.10, (design, emp.max(), worst)
        results[design] = (mean, emp.mean())
    # The optimal design is better in the Monte Carlo too, not only in its prediction.
    assert results["optimal"][1] < results["even"][1]


def test_even_plan_with_the_sensor_file_and_to_stdout(tmp_path, capsys):
    toml = tmp_path / "s.toml"
    toml.write_text('[sensor]\npixel_size_mm = 0.0055\nresolution_px = [1024, 1024]\n'
                    'focal_length_mm = 35.042\n')
    code, out, err = _run(["plan", "--sensor", toml, "--points", 20, "-o", "-"], capsys)
    assert code == 0
    assert out.startswith("# starcal plan --sensor") and out.count("\n") == 3 + 1 + 20
    assert "even grid: 20 positions" in err and "6.4 px" in err


@pytest.mark.parametrize("argv,words", [
    (["--points", 30], "give --sensor TOML or --calibration CALIB.json"),
    (["--calibration", "truth.json", "--points", 5], "--points 5: too few for 10 free "
     "parameters (need at least 6"),
    (["--calibration", "sky.json", "--points", 30], "--calibration sky.json: a sky calibration"),
    (["--calibration", "truth.json", "--sensor", "other.toml", "--points", 30],
     "not the same sensor"),
    (["--calibration", "truth.json", "--points", 30, "--free", "f,u0,zz"],
     "unknown parameter 'zz'"),
    (["--calibration", "truth.json", "--points", 30, "--margin", "0.7"], "--margin 0.7"),
    (["--calibration", "truth.json", "--points", 30, "--design", "best"],
     "argument --design: invalid choice: 'best'"),
    (["--calibration", "truth.json", "--points", 401, "--design", "optimal"],
     "--points 401: the optimal design takes at most 400 positions"),
    (["--calibration", "missing.json", "--points", 30], "missing.json: no such file"),
])
def test_bad_input_is_exit_2_one_line_nothing_written(truth, tmp_path, capsys, monkeypatch,
                                                      argv, words):
    (tmp_path / "truth.json").write_text(truth.read_text())
    (tmp_path / "other.toml").write_text('[sensor]\npixel_size_mm = 0.006\nresolution_px = '
                                         '[1024, 1024]\nfocal_length_mm = 35.042\n')
    sky = json.loads(truth.read_text())
    sky["fit"]["kind"] = "sky"
    for k in ("phi1", "phi2", "phi3"):
        del sky["parameters"][k]
    (tmp_path / "sky.json").write_text(json.dumps(sky))
    monkeypatch.chdir(tmp_path)
    code, out, err = _run(["plan", *argv, "-o", "pos.csv"], capsys)
    assert code == 2 and err.count("\n") == 1 and words in err, err
    assert not (tmp_path / "pos.csv").exists()


def test_simulate_positions_refuses_misses_and_points(truth, tmp_path, capsys):
    pos = tmp_path / "p.csv"
    pos.write_text("theta1_deg,theta2_deg\n0,0\n30,0\n")
    code, out, err = _run(["simulate", "--positions", pos, "-o", tmp_path / "d.csv"], capsys)
    assert code == 2 and "--positions" in err and "miss the detector" in err
    assert "position #1" in err or "position #2" in err
    code, out, err = _run(["simulate", "--positions", pos, "--points", 10, "-o",
                           tmp_path / "d.csv"], capsys)
    assert code == 2 and "give one" in err
    assert not (tmp_path / "d.csv").exists()
    a, b = read_positions_csv(pos)
    assert np.allclose(np.degrees(a), [0, 30])


def test_a_prior_calibration_gives_its_values_and_free_parameters(tmp_path, capsys):
    assert main(["simulate", "--seed", "2", "--points", "60", "-o", str(tmp_path / "d.csv")]) == 0
    assert main(["calibrate", str(tmp_path / "d.csv"), "--method", "lm", "--free",
                 "f,u0,v0,q1,phi1,phi2,phi3", "-o", str(tmp_path / "c.json")]) == 0
    code, out, err = _run(["plan", "--calibration", tmp_path / "c.json", "--points", 30,
                           "-o", tmp_path / "p.csv"], capsys)
    assert code == 0 and "free: f, u0, v0, q1, phi1, phi2, phi3" in out
    # Aimed through the calibration: its model puts the stars on the targets.
    from starcal.calibration import Calibration
    from starcal.lab.simulate import pixels_at_angles

    cal = Calibration.load(tmp_path / "c.json")
    t1, t2 = read_positions_csv(tmp_path / "p.csv")
    xy = pixels_at_angles(cal.lab_parameters(), cal.sensor, t1, t2)
    targets = np.loadtxt(tmp_path / "p.csv", delimiter=",", comments="#", skiprows=4)[:, 2:]
    assert np.abs(xy - targets).max() < 1e-3  # the file's 4 decimals
