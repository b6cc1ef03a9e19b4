"""Fits that converge to an answer nobody should use: the diagnosis says so, the CLI exits 3 and
names the cause; and a gross outlier with default options never wrecks a calibration silently."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from starcal.cli import main
from starcal.io.labcsv import format_lab_csv
from starcal.io.matches_csv import format_matches_csv, read_matches_csv
from starcal.lab.simulate import simulate
from starcal.sky.fit import fit_sky, model_free

from ..cli import run_cli as _cli

MATCHES = Path(__file__).resolve().parents[3] / "shared" / "data" / "nightsky" / "matches.csv"
needs_data = pytest.mark.skipif(not MATCHES.is_file(), reason=f"no real matches at {MATCHES}")
RES = (1024, 768)


@pytest.fixture(scope="module")
def lab():
    return simulate("paper", n_points=197, noise_px=0.04, seed=3)


def test_one_lab_centroid_50_px_off_exits_3_naming_it(lab, tmp_path, capsys):
    d = lab.data
    x = d.x.copy()
    x[20] += 50.0
    bad = dataclasses.replace(d, x=x)
    p = tmp_path / "bad.csv"
    p.write_text(format_lab_csv(bad))
    out = tmp_path / "c.json"
    code, text, err = _cli(["calibrate", p, "-o", out, "--seed", "0"], capsys)
    assert code == 3
    line = [ln for ln in err.splitlines() if "pull this least-squares fit" in ln
            and "moves by" in ln]
    bad_line = next(i for i, s in enumerate(p.read_text().splitlines(), 1)
                    if s.split(",")[2:3] == [f"{x[20]:.10f}"])
    assert line and f"line {bad_line}" in line[0] and "--loss cauchy" in line[0]
    assert "NOT BELIEVABLE" in err
    d = json.loads(out.read_text())
    assert d["fit"]["converged"] is False and d["fit"]["solver_converged"] is True
    assert d["fit"]["diagnosis"]["robust_shift_stderr"] > 3
    # The clean data and the robust fit of the bad data are calibrations (exit 0), and the
    # robust one is within 3 stderr of the clean one.
    clean = tmp_path / "clean.csv"
    clean.write_text(format_lab_csv(lab.data))
    assert _cli(["calibrate", clean, "-o", tmp_path / "clean.json"], capsys)[0] == 0
    assert _cli(["calibrate", p, "--loss", "cauchy", "-o", tmp_path / "r.json"], capsys)[0] == 0
    a = json.loads((tmp_path / "clean.json").read_text())
    b = json.loads((tmp_path / "r.json").read_text())
    for n in ("f", "u0", "v0", "q1"):
        assert abs(a["parameters"][n] - b["parameters"][n]) < 3 * a["stderr"][n], n


def test_angles_in_radians_are_named(lab, tmp_path, capsys):
    d = lab.data
    rad = dataclasses.replace(d, theta1=np.radians(d.theta1), theta2=np.radians(d.theta2))
    p = tmp_path / "rad.csv"
    p.write_text(format_lab_csv(rad))
    code, _, err = _cli(["calibrate", p, "--method", "lm"], capsys)
    assert code == 3
    assert "are the angles in radians" in err


@needs_data
def test_one_sky_star_5_deg_off_stays_within_3_stderr_of_the_clean_fit():
    m = read_matches_csv(MATCHES)
    ra = m.ra.copy()
    ra[7] += math.radians(5.0)
    free = model_free(["q1"])
    clean = fit_sky(m, RES, free, seed=1, loss="cauchy")  # the CLI's default loss
    bad = fit_sky(dataclasses.replace(m, ra=ra), RES, free, seed=1, loss="cauchy")
    assert bad.success and [o.index for o in bad.outliers] == [7]
    for n in free:
        assert abs(bad.params[n] - clean.params[n]) < 3 * clean.stderr[n], n


@needs_data
@pytest.mark.parametrize("what, cause", [("ra-hours", "right ascension in hours"),
                                         ("y-flipped", "look mirrored")])
def test_sky_units_and_axes_exit_3_naming_the_cause(what, cause, tmp_path, capsys):
    m = read_matches_csv(MATCHES)
    m = (dataclasses.replace(m, ra=m.ra / 15.0) if what == "ra-hours"
         else dataclasses.replace(m, y=(RES[1] - 1) - m.y))
    p = tmp_path / f"{what}.csv"
    p.write_text(format_matches_csv(m))
    out = tmp_path / "c.json"
    code, _, err = _cli(["calibrate-sky", p, "--resolution", "1024x768", "--model", "q1",
                         "-o", out], capsys)
    assert code == 3 and cause in err and "systematic" in err
    assert json.loads(out.read_text())["fit"]["converged"] is False


@needs_data
def test_a_file_with_one_image(tmp_path, capsys):
    m = read_matches_csv(MATCHES).images([2])
    p = tmp_path / "one.csv"
    p.write_text(format_matches_csv(m))
    out = tmp_path / "c.json"
    code, text, err = _cli(["calibrate-sky", p, "--resolution", "1024x768", "-o", out], capsys)
    assert code == 0, err
    d = json.loads(out.read_text())  # valid JSON: no NaN
    assert d["model_selection"]["rule"].startswith("least BIC")
    assert not any(s.startswith("leave-one-image-out RMS") for s in text.splitlines())


@needs_data
def test_a_field_of_view_no_star_sensor_has_names_the_option(tmp_path, capsys):
    code, _, err = _cli(["calibrate-sky", MATCHES, "--resolution", "1024x768", "--fov-deg",
                         "170", "-o", tmp_path / "c.json"], capsys)
    assert code == 2 and err.startswith("starcal: error: --fov-deg 170:")
    assert not (tmp_path / "c.json").exists()


def test_phi3_near_half_a_turn_is_not_a_bound():
    # φ3's box is the whole circle: a sensor mounted at 180° (φ3 = π) may end at −π, which is
    # the same mounting, not a parameter pinned on a bound.  (Before: 9 of 20 fits exit 3.)
    from starcal import calibrate
    from starcal.lab.simulate import PRESETS

    _, values = PRESETS["paper"]
    for s in range(4):
        sim = simulate("paper", n_points=197, noise_px=0.04, seed=s,
                       truth={**values, "phi3": math.pi})
        r = calibrate(sim.data, "lm", sensor=sim.sensor)
        assert r.success and not r.diagnosis.pinned, r.diagnosis


def test_a_parameter_resting_on_a_bound_within_the_noise_is_a_note():
    # σ 0.3 px: v0 (true 997, 26 px from the detector's edge, stderr ~20 px) may rest on the
    # edge; the data do not put it beyond, so the fit is a calibration and says so in a note.
    from starcal import calibrate

    sim = simulate("paper", n_points=197, noise_px=0.3, seed=109)
    r = calibrate(sim.data, "woa-lm", sensor=sim.sensor, seed=1)
    assert r.diagnosis.pinned == ("v0",) and r.success and not r.diagnosis.causes
    assert any(w.startswith("v0 = 1023.5 rests on its bound") for w in r.warnings)


def test_a_biased_method_is_named_as_the_cause():
    from starcal import calibrate

    sim = simulate("paper", n_points=197, noise_px=0.02, seed=0)
    r = calibrate(sim.data, "two-step", sensor=sim.sensor)
    assert r.converged and not r.success
    assert "method two-step stops short of the least-squares optimum" in r.diagnosis.causes[0]


@pytest.mark.parametrize("how", ["y flipped", "x and y swapped"])
def test_mirrored_lab_centroids_are_named(how, lab):
    from starcal import calibrate

    d = lab.data
    bad = (dataclasses.replace(d, y=1023 - d.y) if how == "y flipped"
           else dataclasses.replace(d, x=d.y, y=d.x))
    r = calibrate(bad, "lm", sensor=lab.sensor)
    assert not r.success
    assert any("the centroids look mirrored" in c for c in r.diagnosis.causes), r.diagnosis


@needs_data
def test_sky_coordinates_in_radians_are_named(tmp_path, capsys):
    m = read_matches_csv(MATCHES)
    p = tmp_path / "rad.csv"
    text = format_matches_csv(dataclasses.replace(m, ra=np.radians(m.ra), dec=np.radians(m.dec)))
    p.write_text(text)
    code, _, err = _cli(["calibrate-sky", p, "--resolution", "1024x768", "--model", "q1"],
                        capsys)
    assert code == 3 and "in radians?" in err


SENSOR_U0_BOX = """\
[sensor]
pixel_size_mm = 0.0055
resolution_px = [1024, 1024]
focal_length_mm = 35.042

[parameters]
free = ["f", "u0", "v0", "q1", "q2", "p1", "p2", "phi1", "phi2", "phi3"]

[parameters.bounds]
u0 = [400, 600]
"""


@pytest.mark.parametrize("method", ["woa-lm", "lm"])
def test_a_bound_that_blocks_the_fit_is_named(method, tmp_path, capsys):
    # The paper's u0 is 988 px; a box u0 in [400, 600] keeps the fit 36 px RMS from it.
    # woa-lm does not converge: before, its JSON said noise_like true, pinned [] and the message
    # only "systematic residuals".  LM converges on the bound: before, the bounds were notes
    # "within their scatter" (0.2 stderr), the stderr being scaled by the 36 px residuals.
    data, toml = tmp_path / "data.csv", tmp_path / "sb.toml"
    assert main(["simulate", "--seed", "1", "-o", str(data)]) == 0
    toml.write_text(SENSOR_U0_BOX)
    out = tmp_path / "sb.json"
    code, _, err = _cli(["calibrate", data, "--sensor", toml, "--method", method, "--seed", "0",
                         "-o", out], capsys)
    assert code == 3
    fit = json.loads(out.read_text())["fit"]
    diag = fit["diagnosis"]
    assert {"u0", "phi2"} <= set(diag["pinned"])
    named = [c for c in diag["causes"] if "on the search box's bounds" in c]
    assert len(named) == 1 and named[0].startswith("u0 = 600, ")
    assert "rests on its bound" not in err
    if method == "woa-lm":
        assert fit["solver_converged"] is False and diag["noise_like"] is None
        line = [ln for ln in err.splitlines() if "DID NOT CONVERGE" in ln]
        assert len(line) == 1 and "u0 = 600, " in line[0] and "u0 = 600, " in fit["message"]
        assert err.count("u0 = 600, ") == 1  # in the one line, not repeated as a warning
    else:
        assert fit["solver_converged"] is True and diag["noise_like"] is False
        assert "NOT BELIEVABLE" in err


def test_an_unconverged_fit_is_not_judged_noise_like():
    # LM stopped after 2 iterations from the nominal values: not an optimum, so its residuals
    # are not judged (noise_like None, whiteness NaN); the distortion it left on the box's
    # bounds on the way (q1, q2) is named in the message all the same, as where it stopped
    # (converged, the same data put q1 and q2 well inside their bounds): nothing is claimed of
    # the residuals.
    from starcal import calibrate

    sim = simulate("paper", n_points=197, noise_px=0.04, seed=3)
    r = calibrate(sim.data, "lm", sensor=sim.sensor, options={"max_iter": 2})
    assert not r.converged and not r.success
    assert r.diagnosis.noise_like is None and not r.diagnosis.judged
    assert math.isnan(r.diagnosis.whiteness) and r.diagnosis.pinned == ("q1", "q2")
    assert "q1 = " in r.message and "on the search box's bounds when the solver stopped" in \
        r.message and "not noise" not in r.message
