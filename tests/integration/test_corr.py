"""astrometry.net correspondence files (.corr) in, through the CLI: the real feb16 files, a file
written here to check the FITS pixel convention, and what is refused."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from astropy.io import fits

from starcal.cli import main
from starcal.io.corr import read_corr_files
from starcal.io.matches_csv import format_matches_csv
from starcal.sky.fit import fit_sky, model_free
from starcal.sky.simulate import simulate_sky

FEB16 = Path(__file__).resolve().parents[3] / "shared" / "data" / "astrometry-net" / "feb16"
needs_feb16 = pytest.mark.skipif(not FEB16.is_dir(), reason=f"no astrometry.net files at {FEB16}")


def write_corr(path: Path, x, y, ra_deg, dec_deg, *, size=None, weight=None) -> Path:
    """A .corr as solve-field writes it: FITS pixels (first pixel's centre at (1, 1))."""
    n = len(x)
    cols = [fits.Column(name="field_x", format="D", array=np.asarray(x) + 1.0),
            fits.Column(name="field_y", format="D", array=np.asarray(y) + 1.0),
            fits.Column(name="index_ra", format="D", array=ra_deg),
            fits.Column(name="index_dec", format="D", array=dec_deg),
            fits.Column(name="match_weight", format="D",
                        array=np.ones(n) if weight is None else weight)]
    fits.HDUList([fits.PrimaryHDU(), fits.BinTableHDU.from_columns(cols)]).writeto(path)
    if size is not None:
        h = fits.Header()
        h["IMAGEW"], h["IMAGEH"] = size
        fits.PrimaryHDU(header=h).writeto(path.with_suffix(".wcs"))
    return path


@pytest.fixture(scope="module")
def sim():
    return simulate_sky(3, 20, 0.1, seed=9)


@pytest.fixture
def corr_folder(sim, tmp_path):
    m = sim.matches
    for k, name in enumerate(m.names):
        s = m.image == k
        write_corr(tmp_path / f"{name}.corr", m.x[s], m.y[s], np.degrees(m.ra[s]),
                   np.degrees(m.dec[s]), size=(1024, 768))
    return tmp_path


def test_fits_pixels_become_ours(sim, corr_folder):
    m = read_corr_files([corr_folder])
    assert m.names == sim.matches.names and m.resolution_px == (1024, 768)
    np.testing.assert_allclose(m.x, sim.matches.x, atol=1e-9)  # field_x − 1
    np.testing.assert_allclose(m.y, sim.matches.y, atol=1e-9)
    np.testing.assert_allclose(m.ra, sim.matches.ra, atol=1e-12)
    assert m.row_label(25) == f"{corr_folder / 'sim01.corr'}, row 6"
    # The same fit as from the matches CSV of the same stars.
    a = fit_sky(m, (1024, 768), model_free(["q1"]), seed=0)
    b = fit_sky(sim.matches, (1024, 768), model_free(["q1"]), seed=0)
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-8 * np.abs(b.x).max())


def test_cli_on_written_corr_files(corr_folder, capsys):
    out = corr_folder / "c.json"
    files = sorted(str(p) for p in corr_folder.glob("*.corr"))
    assert main(["calibrate-sky", *files, "--model", "q1", "-o", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["sensor"]["resolution_px"] == [1024, 768]  # from the .wcs files
    assert [a["image"] for a in d["attitudes"]] == ["sim00", "sim01", "sim02"]


@needs_feb16
def test_feb16_calibrates_end_to_end(tmp_path, capsys):
    out, rep = tmp_path / "feb16.json", tmp_path / "feb16.html"
    code = main(["calibrate-sky", str(FEB16), "--resolution", "1392x1040", "--seed", "1",
                 "-o", str(out), "--report", str(rep)])
    cap = capsys.readouterr()
    assert code == 0, cap.err
    for needle in ("model selection", "leave-one-image-out RMS", "outliers:"):
        assert needle in cap.out
    d = json.loads(out.read_text())
    assert [a["image"] for a in d["attitudes"]] == ["2", "3", "5", "6", "8", "9"]
    assert d["fit"]["n_points"] == 113 and d["fit"]["loss"] == "cauchy"
    # About 34 arcsec per px (the camera's description): f near 206265 / 34.3 = 6013 px.
    assert abs(d["parameters"]["f"] / 6013 - 1) < 0.02
    for o in d["outliers"]["flagged"]:
        assert set(o) >= {"image", "line", "x_px", "y_px", "ra_deg", "dec_deg", "residual_px",
                          "residual_sigma"}
    text = rep.read_text()
    assert 'id="images"' in text and 'id="model-selection"' in text


@needs_feb16
def test_one_corr_file_with_a_candidate_that_fails(tmp_path, capsys):
    """One image, default model selection: its q2 candidates end on their bounds (not
    believable), and the table still prints (this raised AttributeError: one image has no
    cross-validation), BIC choosing."""
    out = tmp_path / "one.json"
    code = main(["calibrate-sky", str(FEB16 / "2.corr"), "--resolution", "1392x1040",
                 "--seed", "1", "-o", str(out)])
    cap = capsys.readouterr()
    assert code == 0, cap.err
    rows = [r for r in cap.out.splitlines() if r.startswith(("pinhole ", "q1q2 ", "full "))]
    assert len(rows) == 3 and all(r.split()[5] == "-" for r in rows), cap.out
    assert "not believable" in cap.out and "least BIC" in cap.out
    assert json.loads(out.read_text())["model_selection"]["scheme"] == "none"


def _refused(argv, capsys, *words, tmp: Path):
    before = sorted(p.name for p in tmp.iterdir())
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in err, (w, err)
    assert sorted(p.name for p in tmp.iterdir()) == before  # nothing written


def test_bad_corr_input(sim, tmp_path, capsys):
    m = sim.matches
    s = m.image == 0
    good = write_corr(tmp_path / "a.corr", m.x[s], m.y[s], np.degrees(m.ra[s]),
                      np.degrees(m.dec[s]), size=(1024, 768))
    out = tmp_path / "out.json"
    # A FITS file that is not a correspondence table.
    img = tmp_path / "image.corr"
    fits.PrimaryHDU(np.zeros((4, 4))).writeto(img)
    _refused(["calibrate-sky", good, img, "-o", out], capsys, "image.corr",
             "not an astrometry.net correspondence file", tmp=tmp_path)
    img.unlink()
    # Not FITS at all.
    txt = tmp_path / "notes.corr"
    txt.write_text("hello\n")
    _refused(["calibrate-sky", good, txt, "-o", out], capsys, "notes.corr", "not a FITS file",
             tmp=tmp_path)
    txt.unlink()
    # A table with no rows.
    empty = write_corr(tmp_path / "empty.corr", [], [], [], [])
    _refused(["calibrate-sky", good, empty, "-o", out], capsys, "empty.corr", "no rows",
             tmp=tmp_path)
    empty.unlink()
    # Two images of different sizes.
    s = m.image == 1
    other = write_corr(tmp_path / "b.corr", m.x[s], m.y[s], np.degrees(m.ra[s]),
                       np.degrees(m.dec[s]), size=(2048, 1536))
    _refused(["calibrate-sky", good, other, "-o", out], capsys, "b.wcs", "2048x1536",
             "1024x768", "one sensor at one size", tmp=tmp_path)
    _refused(["calibrate-sky", other, "--resolution", "1024x768", "-o", out], capsys, "b.wcs",
             "--resolution is 1024x768", tmp=tmp_path)
    for p in (other, other.with_suffix(".wcs")):
        p.unlink()
    # A .corr beside a CSV.
    csv = tmp_path / "m.csv"
    csv.write_text(format_matches_csv(m))
    _refused(["calibrate-sky", good, csv, "-o", out], capsys, "m.csv", "not both", tmp=tmp_path)
    # A folder without .corr files; no image size anywhere.
    (tmp_path / "none").mkdir()
    _refused(["calibrate-sky", tmp_path / "none", "-o", out], capsys, "no .corr files",
             tmp=tmp_path)
    good.with_suffix(".wcs").unlink()
    _refused(["calibrate-sky", good, "-o", out], capsys, "a.corr", "--resolution",
             tmp=tmp_path)
