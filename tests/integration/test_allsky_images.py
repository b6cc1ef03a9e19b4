"""A real 180° all-sky frame from raw pixels to a calibration (shared/data/allsky).

The University of Maryland Observatory's Oculus camera: astrometry.net solves the central
360 px (about 60°) of the 1392 x 1040 frame, and the more-stars passes grow the matches outward
through the fitted Kannala-Brandt model; one frame is enough, its held-out check splits the
stars.  Measured: 41 solve-field stars -> 68, out to 62.6° off the axis; 10-fold-by-stars
held-out RMS 0.158 px over the 64 unflagged stars (k1k2 chosen).

Its header's time (DATE-OBS 2015-11-08, TIME-OBS 05:14:54, EXPTIME 25, no TIMESYS) is the
camera clock's local time, EST (UTC-5): read as UTC, the fitted axis points 57° from the zenith
and five stars come out below the horizon; with --utc-offset -5 it points 1.5° from it.
"""

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from tests.cli import run_cli

ALLSKY = Path(__file__).parents[2].parent / "shared" / "data" / "allsky" / "umd-oculus"
FRAME = ALLSKY / "IMG01334.FIT"
HAVE_SOLVER = shutil.which("solve-field") is not None and shutil.which("query-starkd") is not None
pytestmark = [
    pytest.mark.skipif(not HAVE_SOLVER, reason="needs astrometry.net: sudo apt-get install "
                       "--no-install-recommends astrometry.net "
                       "astrometry-data-tycho2-10-19-littleendian"),
    pytest.mark.skipif(not FRAME.is_file(), reason=f"{FRAME} not found"),
]


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """One solve-field cache for the module: the frame is solved once (8-25 s)."""
    return tmp_path_factory.mktemp("allsky-cache")


def test_one_allsky_frame_end_to_end(cache, tmp_path, capsys):
    out = tmp_path / "a.json"
    code, text, err = run_cli(["calibrate-sky", "--images", FRAME, "--camera-model",
                               "kannala-brandt", "--solve-crop", "360", "--more-stars", "4",
                               "--cache", cache, "--seed", "1", "-o", out,
                               "--report", tmp_path / "a.html",
                               "--write-matches", tmp_path / "m.csv"], capsys)
    assert code == 0, err
    d = json.loads(out.read_text())
    assert d["camera_model"] == "kannala-brandt"
    assert d["cross_validation"]["scheme"] == "k-fold by stars"
    # The camera's published calibrations predict hand-picked stars to about 1 px; the held-out
    # stars here are predicted to a fraction of that (0.158 px measured).
    assert d["cross_validation"]["rms_inliers_px"] < 0.3
    # Grown outward from the ~30° crop radius: stars well past it.
    p = d["parameters"]
    rows = [l.split(",") for l in (tmp_path / "m.csv").read_text().splitlines()
            if l and not l.startswith("#")][1:]
    xy = np.array([[float(r[1]), float(r[2])] for r in rows])
    off_axis = np.degrees(np.hypot(xy[:, 0] - p["u0"], xy[:, 1] - p["v0"]) / p["f"])
    assert off_axis.max() > 50.0 and len(rows) > 50
    assert (tmp_path / "a.html").read_text().startswith("<!DOCTYPE html>")


def test_a_narrow_model_needs_two_images(tmp_path, capsys):
    code, text, err = run_cli(["calibrate-sky", "--images", FRAME, "--solve-crop", "360",
                               "--cache", tmp_path / "cache"], capsys)
    assert code == 2
    assert "one image only" in err


def test_the_frame_time_and_a_site_give_apparent_places(cache, tmp_path, capsys):
    out, report = tmp_path / "s.json", tmp_path / "s.html"
    code, text, err = run_cli(["calibrate-sky", "--images", FRAME, "--camera-model",
                               "kannala-brandt", "--solve-crop", "360", "--more-stars", "4",
                               "--cache", cache, "--seed", "1", "--site", "39.002,-76.956",
                               "--utc-offset", "-5", "--model", "k1k2", "-o", out,
                               "--report", report], capsys)
    assert code == 0, err
    # Mid-exposure: TIME-OBS is the start, half the 25 s exposure later, EST -> UTC.
    assert ("image times (UTC): 2015-11-08T10:15:06.500000, 1 of 1 images; from DATE-OBS + "
            "TIME-OBS + clock UTC-5 h (--utc-offset) + EXPTIME/2 (mid-exposure)") in text
    assert "apparent places: precession-nutation, annual aberration, diurnal aberration" in text
    d = json.loads(out.read_text())
    ap = d["apparent_place"]
    assert ap["attitude_frame"] == "enu" and ap["refraction"] == "weather"
    assert ap["site"] == {"lat_deg": 39.002, "lon_deg": -76.956, "height_m": 0.0}
    assert ap["times"]["first"] == "2015-11-08T10:15:06.500000"
    row = d["images"]["images"][0]
    assert row["time_utc"] == "2015-11-08T10:15:06.500000" and "TIME-OBS" in row["time_note"]
    # The attitude maps East-North-Up to the sensor: an all-sky camera looks up.
    axis = np.asarray(d["attitudes"][0]["R_frame_to_sensor"])[2]  # sensor z in ENU
    assert math.degrees(math.asin(axis[2])) > 85.0
    page = report.read_text()
    assert "time UTC" in page and "2015-11-08T10:15:06.5" in page
