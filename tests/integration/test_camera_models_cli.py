"""Camera models by name on the command line: a wide-field fisheye end to end.

Simulated matches of a 124° Kannala-Brandt fisheye (40 images x 60 stars, σ 0.2 px, the
issue's case): fitted with ``--camera-model kannala-brandt`` the calibration's directions
agree with the truth's; Brown cannot represent the field (exit 3, with the hint); ``auto``
chooses the fisheye; the JSON names its model and apply reads it.
"""

import json
import math

import numpy as np
import pytest

from starcal.calibration import Calibration
from starcal.sky.init import kabsch
from tests.cli import run_cli

RES = (1280, 1024)
SIM = ["simulate-sky", "--camera-model", "kannala-brandt", "--fov-deg", "124",
       "--resolution", "1280x1024", "--images", "40", "--stars", "60", "--noise", "0.2",
       "--k1", "-0.04", "--k2", "5e-4", "--k3", "-1e-5", "--seed", "5"]


@pytest.fixture(scope="module")
def fisheye(tmp_path_factory):
    d = tmp_path_factory.mktemp("fisheye")
    from starcal.cli import main
    assert main(SIM + ["-o", str(d / "fe.csv"), "--truth", str(d / "truth.json")]) == 0
    return d


def grid_directions(cal, n=17):
    gx, gy = np.meshgrid(np.linspace(0, RES[0] - 1, n), np.linspace(0, RES[1] - 1, n))
    return cal.pixel_to_vector(gx.ravel(), gy.ravel())


def test_fisheye_directions_agree_with_the_truth(fisheye, capsys):
    code, out, err = run_cli(["calibrate-sky", fisheye / "fe.csv", "--camera-model",
                              "kannala-brandt", "--model", "full", "--seed", "1",
                              "-o", fisheye / "kb.json"], capsys)
    assert code == 0, err
    d = json.loads((fisheye / "kb.json").read_text())
    assert d["camera_model"] == "kannala-brandt"
    assert set(d["parameters"]) == {"f", "u0", "v0", "k1", "k2", "k3", "k4"}
    cal, truth = Calibration.load(fisheye / "kb.json"), Calibration.load(fisheye / "truth.json")
    assert truth.camera_model == "kannala-brandt"
    Vc, Vt = grid_directions(cal), grid_directions(truth)
    R = kabsch(Vc, Vt)  # the one rotation that aligns the two sensor frames
    err_rad = np.linalg.norm(Vt - Vc @ R.T, axis=1)
    scale = 1.0 / truth.parameters["f"]  # rad per px on the axis of an equidistant lens
    # Bound: 0.05 px (the issue's); the statistics predict about 0.01 px RMS over the grid
    # (the file's relative pointing uncertainty, median 2-3 arcsec at 349 arcsec per px).
    assert np.sqrt(np.mean(err_rad ** 2)) < 0.05 * scale
    assert np.median(err_rad) < 0.05 * scale


def test_brown_cannot_hold_the_fisheye(fisheye, capsys):
    code, out, err = run_cli(["calibrate-sky", fisheye / "fe.csv", "--model", "full",
                              "--seed", "1"], capsys)
    assert code == 3
    assert "DID NOT CONVERGE" in out
    assert "try --camera-model kannala-brandt" in err


def test_auto_chooses_the_fisheye_at_the_noise(fisheye, capsys):
    code, out, err = run_cli(["calibrate-sky", fisheye / "fe.csv", "--camera-model", "auto",
                              "--model", "full", "--seed", "1", "-o", fisheye / "auto.json"],
                             capsys)
    assert code == 0, err
    assert "chosen: kannala-brandt full" in out
    d = json.loads((fisheye / "auto.json").read_text())
    assert d["camera_model"] == "kannala-brandt"
    # RMS over both axes against σ √2 √((2N − P)/2N) for σ = 0.2 px (N = 2400, P = 127):
    # its relative sampling error is about 1/√(2N) = 1.4 %, so 5 % is over 3 sd.
    floor = 0.2 * math.sqrt(2) * math.sqrt((4800 - 127) / 4800)
    assert d["fit"]["rms_px"] < 1.05 * floor


def test_apply_reads_the_model(fisheye, capsys, tmp_path):
    cal = fisheye / "truth.json"
    (tmp_path / "px.csv").write_text("x_px,y_px\n639.5,511.5\n10,20\n")
    code, out, err = run_cli(["apply", cal, "--to-vectors", tmp_path / "px.csv",
                              "-o", tmp_path / "v.csv"], capsys)
    assert code == 0, err
    rows = (tmp_path / "v.csv").read_text().splitlines()
    v = np.array([float(t) for t in rows[-2].split(",")[-3:]])
    assert np.allclose(v, [0, 0, 1], atol=1e-12)
    # a field angle beyond 90°: the corner pixel of a 124° equidistant lens is at 79°
    v = np.array([float(t) for t in rows[-1].split(",")[-3:]])
    assert 0 < v[2] < math.cos(math.radians(70))


def test_the_models_are_listed(capsys):
    code, out, err = run_cli(["calibrate-sky", "--camera-model", "list"], capsys)
    assert code == 0
    assert "brown" in out and "kannala-brandt" in out and "k1, k2, k3, k4" in out


def test_an_unknown_camera_model_in_a_file_is_refused(fisheye, capsys, tmp_path):
    d = json.loads((fisheye / "truth.json").read_text())
    d["camera_model"] = "fishy"
    (tmp_path / "c.json").write_text(json.dumps(d))
    (tmp_path / "px.csv").write_text("x_px,y_px\n1,2\n")
    code, out, err = run_cli(["apply", tmp_path / "c.json", "--to-vectors", tmp_path / "px.csv",
                              "-o", tmp_path / "v.csv"], capsys)
    assert code == 2
    assert "camera_model 'fishy'" in err and not (tmp_path / "v.csv").exists()


def test_a_brown_term_with_the_fisheye_is_refused(capsys, tmp_path):
    code, out, err = run_cli(SIM[:1] + ["--camera-model", "kannala-brandt", "--fov-deg", "120",
                                        "--q1", "1e-9", "-o", tmp_path / "x.csv"], capsys)
    assert code == 2
    assert "--q1 is not a parameter of the kannala-brandt camera model" in err


def test_the_fisheye_exports_to_cv2_fisheye_exactly(fisheye, capsys, tmp_path):
    cv2 = pytest.importorskip("cv2")
    code, out, err = run_cli(["export", fisheye / "truth.json", "--to", "opencv",
                              "-o", tmp_path / "cam.json"], capsys)
    assert code == 0, err
    cam = json.loads((tmp_path / "cam.json").read_text())
    assert "fisheye" in cam["model"]
    K, D = np.array(cam["camera_matrix"]), np.array(cam["dist_coeffs"])
    truth = Calibration.load(fisheye / "truth.json")
    V = grid_directions(truth)
    V = V[V[:, 2] > 0.05]  # OpenCV's fisheye stops at 90 deg off the axis
    ours = truth.vector_to_pixel(V)
    theirs, _ = cv2.fisheye.projectPoints(V.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D)
    assert np.abs(theirs.reshape(-1, 2) - ours).max() < 1e-4


def test_no_tan_sip_of_a_fisheye(fisheye, capsys, tmp_path):
    code, out, err = run_cli(["export", fisheye / "truth.json", "--to", "fits-sip",
                              "--image", "sim00", "-o", tmp_path / "x.wcs"], capsys)
    assert code == 2
    assert "kannala-brandt calibration has no fits-sip form" in err
    assert not (tmp_path / "x.wcs").exists()


def test_brown3_exports_to_opencv_exactly(capsys, tmp_path):
    cv2 = pytest.importorskip("cv2")
    from starcal.cli import main
    assert main(["simulate-sky", "--camera-model", "brown3", "--resolution", "1024x768",
                 "--q1", "3e-9", "--q3", "-2e-21", "--p1", "2e-7", "--images", "3",
                 "--stars", "10", "--seed", "2", "-o", str(tmp_path / "m.csv"),
                 "--truth", str(tmp_path / "t.json")]) == 0
    code, out, err = run_cli(["export", tmp_path / "t.json", "--to", "opencv",
                              "-o", tmp_path / "cam.json"], capsys)
    assert code == 0, err
    cam = json.loads((tmp_path / "cam.json").read_text())
    truth = Calibration.load(tmp_path / "t.json")
    V = grid_directions(truth)
    ours = truth.vector_to_pixel(V)
    theirs, _ = cv2.projectPoints(V, np.zeros(3), np.zeros(3), np.array(cam["camera_matrix"]),
                                  np.array(cam["dist_coeffs"]))
    assert np.abs(theirs.reshape(-1, 2) - ours).max() < 1e-6
