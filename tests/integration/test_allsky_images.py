"""A real 180° all-sky frame from raw pixels to a calibration (shared/data/allsky).

The University of Maryland Observatory's Oculus camera: astrometry.net solves the central
360 px (about 60°) of the 1392 x 1040 frame, and the more-stars passes grow the matches outward
through the fitted Kannala-Brandt model; one frame is enough, its held-out check splits the
stars.  Measured: 41 solve-field stars -> 68, out to 62.6° off the axis; 10-fold-by-stars
held-out RMS 0.158 px over the 64 unflagged stars (k1k2 chosen).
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


def test_one_allsky_frame_end_to_end(tmp_path, capsys):
    out = tmp_path / "a.json"
    code, text, err = run_cli(["calibrate-sky", "--images", FRAME, "--camera-model",
                               "kannala-brandt", "--solve-crop", "360", "--more-stars", "4",
                               "--cache", tmp_path / "cache", "--seed", "1", "-o", out,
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
