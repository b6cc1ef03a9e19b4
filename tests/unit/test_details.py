"""A kind's details (starcal.core.details): the JSON writer, the summary and the report take a
kind's own blocks from its result's ``details`` and name no kind, so a new kind of problem adds
its package and nothing in those three."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import starcal
from starcal.calibration import Calibration
from starcal.core.details import Details, Figure, Section
from starcal.lab.simulate import simulate
from starcal.reports.calibration import render_html, write_report
from starcal.sky.details import SkyDetails
from starcal.sky.fit import fit_sky, model_free
from starcal.sky.simulate import simulate_sky


class ThirdKind:
    """The details of a made-up kind: a block of its own, a phrase, a section with a figure."""

    def where(self):
        return "on 3 plateaus"

    def parameter_breakdown(self, result):
        return f"{result.n_free} of the camera"

    def residual_title(self):
        return ", every plateau"

    def json_entries(self, result, cv):
        return ({"n_plateaus": 3},
                {"plateaus": [{"name": "cold", "rms_px": np.float64(0.1), "t_c": np.nan}],
                 "units_note": "temperatures in deg C"})

    def report_sections(self, result, cv):
        fig = Figure("residual_map", {"xy": result.data.xy, "residuals": result.residuals,
                                      "resolution": result.sensor.resolution_px},
                     element_id="plateau-map", alt="residuals of the plateaus")
        return [Section("Plateaus", ("Three <plateaus>.",), ("plateau", "RMS px"),
                        (("cold", "0.1000"),), table_id="plateaus", figures=(fig,))]


@pytest.fixture(scope="module")
def lab():
    sim = simulate("paper", n_points=60, noise_px=0.04, seed=3)
    return starcal.calibrate(sim.data, "lm", sensor=sim.sensor, seed=1)


@pytest.fixture(scope="module")
def third(lab):
    return dataclasses.replace(lab, details=ThirdKind())


def test_the_sky_details_implement_the_protocol():
    # Every method of the protocol is there (a Protocol's members, not a hand-kept list).
    members = [m for m in vars(Details) if not m.startswith("_")]
    assert {"where", "parameter_breakdown", "json_entries", "report_sections",
            "residual_title"} <= set(members)
    for m in members:
        assert callable(getattr(SkyDetails, m)) and callable(getattr(ThirdKind, m))


def test_a_new_kind_writes_its_own_json_blocks(third, lab):
    d = json.loads(Calibration.from_result(third).to_json())
    assert d["fit"]["n_plateaus"] == 3
    # Made JSON-able by the writer: numpy floats to floats, NaN to null.
    assert d["plateaus"] == [{"name": "cold", "rms_px": 0.1, "t_c": None}]
    assert d["units"]["note"] == "temperatures in deg C"
    plain = json.loads(Calibration.from_result(lab).to_json())
    assert "plateaus" not in plain and "n_plateaus" not in plain["fit"]
    assert "note" not in plain["units"]


def test_a_new_kind_phrases_its_summary(third, lab):
    n = lab.n_free
    assert f"60 positions on 3 plateaus, {n} free parameters ({n} of the camera);" in third.summary()
    assert f"60 positions, {n} free parameters;" in lab.summary()


def test_a_new_kind_adds_its_report_sections(third, tmp_path):
    html = render_html(third, {"residuals": "data:,", "distortion": "data:,",
                               "plateau-map": "data:image/png;base64,AAAA"}, title="t")
    assert "<h2>Plateaus</h2>" in html and 'id="plateaus"' in html
    assert "Three &lt;plateaus&gt;." in html  # text is escaped
    assert 'id="plateau-map"' in html and "60 positions on 3 plateaus" in html
    # Without the drawn figure the section keeps its text and table.
    bare = render_html(third, {"residuals": "data:,", "distortion": "data:,"}, title="t")
    assert 'id="plateaus"' in bare and 'id="plateau-map"' not in bare
    # write_report draws the section's figure through starcal.plots.FIGURES.
    out = tmp_path / "r.html"
    write_report(out, third)
    text = out.read_text()
    assert 'id="plateau-map"' in text and 'src="data:image/png;base64,' in text.split(
        'id="plateau-map"')[1][:80]


def test_the_sky_keeps_its_blocks_and_sky_is_a_deprecated_alias():
    sim = simulate_sky(3, 20, 0.1, seed=5)
    fit = fit_sky(sim.matches, (1024, 768), model_free(["q1"]), seed=2)
    d = json.loads(Calibration.from_result(fit).to_json())
    assert d["fit"]["n_images"] == 3 and len(d["attitudes"]) == 3
    assert d["units"]["note"].startswith("pixel units")
    assert {"attitude_convention", "apparent_place"} <= set(d)
    assert "in 3 images, 13 free parameters (4 intrinsic + 9 attitude)" in fit.summary()
    with pytest.warns(DeprecationWarning, match="use .details"):
        assert fit.sky is fit.details
