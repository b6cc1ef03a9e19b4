"""Issue 21, the sky's promises at the edges: an image inconsistent with the others is never kept
silently (exit 3 naming it), and one view under two names is refused (exit 2 naming both).

The CSV and .corr cases use the real tetra3 matches and feb16 files (skipped without them); the
one --images case that plate-solves (four images, one of them written bottom-up) needs
astrometry.net, as test_images_cli.py's do.
"""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from starcal.imaging import platesolve
from tests.cli import run_cli

SHARED = Path(__file__).resolve().parents[3] / "shared" / "data"
CEDAR = SHARED / "nightsky" / "matches.csv"
IMAGES = SHARED / "nightsky" / "images"
FEB16 = SHARED / "astrometry-net" / "feb16"
BAD = "2019-07-29T204726_Alt40_Azi135_Try1"
needs_cedar = pytest.mark.skipif(not CEDAR.is_file(), reason=f"no tetra3 matches at {CEDAR}")
needs_feb16 = pytest.mark.skipif(not FEB16.is_dir(), reason=f"no astrometry.net files at {FEB16}")
HAVE_SOLVER = shutil.which("solve-field") is not None and shutil.which("query-starkd") is not None


def _rows():
    with open(CEDAR, newline="") as f:
        return list(csv.reader(f))


def _write(path: Path, rows) -> Path:
    with open(path, "w", newline="") as f:
        csv.writer(f).writerows(rows)
    return path


def _edit(path: Path, image: str, change) -> Path:
    """matches.csv with ``change(row)`` applied to every row of ``image``."""
    head, *rows = _rows()
    return _write(path, [head] + [change(list(r)) if r[0] == image else r for r in rows])


def _scaled(r):  # the awk: pixels scaled by 1/2 about the centre
    r[1] = f"{511.5 + (float(r[1]) - 511.5) / 2:.4f}"
    r[2] = f"{383.5 + (float(r[2]) - 383.5) / 2:.4f}"
    return r


def _flipped(r):  # rows bottom-up: y -> (h - 1) - y
    r[2] = f"{767 - float(r[2]):.4f}"
    return r


@needs_cedar
def test_one_scaled_image_exits_3_naming_it(tmp_path, capsys):
    # It exited 0 with "converged": true at RMS 87.9 px, the image's attitude meaningless.
    bad = _edit(tmp_path / "bad.csv", BAD, _scaled)
    cal = tmp_path / "x.json"
    code, out, err = run_cli(["calibrate-sky", bad, "--resolution", "1024x768", "--model", "q1",
                              "--seed", "1", "-o", cal], capsys)
    assert code == 3
    line = next(ln for ln in err.splitlines() if "stars are flagged" in ln)
    assert f"image {BAD!r}: 26 of its 27 stars are flagged" in line
    assert "remove the image" in line
    assert json.loads(cal.read_text())["fit"]["converged"] is False
    # So export refuses to write the image's WCS (it wrote one).
    wcs = tmp_path / "x.wcs"
    code, _, err = run_cli(["export", cal, "--to", "fits-sip", "--image", BAD, "-o", wcs], capsys)
    assert code == 3 and "converged" in err and not wcs.exists()


@needs_cedar
def test_the_good_images_alone_still_pass(tmp_path, capsys):
    # The control: the same command on the unedited matches.
    code, _, err = run_cli(["calibrate-sky", CEDAR, "--resolution", "1024x768", "--model", "q1",
                            "--seed", "1"], capsys)
    assert code == 0, err
    assert "stars are flagged" not in err and "mirrored" not in err


@needs_cedar
def test_one_mirrored_image_is_named(tmp_path, capsys):
    # The mirrored warning fired only when every image was mirrored.
    bad = _edit(tmp_path / "flip.csv", BAD, _flipped)
    code, _, err = run_cli(["calibrate-sky", bad, "--resolution", "1024x768", "--model", "q1",
                            "--seed", "1"], capsys)
    assert code == 3
    line = next(ln for ln in err.splitlines() if "mirrored" in ln)
    assert f"image {BAD!r}" in line and "rows flipped" in line


@needs_cedar
def test_an_image_repeated_under_a_new_name_is_refused(tmp_path, capsys):
    head, *rows = _rows()
    copy = [["copy"] + r[1:] for r in rows if r[0] == BAD]
    dup = _write(tmp_path / "dup.csv", [head] + rows + copy)
    cal = tmp_path / "x.json"
    code, out, err = run_cli(["calibrate-sky", dup, "--resolution", "1024x768", "-o", cal], capsys)
    assert code == 2 and out == "" and not cal.exists()
    assert err == (f"starcal: error: {dup}: image 'copy' and image {BAD!r} hold the same 27 stars "
                   "at the same pixels (within 0.01 px): one view given twice would count as two "
                   "(its held-out error in-sample, every stderr too small); give each image "
                   "once\n")


@needs_cedar
def test_the_same_pointing_under_another_catalogue_rounding_is_refused(tmp_path, capsys):
    # The same view re-solved: catalogue places to 4 decimals (not the file's 7), so the stars'
    # identities differ, but the optical axes agree to far better than 1e-4 deg.
    head, *rows = _rows()
    copy = [["copy", r[1], r[2], f"{float(r[3]):.4f}", f"{float(r[4]):.4f}", r[5]]
            for r in rows if r[0] == BAD]
    dup = _write(tmp_path / "dup.csv", [head] + rows + copy)
    code, out, err = run_cli(["calibrate-sky", dup, "--resolution", "1024x768"], capsys)
    assert code == 2 and out == ""
    assert err.startswith(f"starcal: error: {dup}: image 'copy' and image {BAD!r} point the same "
                          "way") and err.count("\n") == 1


@needs_feb16
def test_a_copied_corr_file_is_refused(tmp_path, capsys):
    # It counted twice: f stderr 8.32 -> 7.57 px, both copies the same held-out RMS.
    d = tmp_path / "corr"
    d.mkdir()
    for p in FEB16.glob("*.corr"):
        shutil.copy(p, d / p.name)
    shutil.copy(d / "2.corr", d / "2b.corr")
    code, out, err = run_cli(["calibrate-sky", d, "--resolution", "1392x1040"], capsys)
    assert code == 2 and out == ""
    assert err.startswith(f"starcal: error: {d / '2b.corr'} and {d / '2.corr'} hold the same 20 "
                          "stars at the same pixels") and err.count("\n") == 1


def test_a_tiff_and_the_same_pixels_as_fits_are_refused(tmp_path, capsys):
    # Different bytes, the same decoded pixels: refused before anything is solved (no solver
    # needed), as two files of the same bytes are.
    import tifffile
    from astropy.io import fits

    rng = np.random.default_rng(0)
    a = rng.integers(0, 4000, size=(48, 64), dtype=np.uint16)
    d = tmp_path / "imgs"
    d.mkdir()
    tifffile.imwrite(d / "a.tiff", a)
    fits.writeto(d / "b.fits", a)
    tifffile.imwrite(d / "c.tiff", rng.integers(0, 4000, size=(48, 64), dtype=np.uint16))
    cal = tmp_path / "x.json"
    code, out, err = run_cli(["calibrate-sky", "--images", d, "--cache", tmp_path / "cache",
                              "-o", cal], capsys)
    assert code == 2 and not cal.exists()
    assert err == (f"starcal: error: {d / 'b.fits'} and {d / 'a.tiff'} hold the same pixels: one "
                   "view given twice would count as two (its held-out error in-sample, every "
                   "stderr too small); give each image once\n")


@pytest.mark.skipif(not HAVE_SOLVER, reason=f"astrometry.net not installed "
                    f"({platesolve.INSTALL_HINT})")
@pytest.mark.skipif(not IMAGES.is_dir(), reason=f"tetra3 images not found at {IMAGES}")
def test_an_image_written_bottom_up_as_fits_exits_3_naming_it(tmp_path, capsys):
    # Three tetra3 TIFFs and a fourth written bottom-up as FITS exited 0 at RMS 279 px (248 px
    # with the default model) with no "mirrored" warning.  (Four images solved once: the one
    # plate-solving test here.)
    import tifffile
    from astropy.io import fits

    d = tmp_path / "imgs"
    d.mkdir()
    for n in ["2019-07-29T204726_Alt40_Azi-135_Try1", "2019-07-29T204726_Alt40_Azi-45_Try1",
              "2019-07-29T204726_Alt40_Azi45_Try1"]:
        shutil.copy(IMAGES / f"{n}.tiff", d / f"{n}.tiff")
    fits.writeto(d / f"{BAD}.fits", tifffile.imread(IMAGES / f"{BAD}.tiff")[::-1])
    code, _, err = run_cli(["calibrate-sky", "--images", d, "--fov-deg", "11.4", "--cache",
                            tmp_path / "cache", "--model", "q1", "--seed", "0"], capsys)
    assert code == 3
    line = next(ln for ln in err.splitlines() if "stars are flagged" in ln)
    assert f"image {BAD!r}" in line and "looks mirrored" in line
