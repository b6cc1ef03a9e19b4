"""``starcal calibrate S1.csv S2.csv ...``: sessions end to end, from ``simulate
--temperatures`` to a thermal calibration used at a temperature (``apply``/``export``
``--temperature-c``)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from starcal.calibration import Calibration
from starcal.lab.simulate import PRESETS
from tests.cli import run_cli

F0 = PRESETS["paper"][1]["f"]
SLOPES = {"f": F0 * 18.5e-6, "u0": 0.01}


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    from starcal.cli import main

    d = tmp_path_factory.mktemp("sessions")
    assert main(["simulate", "--temperatures", "-20,0,20,40,60", "--thermal-slope",
                 "f=18.5ppm,u0=0.01", "--points", "120", "--seed", "4", "-o",
                 str(d / "s")]) == 0
    files = sorted((d / "s").glob("session*.csv"))
    assert main(["calibrate", *map(str, files), "--method", "lm", "--thermal", "f,u0",
                 "--noise", "0.04", "--seed", "1", "-o", str(d / "cal.json"), "--report",
                 str(d / "r.html")]) == 0
    return d, files


def test_simulated_files_say_their_temperature(sessions):
    d, files = sessions
    assert len(files) == 5
    assert "# temperature_c: -20" in files[0].read_text().splitlines()[1]


def test_the_slopes_come_back_within_3_stderr(sessions):
    d, _ = sessions
    cal = json.loads((d / "cal.json").read_text())
    th = cal["thermal"]
    assert th["reference_temperature_c"] == 20.0
    for n in ("f", "u0"):
        z = (th["coefficients"][n][0] - SLOPES[n]) / th["stderr"][n][0]
        assert abs(z) < 3, (n, z)
    # 18.5 ppm/°C moves the far corner (1400 px from the principal point) by 0.026 px/°C.
    assert th["max_shift_px_per_degC"]["f"] == pytest.approx(18.5e-6 * 1397, rel=0.05)
    assert all(s["held_out_rms_px"] is not None for s in cal["sessions"])
    html = (d / "r.html").read_text()
    assert 'id="sessions"' in html
    # Each thermal parameter against temperature: the sessions alone beside the joint fit.
    assert 'id="thermal-curves"' in html and html.count("data:image/png;base64,") >= 4
    assert len(cal["sessions"]) == 5


def test_the_console_says_ppm_and_the_shift(sessions, capsys):
    d, files = sessions
    code, out, err = run_cli(["calibrate", *files, "--method", "lm", "--thermal", "f",
                              "--seed", "1"], capsys)
    assert code == 0, err
    assert "ppm/degC" in out and "px per degC" in out and "in 5 sessions" in out
    assert "session5" in out and "held-out" in out


def test_a_thermal_calibration_needs_a_temperature(sessions, tmp_path, capsys):
    d, _ = sessions
    px = tmp_path / "px.csv"
    px.write_text("x_px,y_px\n512,512\n0,0\n")
    code, _, err = run_cli(["apply", d / "cal.json", "--to-vectors", px], capsys)
    assert code == 2 and "reference temperature 20.0 deg C" in err
    assert "--temperature-c" in err and err.strip().count("\n") == 0
    code, out, _ = run_cli(["apply", d / "cal.json", "--to-vectors", px, "--temperature-c",
                            "60"], capsys)
    assert code == 0
    # At 60 °C f is 40 °C of slope longer than at T0: the corner's direction moves inward.
    cal = Calibration.load(d / "cal.json")
    hot, ref = cal.at(60.0), cal.at(20.0)
    assert hot.parameters["f"] == pytest.approx(
        cal.parameters["f"] + 40 * cal.thermal["coefficients"]["f"][0])
    assert ref.parameters == pytest.approx(cal.parameters)
    # The stderr at T0 is the file's; away from T0 the slope's uncertainty adds to it.
    assert ref.stderr["f"] == pytest.approx(cal.stderr["f"], rel=1e-9)
    assert hot.stderr["f"] > cal.stderr["f"]
    # The corner's direction at 60 °C lies nearer the axis than at 20 °C (f is longer).
    angles = []
    for t in ("20", "60"):
        code, _, _ = run_cli(["apply", d / "cal.json", "--to-vectors", px, "--temperature-c",
                              t, "-o", tmp_path / f"v{t}.csv"], capsys)
        v = np.loadtxt(str(tmp_path / f"v{t}.csv"), delimiter=",", skiprows=1)
        angles.append(np.degrees(np.arccos(v[1, 2])))
    assert code == 0 and angles[1] < angles[0]
    code, _, err = run_cli(["export", d / "cal.json", "--to", "opencv", "-o",
                            tmp_path / "cv.json"], capsys)
    assert code == 2 and "--temperature-c" in err


def test_a_temperature_for_a_calibration_without_a_thermal_model_is_refused(tmp_path, capsys):
    code, _, _ = run_cli(["simulate", "--points", "60", "--seed", "3", "-o",
                          tmp_path / "d.csv"], capsys)
    code, _, _ = run_cli(["calibrate", tmp_path / "d.csv", "--method", "lm", "-o",
                          tmp_path / "c.json"], capsys)
    px = tmp_path / "px.csv"
    px.write_text("x_px,y_px\n512,512\n")
    code, _, err = run_cli(["apply", tmp_path / "c.json", "--to-vectors", px,
                            "--temperature-c", "20"], capsys)
    assert code == 2 and "has no thermal model" in err


@pytest.mark.parametrize("extra, words", [
    (["--thermal", "f:0"], "the degree after ':' must be a whole number >= 1"),
    (["--thermal", "phi1"], "the installation angles are per session already"),
    (["--temperatures", "1,2"], "expected 5 temperatures"),
    (["--cv", "3"], "--cv with sessions"),
    (["--per-session", "f,f"], "names 'f' twice"),
])
def test_session_option_mistakes_are_one_line(sessions, extra, words, capsys):
    _, files = sessions
    code, out, err = run_cli(["calibrate", *files, "--method", "lm", *extra], capsys)
    assert code == 2 and words in err and err.strip().count("\n") == 0


def test_a_file_without_temperature_is_named(sessions, tmp_path, capsys):
    _, files = sessions
    bare = tmp_path / "bare.csv"
    bare.write_text("\n".join(ln for ln in files[2].read_text().splitlines()
                              if "temperature_c" not in ln) + "\n")
    code, _, err = run_cli(["calibrate", files[0], files[1], bare, "--method", "lm",
                            "--thermal", "f"], capsys)
    assert code == 2 and "session bare: no temperature" in err
    clash = tmp_path / "clash.csv"
    clash.write_text("# temperature_c: 10\n" + files[2].read_text())
    code, _, err = run_cli(["calibrate", files[0], clash, "--method", "lm"], capsys)
    assert code == 2 and "disagrees with line 1's 10" in err


def test_choose_prints_the_table_and_writes_it(sessions, tmp_path, capsys):
    _, files = sessions
    out_json = tmp_path / "c.json"
    code, out, err = run_cli(["calibrate", *files, "--method", "lm", "--choose", "f,q1",
                              "--seed", "1", "-o", out_json], capsys)
    assert code == 0, err
    assert "how each parameter varies" in out
    d = json.loads(out_json.read_text())
    chosen = {c["parameter"]: c["option"] for c in d["declaration_selection"]["candidates"]
              if c["chosen"]}
    assert chosen == {"f": "linear", "q1": "shared"}
    assert list(d["thermal"]["coefficients"]) == ["f"]


def test_nights_of_one_camera_on_the_sky(tmp_path, capsys):
    # simulate-sky --temperatures writes one matches file per night; calibrate-sky takes the
    # files as sessions and finds f's slope (185 ppm/°C: 0.95 px/°C at f = 5114 px).
    code, _, err = run_cli(["simulate-sky", "--temperatures", "-10,0,10,20,30",
                            "--thermal-slope", "f=185ppm", "--images", "8", "--stars", "25",
                            "--seed", "3", "-o", tmp_path / "n"], capsys)
    assert code == 0, err
    files = sorted((tmp_path / "n").glob("night*.csv"))
    assert len(files) == 5 and "# temperature_c: -10" in files[0].read_text()
    code, out, err = run_cli(["calibrate-sky", *files, "--resolution", "1024x768",
                              "--thermal", "f", "--loss", "linear", "-o", tmp_path / "c.json",
                              "--report", tmp_path / "r.html"], capsys)
    assert code == 0, err
    assert "in 40 images of 5 sessions" in out and "ppm/degC" in out
    d = json.loads((tmp_path / "c.json").read_text())
    truth = float(files[0].read_text().split("true slopes f ")[1].split("/C")[0])
    z = (d["thermal"]["coefficients"]["f"][0] - truth) / d["thermal"]["stderr"]["f"][0]
    assert abs(z) < 3, z
    html = (tmp_path / "r.html").read_text()
    assert 'id="sessions"' in html and 'id="images"' in html
    assert 'id="thermal-curves"' in html  # each night alone beside the joint line
    held = [s["held_out_rms_px"] for s in d["sessions"]]
    assert all(0.1 < h < 0.16 for h in held), held  # σ √2 = 0.141 px: only attitudes fitted
    code, _, err = run_cli(["calibrate-sky", *files, "--resolution", "1024x768",
                            "--camera-model", "auto"], capsys)
    assert code == 2 and "sessions of the sky take one --camera-model" in err


def test_diff_takes_each_files_temperature(sessions, tmp_path, capsys):
    # Two thermal calibrations of one camera from independent sessions (-20 and 0 °C; 40 and
    # 60 °C), compared at 20 °C where both extrapolate: they agree (false alarm 1e-3); a
    # thermal file without a temperature is refused naming --temperatures.
    from starcal.cli import main

    d, files = sessions
    assert main(["calibrate", *map(str, files[:2]), "--method", "lm", "--thermal", "f",
                 "--seed", "2", "-o", str(tmp_path / "a.json")]) == 0
    assert main(["calibrate", *map(str, files[3:]), "--method", "lm", "--thermal", "f",
                 "--seed", "2", "-o", str(tmp_path / "b.json")]) == 0
    code, _, err = run_cli(["diff", tmp_path / "a.json", tmp_path / "b.json"], capsys)
    assert code == 2 and "--temperatures" in err
    code, out, err = run_cli(["diff", tmp_path / "a.json", tmp_path / "b.json",
                              "--temperatures", "20,20"], capsys)
    assert code == 0 and "agree within their uncertainty" in out
    code, _, err = run_cli(["diff", tmp_path / "a.json", tmp_path / "b.json",
                            "--temperatures", "20"], capsys)
    assert code == 2 and "expected TA,TB" in err


def test_diff_sees_40_degrees_of_the_slope(sessions, tmp_path, capsys):
    # The sessions at 0 and 40 °C calibrated alone: f 740 ppm apart (18.5 ppm/°C × 40 °C):
    # 0.52 px at the far corner, against a pointing uncertainty of about 0.05 px: exit 4.
    from starcal.cli import main

    d, files = sessions
    for k, name in ((1, "cold"), (3, "warm")):
        assert main(["calibrate", str(files[k]), "--method", "lm", "--seed", "2", "-o",
                     str(tmp_path / f"{name}.json")]) == 0
    code, out, err = run_cli(["diff", tmp_path / "cold.json", tmp_path / "warm.json"], capsys)
    assert code == 4 and "DIFFER" in err


def test_a_file_given_twice_is_one_session(sessions, tmp_path, capsys):
    _, files = sessions
    copy = tmp_path / "copy.csv"
    copy.write_bytes(files[0].read_bytes())
    code, _, err = run_cli(["calibrate", files[0], copy, "--method", "lm"], capsys)
    assert code == 2 and "hold the same bytes" in err and err.strip().count("\n") == 0


def test_sessions_weighted_unlike_each_other_are_refused(sessions, tmp_path, capsys):
    _, files = sessions
    lines = files[0].read_text().splitlines()
    head = next(k for k, ln in enumerate(lines) if ln.startswith("theta1_deg"))
    sig = tmp_path / "sig.csv"
    sig.write_text("\n".join(lines[:head] + [lines[head].replace(",n_frames", ",n_frames,sigma_px")]
                             + [ln + ",0.04" for ln in lines[head + 1:]]) + "\n")
    code, _, err = run_cli(["calibrate", sig, files[1], "--method", "lm"], capsys)
    assert code == 2 and "no sigma_px column" in err


def test_validate_and_plan_refuse_a_sessions_calibration(sessions, capsys):
    d, files = sessions
    for argv in (["validate", d / "cal.json", files[0]],
                 ["plan", "--calibration", d / "cal.json", "--points", "30", "-o", "-"]):
        code, _, err = run_cli(argv, capsys)
        assert code == 2 and "a calibration of several sessions" in err, argv


def test_beyond_the_sessions_temperatures_apply_warns(sessions, tmp_path, capsys):
    d, _ = sessions
    px = tmp_path / "px.csv"
    px.write_text("x_px,y_px\n512,512\n")
    code, _, err = run_cli(["apply", d / "cal.json", "--to-vectors", px, "--temperature-c",
                            "90"], capsys)
    assert code == 0 and "beyond the sessions' temperatures (-20 to 60 deg C)" in err
    code, _, err = run_cli(["apply", d / "cal.json", "--to-vectors", px, "--temperature-c",
                            "40"], capsys)
    assert code == 0 and "beyond" not in err


def test_a_thermal_calibration_in_python_asks_for_its_temperature(sessions):
    from starcal.errors import InputError

    d, _ = sessions
    cal = Calibration.load(d / "cal.json")
    with pytest.raises(InputError, match=r"reference temperature 20.0 deg C.*\.at\("):
        cal.pixel_to_vector(512.0, 512.0)
    assert cal.at(30.0).pixel_to_vector(512.0, 512.0).shape == (3,)


def test_at_without_the_correlations_is_approximate_and_says_so(sessions, tmp_path):
    d, _ = sessions
    raw = json.loads((d / "cal.json").read_text())
    bare = dict(raw)
    del bare["correlation"]
    cal = Calibration.from_dict(bare)
    hot = cal.at(60.0)
    sd0, c_sd = raw["stderr"]["f"], raw["thermal"]["stderr"]["f"][0]
    assert hot.stderr["f"] == pytest.approx(math.hypot(sd0, 40 * c_sd))
    assert "independent" in hot.fit["temperature_note"]
    # One undetermined coefficient (null) loses only the parameters that depend on it.
    nul = json.loads((d / "cal.json").read_text())
    nul["thermal"]["stderr"]["f"] = [None]
    hot = Calibration.from_dict(nul).at(30.0)
    assert hot.stderr["f"] is None and hot.stderr["q1"] == pytest.approx(raw["stderr"]["q1"])
    bad = json.loads((d / "cal.json").read_text())
    bad["thermal"]["stderr"] = {"f": [1e-6]}
    from starcal.errors import InputError

    with pytest.raises(InputError, match="one number .* per coefficient"):
        Calibration.from_dict(bad).at(30.0)


def test_a_temperature_comment_with_a_unit_is_named(sessions, tmp_path, capsys):
    _, files = sessions
    unit = tmp_path / "unit.csv"
    unit.write_text(files[0].read_text().replace("# temperature_c: -20", "# temperature_c: -20 C"))
    code, _, err = run_cli(["calibrate", unit, files[1], "--method", "lm"], capsys)
    assert code == 2 and "line 2: temperature_c '-20 C' is not a temperature" in err


def test_an_export_at_a_temperature_says_which(sessions, tmp_path, capsys):
    d, _ = sessions
    out = tmp_path / "cv.json"
    code, _, err = run_cli(["export", d / "cal.json", "--to", "opencv", "-o", out,
                            "--temperature-c", "40"], capsys)
    assert code == 0, err
    e = json.loads(out.read_text())
    assert e["temperature_c"] == 40.0
    fx = Calibration.load(d / "cal.json").at(40.0).parameters["f"] / 0.0055
    assert e["camera_matrix"][0][0] == pytest.approx(fx)
