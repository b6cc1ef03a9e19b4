"""``starcal calibrate-sky --images``: the eight tetra3 images end to end, and bad input.

The end-to-end tests need astrometry.net (``.ci/run`` installs it) and shared/data/nightsky;
without them they are skipped with the reason.  The eight images are solved once per session
into a temporary cache that the other tests reuse (the cache is keyed by the images' bytes).
The bad-input tests that need no solver run everywhere.
"""

from __future__ import annotations

import contextlib
import io
import json
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from starcal.cli import main
from starcal.io.matches_csv import read_matches_csv
from starcal.sky import initialise, leave_one_image_out, model_free
from starcal.imaging import platesolve

DATA = Path(__file__).parents[2].parent / "shared" / "data" / "nightsky"
IMAGES = DATA / "images"
CEDAR = DATA / "matches.csv"
RES = (1024, 768)
HAVE_SOLVER = shutil.which("solve-field") is not None and shutil.which("query-starkd") is not None
needs_solver = pytest.mark.skipif(
    not HAVE_SOLVER, reason=f"astrometry.net not installed ({platesolve.INSTALL_HINT})")
needs_images = pytest.mark.skipif(not IMAGES.is_dir(),
                                  reason=f"tetra3 images not found at {IMAGES}")


def _cli(argv) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main([str(a) for a in argv])
        except SystemExit as e:  # argparse's own
            code = int(e.code or 0)
    return code, out.getvalue(), err.getvalue()


def _error_lines(err: str) -> list[str]:
    """The stderr lines that are not the progress bar's."""
    return [ln for ln in err.strip().splitlines() if ln and not ln.startswith("[")]


def _loio(m, weights=None) -> float:
    """Leave-one-image-out RMS (px) of matches ``m``: q1 intrinsics fitted to the other images,
    only the held-out image's attitude fitted; least squares, unweighted (as cedar's 0.167)."""
    start = initialise(m, RES, 11.4, seed=0)
    cv = leave_one_image_out(m, RES, model_free(["q1"]), start, seed=0,
                             weights=np.ones(len(m)) if weights is None else weights)
    return cv.rms_px


@pytest.fixture(scope="session")
def e2e(tmp_path_factory):
    """One run of the command on the eight images; its outputs, streams and the cache."""
    if not HAVE_SOLVER:
        pytest.skip(f"astrometry.net not installed ({platesolve.INSTALL_HINT})")
    if not IMAGES.is_dir():
        pytest.skip(f"tetra3 images not found at {IMAGES}")
    d = tmp_path_factory.mktemp("images-e2e")
    paths = {"cache": d / "cache", "json": d / "calib.json", "report": d / "sky.html",
             "matches": d / "matches.csv"}
    t0 = time.perf_counter()
    code, out, err = _cli(["calibrate-sky", "--images", IMAGES, "--fov-deg", "11.4",
                           "--cache", paths["cache"], "-o", paths["json"], "--report",
                           paths["report"], "--write-matches", paths["matches"], "--seed", "0"])
    return dict(paths, code=code, out=out, err=err, seconds=time.perf_counter() - t0)


def test_eight_images_end_to_end(e2e):
    assert e2e["code"] == 0, e2e["err"]
    out = e2e["out"]
    print(out)  # the per-image table, the passes, the report: shown with pytest -s
    # The per-image solve table: all eight solved, each with its matched and final stars.
    rows = [ln for ln in out.splitlines() if ln.startswith("2019-07-29T204726_Alt")]
    solve_rows = [ln for ln in rows if " yes " in ln]
    assert len(solve_rows) == 8
    assert "centroids: gaussian" in out
    assert "pass 0: " in out and "pass 1: " in out and "more stars pass 1: +" in out
    # The fit's own per-image table follows the model selection.
    assert "chosen: " in out and "leave-one-image-out RMS" in out
    cal = json.loads(e2e["json"].read_text())
    assert cal["fit"]["converged"] is True
    assert e2e["report"].stat().st_size > 10_000
    # The file and the report record how the stars were found (they did not: only the
    # terminal said which images were skipped, the centroid method and the passes).
    rec = cal["images"]
    assert [r["image"] for r in rec["images"]] == sorted(p.stem for p in IMAGES.glob("*.tiff"))
    assert all(r["solved"] and r["used"] for r in rec["images"])
    assert rec["centroids"] == "gaussian" and 0 < rec["sigma_extra_px"] < 0.2
    assert [p["pass"] for p in rec["passes"]] == [0, 1]
    assert sum(r["stars"] for r in rec["images"]) == rec["passes"][-1]["stars"] == cal["fit"][
        "n_points"]
    page = e2e["report"].read_text()
    assert 'id="plate-solving"' in page and 'id="passes"' in page
    # Cold cache, one process, all eight solved: the budget is 30 s on this machine
    # (measured 9-18 s); 120 s here so that a loaded CI machine does not fail it.
    assert e2e["seconds"] < 120


def test_pass_counts_are_said(e2e):
    # Star counts per pass (measured: 228 solve-field stars measured, +138 in pass 1).  The
    # bounds leave room for a different solve-field version without hiding a broken pass.
    lines = {ln.split(":")[0]: ln for ln in e2e["out"].splitlines() if ln.startswith("pass ")}
    n0 = int(lines["pass 0"].split()[2])
    n1 = int(lines["pass 1"].split()[2])
    assert 180 <= n0 <= 260 and n1 - n0 >= 80


def test_written_matches_beat_the_bars(e2e):
    """The issue's bars: LOIO of the written matches <= 0.155 px on all eight images and <= 0.140
    px on the images cedar-solve matched (five, not six: matches.csv covers five), where
    cedar's own matches give 0.167 px.  Measured: 0.117 and 0.122 px."""
    m = read_matches_csv(e2e["matches"])
    assert m.n_images == 8 and m.sigma is not None and m.mag is not None
    cal = json.loads(e2e["json"].read_text())
    # The stars the fit used: every star it did not flag.
    assert len(m) == cal["fit"]["n_points"] - len(cal["outliers"]["flagged"])
    all8 = _loio(m)
    assert all8 <= 0.155, all8
    cedar = read_matches_csv(CEDAR)
    five = m.images([k for k, n in enumerate(m.names) if n in set(cedar.names)])
    assert five.n_images == 5
    assert _loio(five) <= 0.140, _loio(five)
    # The same LOIO on cedar's own matches, so the comparison is like for like.
    assert 0.160 < _loio(cedar) < 0.175


@needs_solver
@needs_images
def test_second_run_reads_the_cache_and_auto_says_what_it_chose(e2e, tmp_path):
    t0 = time.perf_counter()
    code, out, err = _cli(["calibrate-sky", "--images", IMAGES, "--fov-deg", "11.4",
                           "--cache", e2e["cache"], "--centroids", "auto", "--more-stars", "0",
                           "--model", "q1", "--seed", "0"])
    assert code == 0, err
    rows = [ln for ln in out.splitlines() if ln.startswith("2019-07-29T204726_Alt")]
    assert sum(ln.rstrip().endswith("cached") for ln in rows) == 8
    assert "centroids: auto" in out
    table = out.split("centroids: auto")[1]
    for name in ("gaussian", "sep", "solver"):
        assert name in table
    # Measured LOIO over the common stars: gaussian 0.114, solver 0.136, sep 0.166.
    assert "centroids: gaussian" in out
    assert time.perf_counter() - t0 < 120


@needs_solver
@needs_images
def test_images_choose_among_camera_models(e2e, tmp_path):
    # --camera-model auto on images: the passes run with Brown (a narrow field), then every
    # registered model is fitted to the last pass's stars and the held-out error chooses.
    from starcal.model.cameras import CAMERA_MODELS

    out_json = tmp_path / "auto.json"
    code, out, err = _cli(["calibrate-sky", "--images", IMAGES, "--fov-deg", "11.4",
                           "--cache", e2e["cache"], "--camera-model", "auto", "--seed", "0",
                           "-o", out_json])
    assert code == 0, err
    table = out.split("camera model selection")[1].split("chosen:")[0]
    held = {ln.split()[0]: float(ln.split()[4]) for ln in table.splitlines()[2:] if ln.strip()}
    assert set(held) == set(CAMERA_MODELS)
    chosen = json.loads(out_json.read_text())["camera_model"]
    # Measured: brown q1 0.1157 px (the one-model run's), kannala-brandt k1 0.1156, chosen.
    assert held[chosen] <= min(held.values()) + 1e-4 and held[chosen] < 0.1160


def test_the_passes_of_auto_use_a_model_that_holds_the_field():
    from starcal.cli.sky import WIDE_FOV_DEG, passes_camera_model
    from starcal.model.cameras import CAMERA_MODELS

    widest = max(CAMERA_MODELS.values(), key=lambda m: m.max_field_rad).name
    assert passes_camera_model("brown3", 150.0, 800) == "brown3"  # asked for: kept
    assert passes_camera_model("auto", 11.4, None) == "brown"
    assert passes_camera_model("auto", None, None) == "brown"
    assert passes_camera_model("auto", None, 800) == widest == "kannala-brandt"
    assert passes_camera_model("auto", WIDE_FOV_DEG + 1, None) == widest


@needs_solver
@needs_images
def test_image_of_empty_sky_is_listed_and_skipped(e2e, tmp_path):
    from astropy.io import fits

    d = tmp_path / "mix"
    d.mkdir()
    for stem in ("Alt40_Azi-135", "Alt60_Azi135"):  # copies: the cache still knows them
        src = next(IMAGES.glob(f"*{stem}*"))
        shutil.copy(src, d / src.name)
    rng = np.random.default_rng(1)
    fits.PrimaryHDU((1000 + rng.normal(0, 20, (768, 1024))).astype(np.float32)).writeto(
        d / "empty.fits")
    code, out, err = _cli(["calibrate-sky", "--images", d, "--fov-deg", "11.4", "--cache",
                           e2e["cache"], "--more-stars", "0", "--model", "q1", "--seed", "0"])
    assert code == 0, err
    row = next(ln for ln in out.splitlines() if ln.startswith("empty "))
    assert " no " in row and "no astrometric solution" in row
    assert [ln for ln in _error_lines(err) if "skipped" in ln] == [
        "starcal: WARNING: image empty skipped: no astrometric solution (too few stars, or a "
        "wrong --fov-deg)"]


@needs_solver
def test_too_few_images_solve(tmp_path):
    from astropy.io import fits

    rng = np.random.default_rng(2)
    for name in ("a", "b"):
        fits.PrimaryHDU((1000 + rng.normal(0, 20, (300, 400))).astype(np.float32)).writeto(
            tmp_path / f"{name}.fits")
    out = tmp_path / "calib.json"
    code, _, err = _cli(["calibrate-sky", "--images", tmp_path / "a.fits", tmp_path / "b.fits",
                         "--fov-deg", "11.4", "--cache", tmp_path / "cache", "-o", out])
    assert code == 2
    lines = _error_lines(err)
    assert len(lines) == 1 and "Traceback" not in err
    assert "only 0 of 2 images solved" in lines[0] and "a: no astrometric solution" in lines[0]
    assert not out.exists()


def _two_images(tmp_path) -> list[Path]:
    import tifffile

    out = []
    for k, name in enumerate(("one", "two")):
        p = tmp_path / f"{name}.tiff"
        tifffile.imwrite(p, np.full((48, 64), 1000 + k, np.uint16))  # not the same bytes
        out.append(p)
    return out


def test_a_file_that_is_not_an_image(tmp_path):
    imgs = _two_images(tmp_path)
    junk = tmp_path / "three.tiff"
    junk.write_text("not an image")
    out = tmp_path / "calib.json"
    code, stdout, err = _cli(["calibrate-sky", "--images", *imgs, junk, "-o", out,
                              "--cache", tmp_path / "cache"])
    assert code == 2 and stdout == ""
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert "three.tiff" in err and "not a readable image" in err
    assert not out.exists()


def test_a_folder_with_one_image(tmp_path):
    d = tmp_path / "one"
    d.mkdir()
    _two_images(d)[1].unlink()
    code, stdout, err = _cli(["calibrate-sky", "--images", d, "-o", tmp_path / "c.json"])
    assert code == 2 and stdout == ""
    assert len(err.strip().splitlines()) == 1 and "at least two" in err
    assert not (tmp_path / "c.json").exists() and sorted(p.name for p in d.iterdir()) == [
        "one.tiff"]


def test_no_solver_installed(tmp_path, monkeypatch):
    imgs = _two_images(tmp_path)
    monkeypatch.setenv("PATH", str(tmp_path / "nothing-here"))
    code, stdout, err = _cli(["calibrate-sky", "--images", *imgs, "-o", tmp_path / "c.json",
                              "--cache", tmp_path / "cache"])
    assert code == 2 and stdout == ""
    assert len(err.strip().splitlines()) == 1
    assert ("sudo apt-get install --no-install-recommends astrometry.net "
            "astrometry-data-tycho2-10-19-littleendian") in err
    assert not (tmp_path / "c.json").exists()


@pytest.mark.parametrize("argv, words", [
    (["m.csv", "--images", "a.tiff"], ["not both"]),
    ([], ["nothing to calibrate"]),
    (["m.csv", "--centroids", "sep"], ["--centroids applies to --images only"]),
])
def test_option_mistakes(argv, words, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = _cli(["calibrate-sky", *argv])
    assert code == 2 and len(err.strip().splitlines()) == 1
    for w in words:
        assert w in err


def test_the_default_cache_is_never_beside_the_images(tmp_path, monkeypatch):
    from starcal.imaging.matches import default_cache_dir

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert default_cache_dir() == tmp_path / "xdg" / "starcal"


def test_a_fifo_or_two_files_of_one_name_are_refused_before_solving(tmp_path):
    import os

    imgs = _two_images(tmp_path)
    fifo = tmp_path / "three.tiff"
    os.mkfifo(fifo)
    code, _, err = _cli(["calibrate-sky", "--images", *imgs, fifo, "-o", tmp_path / "c.json",
                         "--cache", tmp_path / "cache"])
    assert code == 2 and "not a regular file" in err and len(err.strip().splitlines()) == 1
    other = tmp_path / "night2"
    other.mkdir()
    twin = other / "one.tiff"
    twin.write_bytes(imgs[0].read_bytes())
    code, _, err = _cli(["calibrate-sky", "--images", *imgs, twin, "-o", tmp_path / "c.json",
                         "--cache", tmp_path / "cache"])
    assert code == 2 and "rename one of them" in err
    assert not (tmp_path / "c.json").exists() and not (tmp_path / "cache").exists()


def test_option_mistakes_come_before_solving(tmp_path, monkeypatch):
    import starcal.imaging.platesolve as PS

    def never(*a, **k):
        raise AssertionError("solve-field ran before the option was refused")

    monkeypatch.setattr(PS, "solve_image", never)
    imgs = _two_images(tmp_path)
    for extra, words in ((["--method", "woa"], "--loss linear"),
                         (["--fov-deg", "200"], "--fov-deg 200"),
                         (["--resolution", "640x480"], "the images are 64x48 px")):
        code, _, err = _cli(["calibrate-sky", "--images", *imgs, "--cache", tmp_path / "cache",
                             "-o", tmp_path / "c.json", *extra])
        assert code == 2 and words in err, err


@needs_solver
@needs_images
def test_renamed_copies_hit_the_cache_and_a_copy_beside_its_original_is_refused(e2e, tmp_path):
    """The cache is keyed by the bytes (README: "a renamed copy hits"; the entry's name held
    the image's, so it missed), and the same bytes twice in one run are one view counted twice
    (it gave a leave-one-image-out error equal to the in-sample one and stderr √3 too small)."""
    src = sorted(IMAGES.glob("*.tiff"))[:3]
    night = tmp_path / "renamed"
    night.mkdir()
    for k, p in enumerate(src):
        (night / f"view{k}.tiff").write_bytes(p.read_bytes())
    code, out, err = _cli(["calibrate-sky", "--images", night, "--fov-deg", "11.4", "--cache",
                           e2e["cache"], "--model", "q1", "--more-stars", "0", "--seed", "0"])
    assert code == 0, err
    rows = [ln for ln in out.split("centroids:")[0].splitlines() if ln.startswith("view")]
    assert len(rows) == 3 and all(ln.rstrip().endswith("cached") for ln in rows), out
    (night / "again.tiff").write_bytes(src[0].read_bytes())
    code, _, err = _cli(["calibrate-sky", "--images", night, "--fov-deg", "11.4", "--cache",
                         tmp_path / "c2", "-o", tmp_path / "c.json"])
    assert code == 2 and "hold the same bytes" in err and len(_error_lines(err)) == 1
    assert not (tmp_path / "c.json").exists() and not (tmp_path / "c2").exists()


def _timed_jpegs(tmp_path, *exif_times, offset="+02:00") -> list[Path]:
    """Small JPEGs, one per EXIF DateTimeOriginal (None: no EXIF), each with ``offset``."""
    from PIL import ExifTags, Image as PILImage

    out = []
    for k, t in enumerate(exif_times):
        exif = PILImage.Exif()
        if t is not None:
            ifd = exif.get_ifd(ExifTags.IFD.Exif)
            ifd[ExifTags.Base.DateTimeOriginal] = t
            if offset is not None:
                ifd[ExifTags.Base.OffsetTimeOriginal] = offset
        p = tmp_path / f"night{k}.jpg"
        PILImage.fromarray(np.full((48, 64), 40 + 30 * k, np.uint8)).save(p, exif=exif)
        out.append(p)
    return out


@pytest.mark.parametrize("times, offset, extra, words", [
    # No time at all in the second image: named, and what to do.
    (("2019:07:29 22:47:26", None), "+02:00", [],
     ["night1.jpg: no usable time of the exposure", "--site need every image's time",
      "leave out --site"]),
    # A camera clock without its zone: the offset is asked for.
    (("2019:07:29 22:47:26", "2019:07:29 22:48:26"), None, [],
     ["night0.jpg: no usable time", "has no zone (no OffsetTimeOriginal)",
      "--utc-offset HOURS"]),
])
def test_site_needs_every_image_time_before_anything_is_solved(times, offset, extra, words,
                                                               tmp_path, monkeypatch):
    import starcal.imaging.platesolve as PS

    def never(*a, **k):
        raise AssertionError("solve-field ran before the missing time was refused")

    monkeypatch.setattr(PS, "solve_image", never)
    monkeypatch.setattr(PS, "find_solver", never)
    imgs = _timed_jpegs(tmp_path, *times, offset=offset)
    code, stdout, err = _cli(["calibrate-sky", "--images", *imgs, "--site", "52,4.4",
                              "--cache", tmp_path / "cache", "-o", tmp_path / "c.json", *extra])
    assert code == 2 and stdout == "" and "Traceback" not in err
    lines = _error_lines(err)
    assert len(lines) == 1, err
    for w in words:
        assert w in lines[0], lines[0]
    assert not (tmp_path / "c.json").exists()
    # With the offset stated, the zone-less times pass this check and go on to be solved.
    if offset is None:
        monkeypatch.setattr(PS, "find_solver", lambda: (_ for _ in ()).throw(
            AssertionError("reached the solver")))
        with pytest.raises(AssertionError, match="reached the solver"):
            _cli(["calibrate-sky", "--images", *imgs, "--site", "52,4.4", "--utc-offset",
                  "2", "--cache", tmp_path / "cache"])


@pytest.mark.parametrize("argv, words", [
    (["--images", "a.jpg", "b.jpg", "--utc-offset", "15"],
     ["--utc-offset must be an offset from UTC in hours, -14 to 14, got '15'"]),
    (["--images", "a.jpg", "b.jpg", "--utc-offset", "two"],
     ["--utc-offset 'two' is not a number of hours"]),
    (["--images", "a.jpg", "b.jpg", "--utc-offset", "nan"], ["-14 to 14"]),
    (["m.csv", "--utc-offset", "2"], ["--utc-offset applies to --images only"]),
])
def test_utc_offset_mistakes(argv, words, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = _cli(["calibrate-sky", *argv])
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    for w in words:
        assert w in err


def test_a_junk_image_time_is_refused_naming_file_and_tag(tmp_path):
    imgs = _timed_jpegs(tmp_path, "2019:07:29 22:47:26", "yesterday evening")
    code, _, err = _cli(["calibrate-sky", "--images", *imgs, "--cache", tmp_path / "cache"])
    assert code == 2 and len(_error_lines(err)) == 1
    assert "night1.jpg: EXIF DateTimeOriginal 'yesterday evening'" in err


def test_hidden_files_in_an_images_folder_are_skipped(tmp_path, monkeypatch):
    """Issue 21, item 7: a macOS resource fork ``._one.tiff`` beside the images aborted the run
    ("not a readable image (TiffFileError ...)"); a folder's hidden files are now skipped."""
    import starcal.imaging.platesolve as PS

    def reached(*a, **k):
        raise AssertionError("reached the solver")

    monkeypatch.setattr(PS, "find_solver", reached)
    d = tmp_path / "night"
    d.mkdir()
    _two_images(d)
    (d / "._one.tiff").write_bytes(b"\x00\x05\x16\x07\x00\x02\x00\x00Mac OS X        ")
    (d / ".DS_Store").write_bytes(b"\x00\x00\x00\x01Bud1")
    with pytest.raises(AssertionError, match="reached the solver"):
        _cli(["calibrate-sky", "--images", d, "--cache", tmp_path / "cache"])
    # Named on the command line it is refused as what it is.
    code, _, err = _cli(["calibrate-sky", "--images", d / "one.tiff", d / "two.tiff",
                         d / "._one.tiff", "--cache", tmp_path / "cache"])
    assert code == 2 and len(_error_lines(err)) == 1 and "a macOS resource fork" in err


def test_a_read_only_cache_is_not_refused_before_its_entries_are_looked_at(tmp_path,
                                                                          monkeypatch):
    """Issue 21, item 6: ``--cache`` that cannot be written was refused ("cannot create files
    under ...") though it held every entry; now only a miss needs to write."""
    import os

    import starcal.imaging.platesolve as PS

    cache = tmp_path / "cache"
    cache.mkdir()
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, mode, **k: False if (
        Path(p) == cache and mode & os.W_OK) else real(p, mode, **k))
    monkeypatch.setattr(PS, "find_solver", lambda: (_ for _ in ()).throw(
        AssertionError("reached the solver")))
    with pytest.raises(AssertionError, match="reached the solver"):
        _cli(["calibrate-sky", "--images", *_two_images(tmp_path), "--cache", cache])


def test_stars_lost_to_saturation_are_said_with_the_fix(tmp_path, monkeypatch):
    """Issue 21, item 8: a stretched 8-bit image said "only 0 of its 11 matched stars measured"
    where every star was saturated; the note now says how many were saturated (at what level)
    and what keeps them.  solve-field is stood in for by .corr files of the stars drawn."""
    from astropy.io import fits
    from PIL import Image as PILImage

    import starcal.imaging.platesolve as PS

    yy, xx = np.mgrid[0:120, 0:160].astype(float)
    xs, ys = [30.2, 80.6, 130.1, 50.4, 110.7], [30.3, 90.2, 40.8, 70.5, 60.1]
    paths = []
    for k in range(2):
        a = np.full(xx.shape, 20.0) + k
        for x, y in zip(xs, ys):
            a += 2000 * np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * 0.8 ** 2))
        p = tmp_path / f"s{k}.png"
        PILImage.fromarray(np.clip(a, 0, 255).astype(np.uint8)).save(p)  # stretched: clipped
        paths.append(p)

    def solve(solver, image, cache_dir, **k):
        folder = Path(cache_dir) / PS.image_stem(image.path)
        folder.mkdir(parents=True, exist_ok=True)
        cols = [fits.Column(name=n, format="D", array=np.asarray(v, float)) for n, v in (
            ("field_x", np.add(xs, 1)), ("field_y", np.add(ys, 1)),
            ("index_ra", 10 + np.arange(5) * 0.1), ("index_dec", 20 + np.arange(5) * 0.1))]
        fits.BinTableHDU.from_columns(cols).writeto(folder / "field.corr")
        return PS.Solve(PS.image_stem(image.path), image.path, True, "solved", str(folder),
                        0.1, 0.1, False)

    monkeypatch.setattr(PS, "find_solver", lambda: PS.Solver("sf", "qs", ("i.fits",), "0"))
    monkeypatch.setattr(PS, "solve_image", solve)
    code, _, err = _cli(["calibrate-sky", "--images", *paths, "--cache", tmp_path / "cache"])
    assert code == 2 and len(_error_lines(err)) == 1, err
    assert ("s0: only 0 of its 5 matched stars measured (at least 4 needed): 5 have saturated "
            "pixels (at or above 255, the uint8 maximum), which method gaussian refuses") in err
    assert "--centroids solver" in err and "shorter exposure" in err
