"""starcal export --to fits-sip of calibrations whose attitudes map another frame than ICRS
(observed East-North-Up, geocentric apparent) or whose stars were refracted by a fitted
refraction: the WCS is pixel -> ICRS with those corrections undone.

The oracle is astropy.wcs reading the written file, against the simulation's truth (the
catalogue positions simulate_sky made backwards through astropy's AltAz / GCRS, and the
noise-free pixels) and against the real tetra3 matches.

Bounds used below (N stars, σ the centroid noise per axis, P the fit's free parameters):

- the WCS reproduces the model it was fitted to within the SIP tolerance, 0.005 px over the
  detector, plus astropy's frame round trip (< 1 mas = 3e-5 px at 40″/px): ``TOL_PX``;
- at the truth the residuals are pure noise, ``Σ |r|² ~ σ² χ²(2N)``, and a fit's residuals are
  smaller: RMS(WCS − measured) <= σ sqrt(χ²₀.₉₉₉(2N) / N) + TOL_PX;
- a least-squares fit's predictions at its own data points miss the truth by
  ``Σ |x̂ − x|² ~ σ² χ²(P)`` (the hat matrix has trace P: the stderr of the P parameters
  propagated to the stars), so RMS(WCS − true) <= σ sqrt(χ²₀.₉₉₉(P) / N) + TOL_PX.
"""

from __future__ import annotations

import json
import math
import re
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2

from starcal.calibration import Calibration
from starcal.cli import main
from starcal.core.pointing import ARCSEC_PER_RAD, angles_between
from starcal.io import export as ex
from starcal.io.matches_csv import read_matches_csv
from starcal.model import camera
from starcal.sky import simulate_sky
from starcal.sky.apparent import Site, Weather, apparent_places, frame_to_icrs
from starcal.sky.data import radec_to_vector
from starcal.sky.refraction import Refraction, zenith_vector

from ..cli import run_cli as _run

MATCHES = Path(__file__).parents[2].parent / "shared" / "data" / "nightsky" / "matches.csv"
needs_data = pytest.mark.skipif(not MATCHES.is_file(),
                                reason=f"real night-sky matches not found at {MATCHES}")
RES = (1024, 768)
SITE = Site(52.0, 4.4)
TIME = "2019-07-29T20:47:26"
#: The WCS against the model it was fitted to (module docstring).
TOL_PX = ex.SIP_MAX_ERROR_PX + 1e-4


def _wcs(path_or_header):
    from astropy.io import fits
    from astropy.wcs import WCS

    hdr = (fits.getheader(path_or_header) if isinstance(path_or_header, (str, Path))
           else fits.Header(path_or_header))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", message="The WCS transformation has more axes")
        return WCS(hdr)


def _pixels(w, ra, dec):
    """astropy's pixels (0-based) of ICRS RA/Dec (rad)."""
    return np.column_stack(w.all_world2pix(np.degrees(ra), np.degrees(dec), 0,
                                           tolerance=1e-10, maxiter=100))


def _rms(a, b):
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))


def _rigid(img, intr):
    """The closed-form WCS of the rotation frame -> ICRS closest to the image's corrections
    (their rigid part kept, the rest ignored: what the attitudes alone could absorb)."""
    x, y = np.meshgrid(np.linspace(-0.5, RES[0] - 0.5, 33), np.linspace(-0.5, RES[1] - 0.5, 25))
    s = camera.unproject(x.ravel(), y.ravel(), *intr).V @ img.R
    d = img.to_icrs(s)
    U, _, Wt = np.linalg.svd(d.T @ s)
    Q = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Wt)]) @ Wt  # d ≈ Q s
    return _wcs(ex.tan_sip_header(intr, img.R @ Q.T, RES)[0])


# -- the ways back ------------------------------------------------------------------------------
@pytest.mark.parametrize("arcsec", [58.0, 600.0])
def test_undo_inverts_the_refraction_model(arcsec):
    rng = np.random.default_rng(0)
    ref = Refraction(arcsec / ARCSEC_PER_RAD, [[1.0, 0.9]], [0], free=False)
    Z = zenith_vector(1.0, 0.9)
    s = rng.normal(size=(20000, 3))
    s /= np.linalg.norm(s, axis=1, keepdims=True)
    s = s[s @ Z > 0.06]  # down to 3.4 deg above the horizon
    image = np.zeros(len(s), dtype=np.int64)
    V, _ = ref.directions(s, image, False)
    back = ref.undo(V * 3.0, image)  # (any length)
    # Converged to |d - V̂(s)| < 1e-12 rad, so s within that over (1 - R sec² z) ≈ 1.
    assert angles_between(back, s).max() < 2e-12
    with pytest.raises(ValueError, match="above the fitted zenith's horizon"):
        ref.undo(-Z[None], [0])  # the nadir


@pytest.mark.parametrize("site", [SITE, None])
def test_frame_to_icrs_inverts_the_apparent_places_of_calibrate_sky(site):
    # The calibration applied ICRS -> AltAz (or GCRS) to the catalogue; export goes back.
    sim = simulate_sky(2, 30, 0.0, seed=4, site=site, times_utc=TIME)
    m = apparent_places(sim.matches, site)
    assert m.frame == ("enu" if site else "gcrs")
    for k in range(2):
        i = m.image == k
        d, notes = frame_to_icrs(m.directions[i], m.frame, m.time_utc[k], site,
                                 Weather.at(site) if site else None)
        # astropy's way back inverts its way there to 0.75 mas (measured, altitudes 20-85°).
        assert angles_between(d, m.catalogue_directions[i]).max() * ARCSEC_PER_RAD < 2e-3
        assert notes == ()


# -- the truth's WCS ----------------------------------------------------------------------------
@pytest.mark.parametrize("frame", ["enu", "gcrs"])
def test_fits_sip_of_the_true_attitude_puts_the_catalogue_at_the_true_pixels(frame):
    site = SITE if frame == "enu" else None
    sim = simulate_sky(4, 40, 0.0, seed=3, site=site, times_utc=TIME)
    m, intr = sim.matches, list(sim.truth.intrinsics())
    weather = Weather.at(site) if site else None
    applied = ("annual aberration",)
    # (Times alone: random attitudes over the whole sky; image 3 has the Sun in a corner, 5.7
    # deg from its centre, and the next test's subject.)
    for k in range(4 if frame == "enu" else 3):
        img = ex.SkyImage(m.names[k], k, sim.attitudes[k], frame, m.time_utc[k], site, weather,
                          applied)
        hdr, info = ex.tan_sip_header(intr, img.R, RES, to_icrs=img.to_icrs)
        assert info["sip_max_error_px"] <= 0.005 and info["ap_max_error_px"] <= 0.005
        assert info["n_samples"] == 257 * 193 and not info["ap_exact"]
        w = _wcs(hdr)
        i = m.image == k
        px = _pixels(w, m.ra[i], m.dec[i])
        assert np.hypot(*(px - sim.true_xy[i]).T).max() < TOL_PX
        # Back: the true pixels' sky positions are the catalogue's, to the same tolerance.
        ra, dec = w.all_pix2world(sim.true_xy[i, 0], sim.true_xy[i, 1], 0)
        back = radec_to_vector(np.radians(ra), np.radians(dec))
        arcsec_per_px = math.degrees(1 / intr[0]) * 3600
        err = angles_between(back, m.catalogue_directions[i]) * ARCSEC_PER_RAD
        assert err.max() < TOL_PX * arcsec_per_px
        # The reverse AP/BP (astropy's sip_foc2pix of the linear TAN's focal-plane pixels)
        # within the error the export reports.
        rev = _reverse(w, m.ra[i], m.dec[i])
        assert np.hypot(*(rev - sim.true_xy[i]).T).max() < info["ap_max_error_px"] + 1e-4
        # Ignoring the corrections is measurably off (measured at these stars, at worst: their
        # rigid part kept, 0.18-0.59 px (enu), 0.013-0.042 px (gcrs); gcrs taken as ICRS
        # 0.27-0.47 px).
        rigid = np.hypot(*(_pixels(_rigid(img, intr), m.ra[i], m.dec[i]) - sim.true_xy[i]).T)
        assert rigid.max() > (0.15 if frame == "enu" else 0.01)
        if frame == "gcrs":
            naive = _wcs(ex.tan_sip_header(intr, img.R, RES)[0])
            assert np.hypot(*(_pixels(naive, m.ra[i], m.dec[i]) - sim.true_xy[i]).T).max() > 0.2


def test_an_image_of_the_sun_is_a_clear_error():
    # Light deflection grows steeply near the Sun (1.75 arcsec at its limb): no SIP follows.
    sim = simulate_sky(4, 40, 0.0, seed=3, times_utc=TIME)
    img = ex.SkyImage("sim03", 3, sim.attitudes[3], "gcrs", sim.matches.time_utc[3])
    with pytest.raises(ValueError, match=r"no SIP order up to 9 stays within 0.005 px .*"
                       r"is the Sun in or near the image\?"):
        ex.tan_sip_header(list(sim.truth.intrinsics()), img.R, RES, to_icrs=img.to_icrs)


def _reverse(w, ra, dec):
    """Pixels (0-based) of RA/Dec (rad) by the reverse polynomials AP/BP: the linear TAN's
    focal-plane pixels, then astropy's sip_foc2pix (which takes them relative to CRPIX and,
    with origin 1, gives 1-based pixels)."""
    foc = np.column_stack(w.wcs_world2pix(np.degrees(ra), np.degrees(dec), 0))
    return w.sip_foc2pix(foc - (w.wcs.crpix - 1.0), 1) - 1.0


def test_reverse_helper_on_the_closed_form_exact_sip():
    # The helper itself: the closed-form AP/BP are exact, so it must give the pixels.
    sim = simulate_sky(1, 40, 0.0, seed=5)
    hdr, info = ex.tan_sip_header(list(sim.truth.intrinsics()), sim.attitudes[0], RES)
    assert info["ap_exact"] and info["ap_max_error_px"] == 0.0
    rev = _reverse(_wcs(hdr), sim.matches.ra, sim.matches.dec)
    assert np.abs(rev - sim.true_xy).max() < 1e-9


# -- a calibrated ground image, end to end -------------------------------------------------------
@pytest.fixture(scope="module")
def ground(tmp_path_factory):
    d = tmp_path_factory.mktemp("ground")
    assert main(["simulate-sky", "--images", "20", "--stars", "20", "--noise", "0.1", "--site",
                 "52,4.4", "--time-utc", TIME, "--seed", "1", "-o", str(d / "g.csv"),
                 "--truth", str(d / "truth.json")]) == 0
    assert main(["calibrate-sky", str(d / "g.csv"), "--site", "52,4.4",
                 "-o", str(d / "g.json")]) == 0
    return d


def test_calibration_json_gives_each_attitude_its_time(ground):
    d = json.loads((ground / "g.json").read_text())
    m = read_matches_csv(ground / "g.csv")
    assert [a["time_utc"] for a in d["attitudes"]] == list(m.time_utc)
    assert d["attitudes"][1]["time_utc"] == "2019-07-29T20:48:26.000000"  # cadence 60 s


def test_cli_fits_sip_of_calibrated_ground_images_puts_the_stars_at_their_pixels(ground, capsys):
    cal = Calibration.load(ground / "g.json")
    truth = Calibration.load(ground / "truth.json")
    m = read_matches_csv(ground / "g.csv")
    app = apparent_places(m, SITE)  # the observed directions, as the calibration used them
    intr = cal.intrinsics()
    wcs_px, model_px, true_px, rigid_px = [], [], [], []
    for k, name in enumerate(m.names):
        out = ground / f"{name}.wcs"
        code, text, err = _run(["export", ground / "g.json", "--to", "fits-sip", "--image", name,
                                "-o", out], capsys)
        assert code == 0 and err == "", err
        assert ("corrections undone: precession-nutation, annual aberration, diurnal "
                "aberration, light deflection, polar motion, refraction (weather, 58.2 arcsec) "
                f"(observed East-North-Up at {m.time_utc[k][:19]} UTC from 52, 4.4 deg, 0 m)"
                ) in text
        assert re.search(r"forward A/B order \d within [0-9.e-]+ px, reverse AP/BP order \d "
                         r"within [0-9.e-]+ px", text)
        i = m.image == k
        wcs_px.append(_pixels(_wcs(out), m.ra[i], m.dec[i]))
        R = np.array(cal.extra["attitudes"][k]["R_frame_to_sensor"])
        model_px.append(np.column_stack(camera.project(app.directions[i] @ R.T, *intr)))
        Rt = np.array(truth.extra["attitudes"][k]["R_frame_to_sensor"])
        true_px.append(np.column_stack(camera.project(app.directions[i] @ Rt.T,
                                                      *truth.intrinsics())))
        rigid_px.append(_pixels(_rigid(ex.sky_image(cal, name), intr), m.ra[i], m.dec[i]))
    wcs_px, model_px, true_px, rigid_px = (np.concatenate(a) for a in
                                           (wcs_px, model_px, true_px, rigid_px))
    N, P, sigma = len(m), cal.fit["n_free"], 0.1
    # The WCS is the calibration's model (measured: 0.0024 px at worst).
    assert np.hypot(*(wcs_px - model_px).T).max() < TOL_PX
    # Within noise of the measured pixels (measured 0.1418 px; bound 0.158 px) ...
    assert _rms(wcs_px, m.xy) < sigma * math.sqrt(chi2.ppf(0.999, 2 * N) / N) + TOL_PX
    # ... and of the true ones within the calibration's own uncertainty (P = 66; measured
    # 0.044 px; bound 0.057 px).
    bound_true = sigma * math.sqrt(chi2.ppf(0.999, P) / N) + TOL_PX
    assert _rms(wcs_px, true_px) < bound_true
    # The corrections' rigid part alone (a rotation of the attitude) is measurably off:
    # measured 0.253 px RMS (0.95 px at worst) from the truth, 0.283 px from the measured.
    assert _rms(rigid_px, true_px) > 3 * bound_true
    assert _rms(rigid_px, m.xy) > 1.5 * _rms(wcs_px, m.xy)


def test_cli_fits_sip_of_times_only_with_a_fitted_refraction(ground, tmp_path, capsys):
    # Times without a site: geocentric apparent directions, and --refraction fit on top.
    assert main(["calibrate-sky", str(ground / "g.csv"), "--model", "q1", "--refraction", "fit",
                 "-o", str(tmp_path / "r.json")]) == 0
    cal = Calibration.load(tmp_path / "r.json")
    assert cal.extra["apparent_place"]["attitude_frame"] == "gcrs"
    m = read_matches_csv(ground / "g.csv")
    app = apparent_places(m)
    img = ex.sky_image(cal, "sim03")
    code, text, err = _run(["export", tmp_path / "r.json", "--to", "fits-sip", "--image",
                            "sim03", "-o", tmp_path / "r.wcs"], capsys)
    assert code == 0 and err == "", err
    assert re.search(r"corrections undone: refraction \(fitted, [0-9.]+ arcsec towards the "
                     r"zenith RA [0-9.]+, Dec [0-9.]+ deg\); annual aberration, light deflection "
                     r"\(geocentric apparent at 2019-07-29T20:50:26 UTC\)", text), text
    i = m.image == 3
    V, _ = img.refraction.directions(app.directions[i], np.zeros(i.sum(), np.int64), False)
    model = np.column_stack(camera.project(V @ img.R.T, *cal.intrinsics()))
    px = _pixels(_wcs(tmp_path / "r.wcs"), m.ra[i], m.dec[i])
    assert np.hypot(*(px - model).T).max() < TOL_PX


# -- the real tetra3 images: a fitted refraction ----------------------------------------------
@needs_data
def test_cli_fits_sip_of_the_tetra3_refraction_fit_predicts_the_stars(tmp_path, capsys):
    assert main(["calibrate-sky", str(MATCHES), "--resolution", "1024x768", "--model", "q1",
                 "--loss", "cauchy", "--refraction", "fit", "-o", str(tmp_path / "t3.json")]) == 0
    cal = Calibration.load(tmp_path / "t3.json")
    m = read_matches_csv(MATCHES)
    intr = cal.intrinsics()
    wcs_px, naive_px, xy = [], [], []
    for a in cal.extra["attitudes"]:
        name = a["image"]
        code, text, err = _run(["export", tmp_path / "t3.json", "--to", "fits-sip", "--image",
                                name, "-o", tmp_path / "x.wcs"], capsys)
        assert code == 0 and err == "", err
        R_arcsec = cal.extra["apparent_place"]["refraction_constant_arcsec"]
        assert f"corrections undone: refraction (fitted, {R_arcsec:.1f} arcsec towards" in text
        i = m.image == m.names.index(name)
        wcs_px.append(_pixels(_wcs(tmp_path / "x.wcs"), m.ra[i], m.dec[i]))
        # What export wrote before: the closed form, the refraction ignored.
        naive = _wcs(ex.tan_sip_header(intr, np.array(a["R_sky_to_sensor"]), RES)[0])
        naive_px.append(_pixels(naive, m.ra[i], m.dec[i]))
        xy.append(m.xy[i])
    wcs_px, naive_px, xy = (np.concatenate(a) for a in (wcs_px, naive_px, xy))
    # |RMS(WCS - measured) - RMS(model - measured)| <= max |WCS - model| < TOL_PX: measured
    # 0.15807 px against the fit's 0.15808 px.
    assert abs(_rms(wcs_px, xy) - cal.fit["rms_px"]) < TOL_PX
    # Ignoring the refraction: 1.33 px RMS (0.8-2.0 px per image).
    assert _rms(naive_px, xy) > 1.0


# -- bad input ----------------------------------------------------------------------------------
def _edited(ground, tmp_path, edit):
    d = json.loads((ground / "g.json").read_text())
    edit(d)
    p = tmp_path / "old.json"
    p.write_text(json.dumps(d))
    return p


def _drop_times(d):
    for a in d["attitudes"]:
        del a["time_utc"]


def _no_block(d):
    del d["apparent_place"]


def _two_zeniths(d):
    d["apparent_place"].update(refraction="fit", refraction_constant_arcsec=50.0,
                               zenith=[{"ra_deg": 1.0, "dec_deg": 50.0}] * 2)


def _bad_time(d):
    d["attitudes"][2]["time_utc"] = "2019-13-29T20:47:26"


def _no_site(d):
    d["apparent_place"]["site"] = None


@pytest.mark.parametrize("edit, words", [
    (_drop_times, "old.json: attitudes[2] (image 'sim02') has no time_utc, and its attitude "
     "maps the observed East-North-Up frame at the image's time to the sensor, so a FITS WCS "
     "(ICRS) needs that time; the file was written before starcal stored each image's time: "
     "run starcal calibrate-sky again to rewrite it"),
    (_no_block, "old.json: attitudes[2].R_sky_to_sensor (image 'sim02') is missing: the "
     "attitudes' frame is 'icrs' (it gives R_frame_to_sensor: is the apparent_place block "
     "missing or changed?)"),
    (_two_zeniths, "old.json: apparent_place has 2 fitted zeniths"),
    (_bad_time, "old.json: attitudes[2] (image 'sim02'): time_utc '2019-13-29T20:47:26' is not "
     "a real date and time"),
    (_no_site, "old.json: apparent_place.site and .weather must give the site"),
])
def test_bad_apparent_calibration_is_exit_2_one_line_nothing_written(ground, tmp_path, capsys,
                                                                     edit, words):
    path = _edited(ground, tmp_path, edit)
    code, out, err = _run(["export", path, "--to", "fits-sip", "--image", "sim02", "-o",
                           tmp_path / "x.wcs"], capsys)
    assert code == 2 and err.count("\n") == 1 and words in err, err
    assert "Traceback" not in err and not (tmp_path / "x.wcs").exists()


def test_an_old_file_whose_images_share_one_time_needs_no_per_image_time(tmp_path, capsys):
    # One time for all images (apparent_place.times first == last): that is each one's time.
    assert main(["simulate-sky", "--images", "3", "--stars", "25", "--noise", "0.1", "--site",
                 "52,4.4", "--time-utc", TIME, "--cadence-s", "0", "--seed", "2",
                 "-o", str(tmp_path / "s.csv")]) == 0
    assert main(["calibrate-sky", str(tmp_path / "s.csv"), "--model", "q1", "--site", "52,4.4",
                 "-o", str(tmp_path / "s.json")]) == 0
    d = json.loads((tmp_path / "s.json").read_text())
    _drop_times(d)
    (tmp_path / "old.json").write_text(json.dumps(d))
    for f in ("s.json", "old.json"):
        code, out, err = _run(["export", tmp_path / f, "--to", "fits-sip", "--image", "sim01",
                               "-o", tmp_path / f"{f}.wcs"], capsys)
        assert code == 0 and err == "", err
    from astropy.io import fits

    new, old = (fits.getheader(tmp_path / f"{f}.wcs") for f in ("s.json", "old.json"))
    keys = [k for k in new if k not in ("HISTORY", "COMMENT")]
    assert keys == [k for k in old if k not in ("HISTORY", "COMMENT")]
    assert all(new[k] == old[k] for k in keys)


@pytest.mark.parametrize("ground", [["--site", "52,4.4", "--time-utc", "2019-07-29T20:47:26"],
                                    ["--time-utc", "2019-07-29T20:47:26"], []],
                         ids=["enu", "gcrs", "icrs"])
def test_simulate_sky_truth_exports_to_a_wcs_that_reproduces_its_stars(tmp_path, ground):
    """The truth simulate-sky writes says what its attitudes map (it had no apparent_place
    and no times, so an ENU or GCRS truth could not be exported): exported, its WCS puts the
    catalogue stars of noise-free matches on their pixels within TOL_PX (measured 1.7e-5 px
    for ENU).  The simulator goes backwards through astropy's AltAz / GCRS; the export undoes
    the corrections forwards: the two share only astropy."""
    csv, truth, wcs = tmp_path / "s.csv", tmp_path / "t.json", tmp_path / "s.wcs"
    assert main(["simulate-sky", "--images", "3", "--stars", "25", "--noise", "0", *ground,
                 "--seed", "3", "-o", str(csv), "--truth", str(truth)]) == 0
    assert main(["export", str(truth), "--to", "fits-sip", "--image", "sim01",
                 "-o", str(wcs)]) == 0
    m = read_matches_csv(csv)
    sel = m.image == 1
    x, y = _wcs(wcs).all_world2pix(np.degrees(m.ra[sel]), np.degrees(m.dec[sel]), 0)
    assert np.hypot(x - m.xy[sel, 0], y - m.xy[sel, 1]).max() < TOL_PX
