"""starcal export: OpenCV (exact, against cv2), FITS TAN-SIP (against astropy.wcs, on the real
night-sky stars), tetra3 / cedar-solve (its model, its nearest camera), and bad input."""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest

import starcal
from starcal.calibration import Calibration
from starcal.cli import main
from starcal.core.pointing import ARCSEC_PER_RAD, angles_between
from starcal.io import export as ex
from starcal.io.matches_csv import read_matches_csv
from starcal.model import camera
from starcal.sky import fit_sky, model_free, simulate_sky
from starcal.sky.data import radec_to_vector, vector_to_radec
from starcal.sky.simulate import DEFAULT_TRUTH

from ..cli import run_cli as _run

LAB = list(starcal.simulate("paper").truth.intrinsics())
SKY = [DEFAULT_TRUTH[n] for n in ("f", "u0", "v0", "q1", "q2", "p1", "p2")] + [1.0, 1.0]
ORDER = ("f", "u0", "v0", "q1", "q2", "p1", "p2", "Dx", "Dy")
MATCHES = Path(__file__).parents[2].parent / "shared" / "data" / "nightsky" / "matches.csv"
RES_SKY = (1024, 768)


def _with(intr, **kw):
    out = list(intr)
    for k, v in kw.items():
        out[ORDER.index(k)] = v
    return out


def _detector(res, n=(65, 65)):
    x, y = np.meshgrid(np.linspace(-0.5, res[0] - 0.5, n[0]),
                       np.linspace(-0.5, res[1] - 0.5, n[1]))
    return x.ravel(), y.ravel()


# -- OpenCV -----------------------------------------------------------------------------------
@pytest.mark.parametrize("intr,res", [
    (LAB, (1024, 1024)),
    # unequal pixels and distortion 10 times the paper's
    (_with(LAB, Dy=6.05e-3, q1=-4e-4, p1=2e-4, p2=-3e-4), (1024, 1024)),
    (SKY, RES_SKY),
    (_with(SKY, Dy=0.93), RES_SKY),
])
def test_cv2_project_points_reproduces_our_pixels(intr, res):
    cv2 = pytest.importorskip("cv2")
    cv = ex.opencv_camera(intr, res)
    assert cv["camera_matrix"].shape == (3, 3) and cv["dist_coeffs"].shape == (5,)
    assert cv["image_size"] == list(res)
    x, y = _detector(res)
    V = camera.unproject(x, y, *intr).V
    img, _ = cv2.projectPoints(V.reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                               cv["camera_matrix"], cv["dist_coeffs"])
    assert np.abs(img.reshape(-1, 2) - np.column_stack([x, y])).max() < 1e-6
    # Converged undistortPoints gives our directions back (OpenCV's default stops after 5
    # iterations: the criteria ask for convergence).
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-15)
    n = cv2.undistortPoints(np.column_stack([x, y]).reshape(-1, 1, 2), cv["camera_matrix"],
                            cv["dist_coeffs"], None, None, criteria=crit).reshape(-1, 2)
    W = np.column_stack([n, np.ones(len(n))])
    W /= np.linalg.norm(W, axis=1, keepdims=True)
    assert angles_between(W, V).max() * ARCSEC_PER_RAD < 1e-6


def test_cli_opencv_file_reproduces_the_calibration(tmp_path, capsys):
    cv2 = pytest.importorskip("cv2")
    d = tmp_path
    assert main(["simulate", "--seed", "4", "-o", str(d / "d.csv")]) == 0
    assert main(["calibrate", str(d / "d.csv"), "--method", "lm", "-o", str(d / "c.json")]) == 0
    code, out, err = _run(["export", d / "c.json", "--to", "opencv", "-o", d / "cam.json"],
                          capsys)
    assert code == 0 and err == "" and "OpenCV camera (exact)" in out
    cam = json.loads((d / "cam.json").read_text())
    cal = Calibration.load(d / "c.json")
    x, y = _detector((1024, 1024), (33, 33))
    V = cal.pixel_to_vector(x, y)
    img, _ = cv2.projectPoints(V.reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                               np.array(cam["camera_matrix"]), np.array(cam["dist_coeffs"]))
    assert np.abs(img.reshape(-1, 2) - np.column_stack([x, y])).max() < 1e-6
    assert cam["image_size"] == [1024, 1024]
    # -o -: the JSON alone on stdout, the note on stderr.
    code, out, err = _run(["export", d / "c.json", "--to", "opencv", "-o", "-"], capsys)
    assert code == 0 and json.loads(out) == cam | {"source": str(d / "c.json")}
    assert "OpenCV camera" in err


# -- FITS TAN-SIP ---------------------------------------------------------------------------
@pytest.mark.parametrize("intr", [LAB, _with(LAB, Dy=6.05e-3), SKY, _with(SKY, q2=0.0)])
def test_reverse_sip_is_our_distortion_exactly(intr):
    p = dict(zip(ORDER, intr))
    AP, BP, order = ex.reverse_sip(intr)
    assert order == (5 if p["q2"] else 3)
    U, V = np.random.default_rng(0).uniform(-1000, 1000, (2, 50))
    dx, dy = camera.distortion(U * p["Dx"], V * p["Dy"], p["q1"], p["q2"], p["p1"], p["p2"])
    np.testing.assert_allclose(ex.eval_sip(AP, U, V), dx / p["Dx"], rtol=1e-12,
                               atol=1e-12 * np.abs(dx).max())
    np.testing.assert_allclose(ex.eval_sip(BP, U, V), dy / p["Dy"], rtol=1e-12,
                               atol=1e-12 * np.abs(dy).max())


def test_forward_sip_order_is_the_smallest_within_the_tolerance():
    errs = [ex.forward_sip(SKY, RES_SKY, k)[2] for k in range(2, 7)]
    hdr, info = ex.tan_sip_header(SKY, np.eye(3), RES_SKY)
    k = info["sip_order"]
    assert errs[k - 2] <= 0.005 and (k == 2 or errs[k - 3] > 0.005)
    assert hdr["A_ORDER"] == k and hdr["AP_ORDER"] == 5
    with pytest.raises(ValueError, match="no SIP order up to 3"):
        ex.tan_sip_header(_with(LAB, q1=-1e-3), np.eye(3), (1024, 1024), max_error_px=1e-9,
                          max_order=3)
    # Without distortion: plain TAN.
    hdr, info = ex.tan_sip_header(_with(SKY, q1=0, q2=0, p1=0, p2=0), np.eye(3), RES_SKY)
    assert hdr["CTYPE1"] == "RA---TAN" and "A_ORDER" not in hdr


def _wcs(path_or_header):
    from astropy.io import fits
    from astropy.wcs import WCS

    hdr = (fits.getheader(path_or_header) if isinstance(path_or_header, (str, Path))
           else fits.Header(path_or_header))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a malformed header warns
        # ... and so does a header without data (NAXIS 0), astrometry.net's .wcs as well:
        warnings.filterwarnings("ignore", message="The WCS transformation has more axes")
        return WCS(hdr)


def _check_wcs(w, intr, R, s_sky, tol_px=0.01):
    xm, ym = camera.project(s_sky @ R.T, *intr)
    ra, dec = (np.degrees(a) for a in vector_to_radec(s_sky))
    px = np.column_stack(w.all_world2pix(ra, dec, 0, tolerance=1e-10, maxiter=100))
    err = np.hypot(px[:, 0] - xm, px[:, 1] - ym)
    assert err.max() < tol_px, err.max()
    # And back: the pixels' sky positions are the stars', to the same tolerance (in arcsec).
    ra2, dec2 = w.all_pix2world(xm, ym, 0)
    back = radec_to_vector(np.radians(ra2), np.radians(dec2))
    arcsec_per_px = math.degrees(intr[7] / intr[0]) * 3600
    assert (angles_between(back, s_sky) * ARCSEC_PER_RAD).max() < tol_px * arcsec_per_px
    return err.max()


@pytest.mark.skipif(not MATCHES.is_file(), reason=f"real night-sky matches not at {MATCHES}")
def test_fits_sip_of_the_real_night_sky_reproduces_the_calibrations_pixels(tmp_path, capsys):
    m = read_matches_csv(MATCHES)
    fit = fit_sky(m, RES_SKY, model_free(("q1",)), seed=0)
    cal_path = tmp_path / "sky.json"
    Calibration.from_result(fit).save(cal_path)
    cal = Calibration.load(cal_path)
    worst = 0.0
    for k, name in enumerate(fit.details.image_names):
        out = tmp_path / f"{name}.wcs"
        code, text, err = _run(["export", cal_path, "--to", "fits-sip", "--image", name,
                                "-o", out], capsys)
        assert code == 0 and err == "", err
        assert f"image {name}" in text and "SIP order 3" in text
        w = _wcs(out)
        R = np.array(cal.extra["attitudes"][k]["R_sky_to_sensor"])
        idx = m.image == k
        worst = max(worst, _check_wcs(w, cal.intrinsics(), R, m.directions[idx]))
        # The principal point's pixel is the boresight; FITS pixels are 1-based.
        ra, dec = w.all_pix2world([fit.params["u0"]], [fit.params["v0"]], 0)
        bore = np.degrees(vector_to_radec(R[2]))
        assert abs(ra[0] - bore[0] % 360) < 1e-9 and abs(dec[0] - bore[1]) < 1e-9
        from astropy.io import fits

        h = fits.getheader(out)
        assert h["CRPIX1"] == fit.params["u0"] + 1 and (h["IMAGEW"], h["IMAGEH"]) == RES_SKY
    assert worst < 0.01


@pytest.mark.parametrize("dy", [1.0, 1.07])
def test_fits_sip_of_simulated_full_distortion_and_unequal_pixels(dy):
    sim = simulate_sky(3, 40, 0.0, seed=5)
    intr = _with(SKY, Dy=dy)
    for k in range(3):
        hdr, info = ex.tan_sip_header(intr, sim.attitudes[k], RES_SKY)
        assert info["sip_max_error_px"] <= 0.005
        _check_wcs(_wcs(hdr), intr, sim.attitudes[k],
                   sim.matches.directions[sim.matches.image == k])


# -- tetra3 / cedar-solve ---------------------------------------------------------------------
def test_tetra3_transcription_matches_cedar_solve_where_installed():
    # Runs where cedar-solve is importable (it is no dependency of starcal); the transcription
    # was checked so against the cedar-solve 0.5.1 sources the comment in io/export.py cites.
    t3 = pytest.importorskip("tetra3.tetra3")
    res, k, fov = RES_SKY, -0.05, 11.4
    xy = np.random.default_rng(0).uniform([0, 0], [1023, 767], (40, 2))
    yx = xy[:, ::-1] + 0.5  # tetra3: (y, x), (0.5, 0.5) is the top-left pixel's centre
    u = t3._undistort_centroids(yx, (768, 1024), k)
    # tetra3 computes in float32: 2e-4 px is its own precision.
    np.testing.assert_allclose(u[:, ::-1] - 0.5, ex.tetra3_undistort(xy, res, k), atol=2e-4)
    V = t3._compute_vectors(u, (768, 1024), math.radians(fov))  # (boresight, -x, -y)
    ours = np.column_stack([-V[:, 1], -V[:, 2], V[:, 0]])
    np.testing.assert_allclose(ex.tetra3_project(ours, res, fov, k), xy, atol=2e-4)


def test_tetra3_model_round_trips_and_its_nearest_camera_is_found():
    res = RES_SKY
    xy = np.random.default_rng(1).uniform([0, 0], [1023, 767], (50, 2))
    # tetra3_project inverts tetra3_undistort: project the undistorted pinhole directions.
    k, fov = 0.03, 11.4
    u = ex.tetra3_undistort(xy, res, k)
    F = 512 / math.tan(math.radians(fov) / 2)
    V = np.column_stack([u - [511.5, 383.5], np.full(len(u), F)])
    np.testing.assert_allclose(ex.tetra3_project(V, res, fov, k), xy, atol=1e-9)
    # A pinhole centred on the detector is a tetra3 camera with k = 0.
    exact = ex.tetra3_equivalent(_with(SKY, q1=0, q2=0, p1=0, p2=0, u0=511.5, v0=383.5, f=F),
                                 res)
    assert abs(exact["fov_deg"] - fov) < 1e-6 and abs(exact["k"]) < 1e-7
    assert exact["max_error_px"] < 1e-6
    radial = _with(SKY, q2=0.0, p1=0.0, p2=0.0)
    out = ex.tetra3_equivalent(radial, res)
    assert 11.3 < out["fov_deg"] < 11.5 and out["max_error_px"] < 0.1
    # To first order tetra3's k is q1 (w/2)² and its FOV 2 atan((w/2)(1 − k)/f).
    k1 = radial[3] * 512**2
    assert out["k"] == pytest.approx(k1, rel=0.02) == out["first_order_k"]
    assert out["fov_deg"] == pytest.approx(
        math.degrees(2 * math.atan(512 * (1 - k1) / radial[0])), abs=1e-3)
    # Without tetra3's attitude the principal point's offset from the centre stays.
    assert ex.tetra3_equivalent(radial, res, fit_rotation=False)["max_error_px"] > 1.0
    # Tangential terms are beyond tetra3's model: the error grows.
    assert ex.tetra3_equivalent(SKY, res)["max_error_px"] > out["max_error_px"]


@pytest.mark.skipif(not MATCHES.is_file(), reason=f"real night-sky matches not at {MATCHES}")
def test_cli_tetra3_prints_the_worst_error(tmp_path, capsys):
    fit = fit_sky(read_matches_csv(MATCHES), RES_SKY, model_free(("q1",)), seed=0)
    Calibration.from_result(fit).save(tmp_path / "sky.json")
    code, out, err = _run(["export", tmp_path / "sky.json", "--to", "tetra3", "-o",
                           tmp_path / "t3.json"], capsys)
    assert code == 0 and err == ""
    d = json.loads((tmp_path / "t3.json").read_text())
    # Measured on the real camera: FOV 11.4234 deg, k +9.0e-4, worst 0.037 px.
    assert d["fov_deg"] == pytest.approx(11.423, abs=0.005)
    assert 5e-4 < d["distortion"] < 1.3e-3 and d["max_error_px"] < 0.1
    assert f"worst approximation error over the detector {d['max_error_px']:.3g} px" in out


def test_cli_tetra3_refuses_a_lab_calibration_it_cannot_hold(tmp_path, capsys):
    """Issue 21, item 5: the paper's lab sensor (principal point near a corner) used to export
    with a worst error of 10.6 px and exit 0; the error now exceeds the calibration's own noise
    (noise_px, 0.036 px), so it is exit 2, one line naming why, and nothing written."""
    data, calib, t3 = tmp_path / "lab.csv", tmp_path / "lab.json", tmp_path / "t3.json"
    assert main(["simulate", "--preset", "paper", "--noise", "0.04", "--points", "197",
                 "--seed", "1", "-o", str(data)]) == 0
    assert main(["calibrate", str(data), "--method", "lm", "--seed", "0",
                 "-o", str(calib)]) == 0
    code, out, err = _run(["export", calib, "--to", "tetra3", "-o", t3], capsys)
    assert code == 2 and err.count("\n") == 1 and not t3.exists(), err
    assert "misplaces stars by up to 10.6 px" in err
    assert "above the calibration's own noise (noise_px 0.036" in err
    assert "principal point (988.0, 996.4) px lies 680 px from the centre" in err
    assert "--to opencv is exact" in err


def test_tetra3_tolerance_is_the_files_noise_else_its_rms():
    stub = type("Cal", (), {"fit": {"noise_px": 0.05, "rms_px": 0.07}})
    assert ex.tetra3_tolerance(stub) == (0.05, "noise_px")
    stub.fit = {"rms_px": 0.07, "noise_px": None}
    assert ex.tetra3_tolerance(stub) == (0.07, "rms_px")
    stub.fit = {"rms_px": 0.0}
    assert ex.tetra3_tolerance(stub) is None  # no bound to check against: as before


# -- bad input ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def calibrations(tmp_path_factory):
    d = tmp_path_factory.mktemp("export")
    sim = starcal.simulate("paper", noise_px=0.04, seed=6)
    lab = starcal.calibrate(sim.data, "lm", seed=0)
    Calibration.from_result(lab).save(d / "lab.json")
    s = simulate_sky(2, 20, 0.1, seed=2, truth={"q2": 0, "p1": 0, "p2": 0})
    sky = fit_sky(s.matches, RES_SKY, model_free(("q1",)), seed=0)
    Calibration.from_result(sky).save(d / "sky.json")
    return d


@pytest.mark.parametrize("argv,words", [
    (["lab.json", "--to", "fits-sip", "-o", "x.wcs"],
     "lab.json: a lab calibration has no attitude on the sky"),
    (["sky.json", "--to", "fits-sip", "--image", "sim07", "-o", "x.wcs"],
     "--image 'sim07': no such image in"),
    (["sky.json", "--to", "fits-sip", "-o", "x.wcs"], "needs --image NAME: the calibration "
     "has 2 images (sim00, sim01)"),
    (["sky.json", "--to", "sip", "-o", "x.wcs"], "argument --to: invalid choice: 'sip'"),
    (["sky.json", "--to", "opencv", "--image", "sim00", "-o", "x.json"],
     "--image names a night-sky image for --to fits-sip"),
    (["sky.json", "--to", "fits-sip", "--image", "sim00", "-o", "-"],
     "-o -: a FITS file is binary"),
    (["none.json", "--to", "opencv", "-o", "x.json"], "none.json: no such file"),
])
def test_bad_input_is_exit_2_and_one_line_and_nothing_written(calibrations, argv, words,
                                                              capsys, monkeypatch):
    monkeypatch.chdir(calibrations)
    code, out, err = _run(["export", *argv], capsys)
    assert code == 2 and err.count("\n") == 1 and words in err, err
    assert not (calibrations / "x.wcs").exists() and not (calibrations / "x.json").exists()


def test_a_calibration_marked_not_converged_needs_force(calibrations, tmp_path, capsys):
    d = json.loads((calibrations / "lab.json").read_text())
    d["fit"]["converged"] = False
    (tmp_path / "bad.json").write_text(json.dumps(d))
    code, out, err = _run(["export", tmp_path / "bad.json", "--to", "opencv", "-o",
                           tmp_path / "c.json"], capsys)
    assert code == 3 and "--force" in err and not (tmp_path / "c.json").exists()
    code, out, err = _run(["export", tmp_path / "bad.json", "--to", "opencv", "--force", "-o",
                           tmp_path / "c.json"], capsys)
    assert code == 0 and "WARNING" in err and (tmp_path / "c.json").exists()


def test_pinhole_fits_export_says_plain_tan_not_sip_order_0(tmp_path, capsys):
    # Issue 21.12: a pinhole's export said "SIP order 0", as if SIP had failed.
    sim = simulate_sky(3, 20, 0.05, seed=4)
    fit = fit_sky(sim.matches, RES_SKY, seed=0)  # the pinhole f, u0, v0
    path = tmp_path / "pin.json"
    Calibration.from_result(fit).save(path)
    code, text, err = _run(["export", path, "--to", "fits-sip", "--image", "sim00",
                            "-o", tmp_path / "p.wcs"], capsys)
    assert code == 0 and err == "", err
    assert "no distortion: a plain TAN header" in text and "SIP order 0" not in text
    assert "FITS TAN WCS of image sim00" in text
