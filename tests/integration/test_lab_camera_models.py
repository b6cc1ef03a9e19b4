"""Lab calibrations of a camera model taken by name (``--camera-model NAME``), end to end.

A brown3 session (the paper preset with q3 = 1e-22 px⁻⁶: about 1 px at the far corner),
simulated and calibrated back with ``--camera-model brown3``: every free parameter within 4
stderr of the truth, RMS / floor close to 1; the JSON round-trips and ``validate`` and ``apply``
take it.  brown3 with q3 fixed at 0 finds Brown's optimum.  Li and two-step are Brown's only.
A Kannala-Brandt fisheye fits a narrow lab lens too.

Statistics of the bounds.  With 11 free parameters a fit that reached the least-squares
optimum has each error / stderr about N(0, 1) (the noise is Gaussian and the model nearly
linear over 1 stderr): all 11 within 4 has probability 1 − 11 · 6.3e-5 ≈ 0.9993.  RMS² / floor²
is χ²_ν / ν with ν = 2N − P = 383, so RMS / floor has standard deviation 1 / √(2ν) = 0.036: 4 of
them is ±0.15.
"""

import json
import math

import numpy as np
import pytest

from starcal.calibration import Calibration
from starcal.lab.fit import calibrate
from starcal.lab.simulate import simulate
from starcal.metrics import statistical_floor
from tests.cli import run_cli

SIGMA = 0.04
Q3 = 1e-22
N_SIGMA = 4.0
#: 4 standard deviations of RMS / floor at ν = 2 · 197 − 11 (see the module docstring).
RMS_RATIO_TOL = 4 / math.sqrt(2 * (2 * 197 - 11))


@pytest.fixture(scope="module")
def brown3_session(tmp_path_factory):
    from starcal.cli import main

    d = tmp_path_factory.mktemp("brown3")
    assert main(["simulate", "--camera-model", "brown3", "--q3", str(Q3), "--noise",
                 str(SIGMA), "--seed", "3", "-o", str(d / "b3.csv"), "--truth",
                 str(d / "truth.json")]) == 0
    assert main(["simulate", "--camera-model", "brown3", "--q3", str(Q3), "--noise",
                 str(SIGMA), "--seed", "4", "-o", str(d / "other.csv")]) == 0
    return d


@pytest.fixture(scope="module")
def brown3_fit(brown3_session):
    from starcal.cli import main

    d = brown3_session
    code = main(["calibrate", str(d / "b3.csv"), "--camera-model", "brown3", "--method", "lm",
                 "--noise", str(SIGMA), "--seed", "1", "--truth", str(d / "truth.json"),
                 "-o", str(d / "cal.json")])
    return code, d


def test_simulated_truth_says_its_model(brown3_session):
    t = json.loads((brown3_session / "truth.json").read_text())
    assert t["camera_model"] == "brown3"
    assert t["parameters"]["q3"] == Q3
    assert t["parameters"]["f"] == pytest.approx(35.042 / 5.5e-3, rel=1e-15)
    assert t["units"]["q3"] == "px^-6" and t["units"]["phi1"] == "rad"
    first = (brown3_session / "b3.csv").read_text().splitlines()[0]
    assert "--camera-model brown3 --q3 1e-22" in first


def test_brown3_calibrated_back_within_4_stderr(brown3_fit):
    code, d = brown3_fit
    assert code == 0
    cal = json.loads((d / "cal.json").read_text())
    truth = json.loads((d / "truth.json").read_text())["parameters"]
    assert cal["camera_model"] == "brown3" and cal["fit"]["kind"] == "lab"
    free = ["f", "u0", "v0", "q1", "q2", "q3", "p1", "p2", "phi1", "phi2", "phi3"]
    assert sorted(cal["stderr"]) == sorted(free)
    z = {n: (cal["parameters"][n] - truth[n]) / cal["stderr"][n] for n in free}
    assert all(abs(v) < N_SIGMA for v in z.values()), z
    floor = statistical_floor(SIGMA, 197, len(free))
    assert abs(cal["fit"]["rms_px"] / floor - 1) < RMS_RATIO_TOL


def test_brown3_calibration_round_trips(brown3_fit):
    _, d = brown3_fit
    cal = Calibration.load(d / "cal.json")
    assert cal.camera_model == "brown3" and cal.kind == "lab" and cal.has_installation
    again = Calibration.from_dict(json.loads(cal.to_json()), "again")
    assert again.parameters == cal.parameters and again.stderr == cal.stderr
    p = cal.lab_parameters()
    assert p.camera_model == "brown3"
    assert p.names == ("f", "u0", "v0", "q1", "q2", "q3", "p1", "p2", "phi1", "phi2", "phi3",
                       "alpha", "beta")
    assert p.as_dict() == cal.parameters
    assert set(p.free_names) == set(cal.stderr)
    # The pixel <-> direction maps of the file invert each other.
    xy = np.array([[10.0, 20.0], [512.0, 512.0], [1000.0, 990.0]])
    back = cal.vector_to_pixel(cal.pixel_to_vector(xy[:, 0], xy[:, 1]))
    np.testing.assert_allclose(back, xy, rtol=0, atol=1e-8)


def test_validate_and_apply_take_a_brown3_lab_calibration(brown3_fit, capsys, tmp_path):
    _, d = brown3_fit
    code, out, err = run_cli(["validate", d / "cal.json", d / "other.csv"], capsys)
    assert code == 0, err
    ratio = float(out.split("RMS / expected = ")[1].split()[0])
    assert abs(ratio - 1) < 0.15
    (tmp_path / "px.csv").write_text("id,x_px,y_px\na,100,200\nb,512,512\n")
    code, out, err = run_cli(["apply", d / "cal.json", "--to-vectors", tmp_path / "px.csv",
                              "-o", tmp_path / "v.csv"], capsys)
    assert code == 0, err
    code, out, err = run_cli(["apply", d / "cal.json", "--to-pixels", tmp_path / "v.csv"],
                             capsys)
    assert code == 0, err
    rows = [line.split(",") for line in out.strip().splitlines()[1:]]
    np.testing.assert_allclose([[float(r[-2]), float(r[-1])] for r in rows],
                               [[100, 200], [512, 512]], atol=1e-8)


def test_brown3_with_q3_fixed_finds_the_brown_optimum():
    # Same data, same free parameters: the two parameterisations of one model.  The weak
    # direction (u0 against phi2, correlation -1.000) is where the stopping rule leaves its
    # trace, so the agreement is read in stderr as well as relative.
    sim = simulate("paper", noise_px=SIGMA, seed=7)
    free = ["f", "u0", "v0", "q1", "q2", "p1", "p2", "phi1", "phi2", "phi3"]
    rb = calibrate(sim.data, "lm", sensor=sim.sensor, seed=0)
    r3 = calibrate(sim.data, "lm", sensor=sim.sensor, seed=0, camera_model="brown3", free=free)
    assert rb.free_names == tuple(free) and r3.free_names == tuple(free)
    assert abs(r3.rms_px / rb.rms_px - 1) < 1e-9
    dx = sim.sensor.pixel_size_mm[0]
    scale = {"f": 1 / dx, "q1": dx ** 2, "q2": dx ** 4, "p1": dx, "p2": dx}
    # LM stops once a step gains less than ftol = 1e-12 of the cost C = (2N - P) s^2 / 2; a
    # point k stderr from the optimum costs k^2 s^2 / 2 more, so each stop lies within
    # k = sqrt(2N ftol) stderr of it, the two within 2k (4e-5 at N = 197; seen 3e-8 to 1.3e-6).
    k = math.sqrt(2 * rb.n_points * 1e-12)
    for n in free:
        b = rb.params[n] * scale.get(n, 1.0)
        assert abs(r3.params[n] - b) < 2 * k * r3.stderr[n], n
        assert r3.stderr[n] == pytest.approx(rb.stderr[n] * scale.get(n, 1.0), rel=1e-5), n
    assert r3.params["f"] == pytest.approx(rb.params["f"] / dx, rel=1e-9)
    assert r3.params["q3"] == 0.0


@pytest.mark.parametrize("method", ["li", "two-step"])
def test_brown_only_methods_refuse_brown3(brown3_session, method, capsys):
    code, out, err = run_cli(["calibrate", brown3_session / "b3.csv", "--camera-model",
                              "brown3", "--method", method], capsys)
    assert code == 2
    assert err.strip().count("\n") == 0
    assert f"method {method} does not take the brown3 camera model" in err


def test_woa_lm_takes_brown3(brown3_session, capsys):
    code, out, err = run_cli(["calibrate", brown3_session / "b3.csv", "--camera-model",
                              "brown3", "--noise", str(SIGMA), "--seed", "2"], capsys)
    assert code == 0, err
    assert "method woa-lm: converged" in out


def test_kannala_brandt_fits_a_narrow_lab_lens(tmp_path, capsys):
    code, _, err = run_cli(["simulate", "--camera-model", "kannala-brandt", "--k1", "0.3",
                            "--noise", str(SIGMA), "--seed", "5", "-o", tmp_path / "kb.csv",
                            "--truth", tmp_path / "truth.json"], capsys)
    assert code == 0, err
    code, out, err = run_cli(["calibrate", tmp_path / "kb.csv", "--camera-model",
                              "kannala-brandt", "--method", "lm", "--noise", str(SIGMA),
                              "--free", "f,u0,v0,k1,phi1,phi2,phi3", "--truth",
                              tmp_path / "truth.json", "-o", tmp_path / "cal.json"], capsys)
    assert code == 0, err
    cal = json.loads((tmp_path / "cal.json").read_text())
    truth = json.loads((tmp_path / "truth.json").read_text())["parameters"]
    assert cal["camera_model"] == "kannala-brandt"
    for n, sd in cal["stderr"].items():
        assert abs(cal["parameters"][n] - truth[n]) < N_SIGMA * sd, n
    floor = statistical_floor(SIGMA, 197, 7)
    assert abs(cal["fit"]["rms_px"] / floor - 1) < 4 / math.sqrt(2 * (2 * 197 - 7))


def test_kannala_brandt_runs_on_a_brown_session(tmp_path, capsys):
    # The paper's lens is a pinhole with Brown distortion: the fisheye's k1 takes the
    # tan θ − θ difference (about 1/3) and the fit runs; the tangential terms it lacks
    # leave residuals above the noise (exit 3 with the stated noise, the JSON written).
    code, _, _ = run_cli(["simulate", "--noise", str(SIGMA), "--seed", "5", "-o",
                          tmp_path / "b.csv"], capsys)
    assert code == 0
    code, out, err = run_cli(["calibrate", tmp_path / "b.csv", "--camera-model",
                              "kannala-brandt", "--method", "lm",
                              "--free", "f,u0,v0,k1,k2,phi1,phi2,phi3",
                              "-o", tmp_path / "cal.json"], capsys)
    assert code in (0, 3), err
    cal = json.loads((tmp_path / "cal.json").read_text())
    assert 0.25 < cal["parameters"]["k1"] < 0.4
    assert cal["fit"]["rms_px"] < 0.2


def test_user_mistakes_are_one_line(brown3_session, tmp_path, capsys):
    b3 = brown3_session / "b3.csv"
    cases = [
        (["simulate", "--q3", "1e-22", "-o", tmp_path / "x.csv"],
         "--q3 is not a parameter of the brown camera model"),
        (["simulate", "--camera-model", "kannala-brandt", "--q1", "1e-9", "-o",
          tmp_path / "x.csv"], "--q1 is not a parameter of the kannala-brandt camera model"),
        (["calibrate", b3, "--camera-model", "brown3", "--free", "f,Dx"],
         "unknown parameter 'Dx'"),
    ]
    for argv, text in cases:
        code, out, err = run_cli(argv, capsys)
        assert code == 2 and text in err and err.strip().count("\n") == 0, (argv, err)
    # A brown truth against a brown3 fit, and a sensor file's Brown [parameters].
    code, _, _ = run_cli(["simulate", "--seed", "1", "-o", tmp_path / "b.csv", "--truth",
                          tmp_path / "bt.json"], capsys)
    code, out, err = run_cli(["calibrate", b3, "--camera-model", "brown3", "--truth",
                              tmp_path / "bt.json"], capsys)
    assert code == 2 and "cannot be compared" in err
    (tmp_path / "s.toml").write_text(
        '[sensor]\npixel_size_mm = 0.0055\nresolution_px = [1024, 1024]\n'
        'focal_length_mm = 35.042\n[parameters.bounds]\nf = [30.0, 40.0]\n')
    code, out, err = run_cli(["calibrate", b3, "--camera-model", "brown3", "--sensor",
                              tmp_path / "s.toml"], capsys)
    assert code == 2 and "[parameters] are the brown model's" in err
    (tmp_path / "s2.toml").write_text(
        '[sensor]\npixel_size_mm = 0.0055\nresolution_px = [1024, 1024]\n'
        'focal_length_mm = 35.042\n')
    code, out, err = run_cli(["calibrate", b3, "--camera-model", "brown3", "--method", "lm",
                              "--sensor", tmp_path / "s2.toml"], capsys)
    assert code == 0, err


def test_plan_takes_a_brown3_calibration(brown3_fit, tmp_path, capsys):
    # Both designs from the calibration's own model, the same table as Brown's, the positions
    # aimed through its model; simulated back and calibrated.
    _, d = brown3_fit
    pos = tmp_path / "pl.csv"
    code, out, err = run_cli(["plan", "--calibration", d / "cal.json", "--points", "40",
                              "--design", "optimal", "-o", pos], capsys)
    assert code == 0 and err == "", err
    assert "(camera model brown3); free: f, u0, v0, q1, q2, q3, p1, p2, phi1, phi2, phi3" in out
    assert "even grid: 40 positions, predicted relative pointing uncertainty mean" in out
    assert "optimal: 40 positions" in out and "against the even grid" in out
    assert "the optimal design matches the even 40-position grid" in out
    assert "6.4 px" in out  # f = 6371 px: 6.4 px per mrad, as Brown's 35.042 mm / 5.5 µm
    from starcal.io.labcsv import read_positions_csv
    from starcal.lab.simulate import pixels_at_angles

    cal = Calibration.load(d / "cal.json")
    t1, t2 = read_positions_csv(pos)
    targets = np.loadtxt(pos, delimiter=",", comments="#", skiprows=4)[:, 2:]
    xy = pixels_at_angles(cal.lab_parameters(), cal.sensor, t1, t2)
    assert len(t1) == 40 and np.abs(xy - targets).max() < 1e-3  # the file's 4 decimals
    code, _, err = run_cli(["simulate", "--camera-model", "brown3", "--q3", str(Q3),
                            "--positions", pos, "--seed", "5", "-o", tmp_path / "s.csv"], capsys)
    assert code == 0, err
    code, _, err = run_cli(["calibrate", tmp_path / "s.csv", "--camera-model", "brown3",
                            "--method", "lm", "--noise", str(SIGMA)], capsys)
    assert code == 0, err


def test_plan_takes_a_camera_model_with_a_sensor_file(tmp_path, capsys):
    (tmp_path / "s.toml").write_text(
        '[sensor]\npixel_size_mm = 0.0055\nresolution_px = [1024, 1024]\n'
        'focal_length_mm = 35.042\n')
    code, out, err = run_cli(["plan", "--sensor", tmp_path / "s.toml", "--camera-model",
                              "kannala-brandt", "--points", "30", "-o", "-"], capsys)
    assert code == 0
    assert out.startswith("# starcal plan --sensor") and "--camera-model kannala-brandt" in out
    assert out.count("\n") == 3 + 1 + 30
    assert "(camera model kannala-brandt); free: f, u0, v0, k1, k2, k3, k4, phi1" in err


def test_plan_mistakes_of_a_camera_model_are_one_line(brown3_fit, tmp_path, capsys):
    _, d = brown3_fit
    (tmp_path / "p.toml").write_text(
        '[sensor]\npixel_size_mm = 0.0055\nresolution_px = [1024, 1024]\n'
        'focal_length_mm = 35.042\n[parameters.bounds]\nf = [30.0, 40.0]\n')
    cases = [
        (["--calibration", d / "cal.json", "--camera-model", "kannala-brandt"],
         "is of the brown3 camera model"),
        (["--sensor", tmp_path / "p.toml", "--camera-model", "brown3"],
         "[parameters] are the brown model's"),
        (["--calibration", d / "cal.json", "--sensor", tmp_path / "p.toml"],
         "[parameters] are the brown model's"),
        (["--calibration", d / "cal.json", "--free", "f,u0,v0,k1"], "unknown parameter 'k1'"),
        (["--calibration", d / "cal.json", "--points", "5"], "too few for 11 free parameters"),
    ]
    for argv, text in cases:
        points = [] if "--points" in argv else ["--points", "30"]
        code, out, err = run_cli(["plan", *argv, *points, "-o", tmp_path / "x.csv"], capsys)
        assert code == 2 and text in err and err.strip().count("\n") == 0, (argv, err)
        assert not (tmp_path / "x.csv").exists()


def test_compare_takes_a_camera_model(brown3_session, capsys):
    # Every method that takes brown3 (li and two-step do not), on the same data; the LM-ending
    # ones reach the floor the stated noise sets (woa without LM does not claim convergence).
    code, out, err = run_cli(["compare", brown3_session / "b3.csv", "--camera-model", "brown3",
                              "--methods", "lm,woa-lm", "--noise", str(SIGMA)], capsys)
    assert code == 0, err
    rows = {ln.split()[0]: ln.split() for ln in out.splitlines()[2:4]}
    assert set(rows) == {"lm", "woa-lm"}
    for r in rows.values():  # RMS / floor within 4 standard deviations of 1
        assert abs(float(r[2]) - 1) < RMS_RATIO_TOL and r[-1] == "yes"
    code, _, err = run_cli(["compare", brown3_session / "b3.csv", "--camera-model", "brown3",
                            "--methods", "lm,li"], capsys)
    assert code == 2 and err.strip().count("\n") == 0
    assert "li does not take the brown3 camera model" in err
