"""Night-sky calibration on the real matches of shared/data/nightsky, and the CLI end to end."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from starcal.calibration import Calibration
from starcal.cli import main
from starcal.io.matches_csv import format_matches_csv, read_matches_csv
from starcal.sky import select_model
from starcal.sky.simulate import simulate_sky

MATCHES = Path(__file__).parents[2].parent / "shared" / "data" / "nightsky" / "matches.csv"
RES = (1024, 768)
needs_data = pytest.mark.skipif(not MATCHES.is_file(),
                                reason=f"real night-sky matches not found at {MATCHES} "
                                       "(CI keeps a copy of shared/ beside the clone)")


@pytest.fixture(scope="module")
def selection():
    if not MATCHES.is_file():
        pytest.skip(f"real night-sky matches not found at {MATCHES}")
    return select_model(read_matches_csv(MATCHES), RES)


@needs_data
def test_real_matches_choose_a_model_that_generalises(selection):
    chosen = selection.best
    assert all(c.fit.success and c.cv.converged for c in selection.candidates)
    # The bar: the chosen model's leave-one-image-out RMS beats the pinhole (f and
    # principal point only) and is not worse than the full model.
    assert chosen.held_out_rms_px < selection["pinhole"].held_out_rms_px
    assert chosen.held_out_rms_px <= selection["full"].held_out_rms_px
    # Sanity of the real fit: 116 stars in 5 images; cedar-solve's own per-image fits (FOV plus
    # one radial term) report 5.9-7.5 arcsec, so a joint fit with one shared camera cannot be
    # far outside that band (at f ≈ 5100 px, 1 px ≈ 40 arcsec).
    f = chosen.fit
    assert f.n_points == 116 and len(f.details.attitudes) == 5
    assert 4.0 < f.rms_arcsec < 9.0
    assert f.rms_arcsec == pytest.approx(f.rms_px / f.params["f"] * 206264.8, rel=0.02)
    # Horizontal field of view implied by f: the solver said 11.42 deg.
    fov = math.degrees(2 * math.atan(RES[0] / 2 / f.params["f"]))
    assert fov == pytest.approx(11.42, abs=0.05)
    # Fitting more terms never raises the in-sample RMS (nested models, same optimum search).
    assert selection["full"].fit.rms_px <= selection["q1"].fit.rms_px + 1e-9
    assert selection["q1"].fit.rms_px <= selection["pinhole"].fit.rms_px + 1e-9


@needs_data
def test_cli_on_real_matches(tmp_path, capsys):
    out = tmp_path / "calib.json"
    rc = main(["calibrate-sky", str(MATCHES), "--resolution", "1024x768", "--fov-deg", "11.4",
               "-o", str(out)])
    text = capsys.readouterr().out
    assert rc == 0
    for needle in ("RMS", "arcsec", "leave-one-image-out RMS", "<- chosen",
                   "2019-07-29T204726_Alt40_Azi-135_Try1"):
        assert needle in text
    d = json.loads(out.read_text())
    assert d["format"] == "starcal.calibration/1"
    assert set(d["parameters"]) == {"f", "u0", "v0", "q1", "q2", "p1", "p2"}  # no phi, alpha
    assert d["sensor"]["resolution_px"] == [1024, 768]
    assert len(d["attitudes"]) == 5 and d["fit"]["converged"] is True
    assert d["cross_validation"]["rms_inliers_px"] == pytest.approx(
        [c for c in d["model_selection"]["candidates"]
         if c["name"] == d["model_selection"]["chosen"]][0]["held_out_rms_px"])
    # The file is usable: each image's catalogue stars through its attitude land on their
    # centroids to the fit's RMS.
    cal = Calibration.load(out)
    m = read_matches_csv(MATCHES)
    R = np.array([a["R_sky_to_sensor"] for a in d["attitudes"]])
    V = np.einsum("nij,nj->ni", R[m.image], m.directions)
    px = cal.vector_to_pixel(V)
    assert math.sqrt(np.mean(np.sum((px - m.xy) ** 2, axis=1))) == pytest.approx(
        d["fit"]["rms_px"], rel=1e-9)


def _write(tmp_path, text, name="m.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("body, expected", [
    ("image,x_px,y_px,ra_deg,dec_deg\na,1,2,3,95\n", "m.csv, line 2: dec_deg 95 is outside"),
    ("image,x_pix,y_px,ra_deg,dec_deg\na,1,2,3,4\n", "did you mean 'x_px'"),
    ("image,x_px,y_px,ra_deg,dec_deg\na,1,2,3,4\na,x,2,3,4\n", "line 3: x_px 'x' is not a number"),
])
def test_cli_bad_files_exit_2_and_write_nothing(tmp_path, capsys, body, expected):
    out = tmp_path / "calib.json"
    rc = main(["calibrate-sky", str(_write(tmp_path, body)), "--resolution", "1024x768",
               "-o", str(out)])
    err = capsys.readouterr().err
    assert rc == 2
    assert expected in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == [tmp_path / "m.csv"]


def test_cli_simulated_checks(tmp_path, capsys):
    sim = simulate_sky(3, 12, 0.1, seed=2)
    text = format_matches_csv(sim.matches)
    good = _write(tmp_path, text, "good.csv")
    out = tmp_path / "c.json"
    assert main(["calibrate-sky", str(good), "--resolution", "1024x768", "--model", "q1",
                 "-o", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["fit"]["model"] == ["f", "u0", "v0", "q1"] and "model_selection" not in d
    capsys.readouterr()
    # No size anywhere: say so.
    assert main(["calibrate-sky", str(good)]) == 2
    assert "pass --resolution" in capsys.readouterr().err
    # Too few stars in one image (drop all but 3 of sim01's).
    lines = text.splitlines()
    keep = [ln for ln in lines if not ln.startswith("sim01")] + [
        ln for ln in lines if ln.startswith("sim01")][:3]
    few = _write(tmp_path, "\n".join(keep) + "\n", "few.csv")
    assert main(["calibrate-sky", str(few), "--resolution", "1024x768",
                 "-o", str(tmp_path / "x.json")]) == 2
    assert "image 'sim01' has only 3 matched star(s)" in capsys.readouterr().err
    # Centroids off a too-small detector.
    assert main(["calibrate-sky", str(good), "--resolution", "640x480"]) == 2
    assert "wrong --resolution?" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()
