"""The pointing uncertainty on the command line: calibrate and calibrate-sky print it, the JSON
and the report hold it, and Calibration.load gives it back."""

from __future__ import annotations

import json
import re

import numpy as np

from starcal.calibration import Calibration
from starcal.cli import main
from starcal.io.matches_csv import format_matches_csv
from starcal.sky.simulate import simulate_sky

LINE = (r"pointing uncertainty \(1σ\): between stars \(relative\) median ([0-9.]+) arcsec, "
        r"worst ([0-9.]+) arcsec at pixel \((\d+), (\d+)\); absolute \(sensor frame\) "
        r"([0-9.]+)(-[0-9.]+)? arcsec")


def test_calibrate_prints_writes_and_reports_the_map(tmp_path, capsys):
    d = tmp_path
    assert main(["simulate", "--seed", "11", "-o", str(d / "d.csv")]) == 0
    capsys.readouterr()
    assert main(["calibrate", str(d / "d.csv"), "--method", "lm", "-o", str(d / "c.json"),
                 "--report", str(d / "r.html")]) == 0
    m = re.search(LINE, capsys.readouterr().out)
    assert m, "no pointing line"
    cal = Calibration.load(d / "c.json")
    pm = cal.pointing_map
    assert float(m.group(1)) == float(f"{np.median(pm.relative_arcsec):.3g}")
    assert float(m.group(2)) == float(f"{pm.relative_arcsec.max():.3g}")
    # The worst is at the corner farthest from the principal point (988, 997): (0, 0).
    assert (m.group(3), m.group(4)) == ("0", "0")
    # What the API says at the grid's nodes is what the file holds.
    x, y = np.meshgrid(pm.x_px, pm.y_px)
    np.testing.assert_allclose(cal.pointing_uncertainty(x, y), pm.relative_arcsec, rtol=1e-5)
    np.testing.assert_allclose(cal.pointing_uncertainty(x, y, relative=False),
                               pm.absolute_arcsec, rtol=1e-5)
    html = (d / "r.html").read_text()
    assert 'id="pointing-map"' in html and "between stars (relative), median" in html


def test_calibrate_sky_prints_it_in_one_line(tmp_path, capsys):
    sim = simulate_sky(4, 20, 0.1, seed=4, truth={"q2": 0, "p1": 0, "p2": 0})
    (tmp_path / "m.csv").write_text(format_matches_csv(sim.matches))
    capsys.readouterr()
    code = main(["calibrate-sky", str(tmp_path / "m.csv"), "--resolution", "1024x768",
                 "--model", "q1", "-o", str(tmp_path / "s.json")])
    out = capsys.readouterr().out
    assert code == 0 and len(re.findall(LINE, out)) == 1
    d = json.loads((tmp_path / "s.json").read_text())["pointing_uncertainty"]
    assert (len(d["x_px"]), len(d["y_px"])) == (17, 13)
