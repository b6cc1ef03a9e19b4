"""The command line for the night sky at scale and with apparent places: simulate-sky,
calibrate-sky with --site / weather / --refraction fit, the real tetra3 matches, bad input."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from starcal.calibration import Calibration
from starcal.cli import main
from starcal.io.matches_csv import read_matches_csv

from ..cli import run_cli as _run

MATCHES = Path(__file__).parents[2].parent / "shared" / "data" / "nightsky" / "matches.csv"
needs_data = pytest.mark.skipif(not MATCHES.is_file(),
                                reason=f"real night-sky matches not found at {MATCHES}")
GROUND = ["--site", "52,4.4", "--time-utc", "2019-07-29T20:47:26", "--cadence-s", "20"]


@pytest.fixture(scope="module")
def ground_csv(tmp_path_factory):
    d = tmp_path_factory.mktemp("ground")
    csv, truth = d / "ground.csv", d / "truth.json"
    assert main(["simulate-sky", "--images", "30", "--stars", "25", "--noise", "0.1",
                 "--q2", "0", "--p1", "0", "--p2", "0", *GROUND, "--seed", "7",
                 "-o", str(csv), "--truth", str(truth)]) == 0
    return csv, truth


def test_simulate_sky_writes_times_and_a_truth(ground_csv, capsys):
    csv, truth = ground_csv
    m = read_matches_csv(csv)
    assert m.n_images == 30 and len(m) == 750 and m.resolution_px == (1024, 768)
    assert m.time_utc[0] == "2019-07-29T20:47:26.000000"
    assert m.time_utc[3] == "2019-07-29T20:48:26.000000"  # cadence 20 s
    first = csv.read_text().splitlines()[0]
    assert first.startswith("# starcal simulate-sky --images 30") and "--seed 7" in first
    t = Calibration.load(truth)
    assert t.parameters["f"] == 5114.4 and t.extra["attitude_frame"] == "enu"
    # Standard output, and the same seed gives the same file.
    rc, out, _ = _run(["simulate-sky", "--images", "3", "--stars", "5", "--seed", "1", "-o", "-"],
                      capsys)
    assert rc == 0 and out.splitlines()[1] == "image,x_px,y_px,ra_deg,dec_deg,width_px,height_px"


def test_calibrate_sky_with_site_corrects_and_says_so(ground_csv, tmp_path, capsys):
    csv, truth = ground_csv
    out_json = tmp_path / "c.json"
    rc, out, err = _run(["calibrate-sky", str(csv), "--model", "q1", "--site", "52,4.4",
                         "--pressure-hpa", "1013.25", "-o", str(out_json)], capsys)
    assert rc == 0, err
    assert "apparent places: precession-nutation, annual aberration, diurnal aberration" in out
    assert "refraction constant 58.2 arcsec" in out
    # More than 20 images: 10-fold cross-validation by images, and it says so.
    assert "10-fold by images RMS" in out and "since there are more than 20 images" in out
    d = json.loads(out_json.read_text())
    cv = d["cross_validation"]
    assert cv["scheme"] == "k-fold by images" and cv["k"] == 10
    ap = d["apparent_place"]
    assert ap["attitude_frame"] == "enu" and ap["refraction"] == "weather"
    assert ap["site"] == {"lat_deg": 52.0, "lon_deg": 4.4, "height_m": 0.0}
    assert ap["weather"]["pressure_hpa"] == 1013.25 and ap["times"]["n_images"] == 30
    assert "R_frame_to_sensor" in d["attitudes"][0] and "R_sky_to_sensor" not in d["attitudes"][0]
    assert "East-North-Up" in d["attitude_convention"]
    # Within 3 stderr of the truth (the bias without corrections is the unit tests' subject).
    t = Calibration.load(truth).parameters
    for n in ("f", "u0", "v0"):
        assert abs(d["parameters"][n] - t[n]) < 3 * d["stderr"][n], n


def test_without_times_nothing_is_corrected_and_it_says_so(ground_csv, tmp_path, capsys):
    csv, _ = ground_csv
    plain = tmp_path / "plain.csv"
    lines = csv.read_text().splitlines()
    plain.write_text("\n".join(",".join(l.split(",")[:-1]) for l in lines[1:]) + "\n")
    rc, out, _ = _run(["calibrate-sky", str(plain), "--model", "q1", "-o",
                       str(tmp_path / "p.json")], capsys)
    assert rc == 0 and "refraction and aberration were not corrected" in out
    ap = json.loads((tmp_path / "p.json").read_text())["apparent_place"]
    assert ap["applied"] == [] and ap["refraction"] == "none" and ap["attitude_frame"] == "icrs"


@needs_data
def test_tetra3_refraction_fit(tmp_path, capsys):
    """Must-show: the real tetra3 images with --refraction fit: R between 40 and 75 arcsec, the
    change in f reported, the leave-one-image-out error beside the uncorrected fit's."""
    j = tmp_path / "refr.json"
    rc, out, err = _run(["calibrate-sky", str(MATCHES), "--resolution", "1024x768",
                         "--refraction", "fit", "-o", str(j)], capsys)
    assert rc == 0, err
    d = json.loads(j.read_text())
    ap = d["apparent_place"]
    assert ap["refraction"] == "fit" and 40.0 < ap["refraction_constant_arcsec"] < 75.0
    assert 5 < ap["refraction_constant_stderr_arcsec"] < 30  # 5 images fix R only roughly
    assert set(d["parameters"]) == {"f", "u0", "v0", "q1", "q2", "p1", "p2"}
    assert "refraction" in d["correlation"]["names"]
    m = re.search(r"refraction moves f by ([+-][\d.]+) px = ([+-][\d.]+) of its stderr", out)
    assert m and 1.0 < float(m.group(1)) < 3.0, out  # measured +2.0 px, 5.0 stderr
    m = re.search(r"leave-one-image-out RMS with refraction ([\d.]+) px, without ([\d.]+) px", out)
    assert m, out
    with_r, without = float(m.group(1)), float(m.group(2))
    assert with_r < without  # measured 0.1632 against 0.1674 px
    # The fitted zenith's declination is the site's latitude, about 50° (tetra3's images).
    assert 40 < ap["zenith"][0]["dec_deg"] < 60
    # Each boresight is a catalogue place: refracted by the fitted refraction it is the
    # attitude's optical axis (to 1e-6 arcsec: the inversion's 1e-12 rad and the JSON's
    # degrees), and it is not that axis itself (R tan z is ~40-60 arcsec at these altitudes).
    from starcal.sky.data import radec_to_vector
    from starcal.sky.refraction import Refraction

    z = ap["zenith"][0]
    ref = Refraction(np.array([np.radians(ap["refraction_constant_arcsec"] / 3600)]),
                     np.radians([[z["ra_deg"], z["dec_deg"]]]), np.zeros(5, dtype=np.int64))
    for k, a in enumerate(d["attitudes"]):
        s = radec_to_vector(np.radians(a["boresight_ra_deg"]), np.radians(a["boresight_dec_deg"]))
        V, _ = ref.directions(s[None], np.array([k]), False)
        axis = np.array(a["R_sky_to_sensor"])[2]
        angle = lambda a, b: np.degrees(  # noqa: E731
            np.arctan2(np.linalg.norm(np.cross(a, b)), a @ b)) * 3600
        assert angle(V[0], axis) < 1e-6
        assert angle(s, axis) > 20
    # The attitude convention the file states, taken as written, reproduces every image's
    # RMS (to 1e-9 px: the JSON's digits): the refraction acts on the stars before R.
    assert d["attitude_convention"].startswith("V_sensor = R_sky_to_sensor @ refract(s_J2000)")
    cal = Calibration.load(j)
    m = read_matches_csv(MATCHES)
    V, _ = ref.directions(radec_to_vector(m.ra, m.dec), m.image, False)
    for k, a in enumerate(d["attitudes"]):
        sel = m.image == k
        res = cal.vector_to_pixel(V[sel] @ np.array(a["R_sky_to_sensor"]).T) - m.xy[sel]
        assert abs(np.sqrt(np.mean(np.sum(res**2, axis=1))) - a["rms_px"]) < 1e-9
    # The file's own covariance gives the pointing map it stores (it raised "refraction has no
    # stderr": the correlation holds the refraction, the camera's stderr do not), to the
    # rounding of the stored correlations (measured 4e-6).
    pu = d["pointing_uncertainty"]
    x, y = np.meshgrid(pu["x_px"], pu["y_px"])
    for relative, key in ((True, "relative_arcsec"), (False, "absolute_arcsec")):
        got = cal.pointing_uncertainty(x, y, relative=relative)
        np.testing.assert_allclose(got, np.array(pu[key]), rtol=1e-4)


def test_a_date_beyond_the_iers_table_is_a_warning(tmp_path, capsys):
    csv = tmp_path / "future.csv"
    assert main(["simulate-sky", "--images", "4", "--stars", "12", "--site", "52,4.4",
                 "--time-utc", "2031-01-05T22:00:00", "--seed", "3", "-o", str(csv)]) == 0
    capsys.readouterr()
    rc, out, err = _run(["calibrate-sky", str(csv), "--model", "q1", "--site", "52,4.4"],
                        capsys)
    assert rc == 0 and "beyond the bundled IERS table" in err
    assert "Traceback" not in err


@pytest.mark.parametrize("edit, extra, message", [
    (("2019-07-29T20:47:26Z", "2019-07-29T20:67:26"), [], "line 5: time_utc '2019-07-29T20:67:26' "
     "is not a real date and time"),
    (("2019-07-29T20:47:26Z", ""), [], "line 5: no time_utc, but line 3 of the same image"),
    (None, ["--site", "52,190"], "--site 52,190: longitude 190 is outside [-180, 180]"),
    (None, ["--site", "91,4"], "--site 91,4: latitude 91 is outside [-90, 90]"),
    (None, ["--temperature-c", "5"], "--temperature-c needs --site"),
    (None, ["--humidity", "0.3"], "--humidity needs --site"),
    (None, ["--site", "52,4.4", "--humidity", "2"], "--humidity 2 is outside [0, 1]"),
    (None, ["--site", "52,4.4", "--refraction", "fit"], "--refraction fit is for data without"),
    (None, ["--site=-60,4.4"], "below the horizon"),
    (None, ["--site", "-60,4.4"], "below the horizon"),  # a negative value, not an option
])
def test_bad_apparent_input_is_exit_2_one_line_nothing_written(ground_csv, tmp_path, capsys,
                                                              edit, extra, message):
    csv, _ = ground_csv
    src = csv
    if edit is not None:
        lines = csv.read_text().splitlines()
        lines[4] = lines[4].replace(*edit)  # file line 5: a data row of image sim00
        src = tmp_path / "bad.csv"
        src.write_text("\n".join(lines) + "\n")
    out_json = tmp_path / "out.json"
    rc, out, err = _run(["calibrate-sky", str(src), "--model", "q1", *extra, "-o",
                         str(out_json)], capsys)
    assert rc == 2
    lines = [l for l in err.splitlines() if l.strip()]
    assert len(lines) == 1 and lines[0].startswith("starcal: error: ") and message in lines[0], err
    assert not out_json.exists()


def test_simulate_sky_bad_options(tmp_path, capsys):
    for args, message in ((["--site", "52,4"], "--site needs --time-utc"),
                          (["--pressure-hpa", "900"], "--pressure-hpa needs --site"),
                          (["--time-utc", "noon"], "is not an ISO 8601"),
                          (["--site", "52,4", "--time-utc", "2019-07-29T20:47:26",
                            "--alt-deg", "5,40"], "--alt-deg 5,40"),
                          # Was ignored without a word: altitudes are of ground images.
                          (["--alt-deg", "10,20"], "--alt-deg needs --site")):
        rc, _, err = _run(["simulate-sky", *args, "-o", str(tmp_path / "s.csv")], capsys)
        assert rc == 2 and message in err, (args, err)
        assert not (tmp_path / "s.csv").exists()
