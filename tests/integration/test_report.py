"""The HTML report: self-contained, and rendered by a real browser (headless Chromium).

The page is loaded from a copy with a probe script appended; the probe waits for the images
to decode and writes what the browser sees (image sizes, table sizes, the warning) into the
DOM, which ``--dump-dom`` prints.  Skipped, with the reason shown by ``-ra``, when no Chromium
is installed (``.ci/run`` installs Debian's ``chromium``).
"""

from __future__ import annotations

import re
import shutil
import subprocess

import numpy as np
import pytest

from starcal import calibrate, simulate
from starcal.cli import main
from starcal.lab.data import LabData
from starcal.reports.calibration import render_html, write_report
from starcal.lab.validation import cross_validate

CHROMIUM = next((p for p in (shutil.which("chromium"), shutil.which("chromium-browser"),
                             shutil.which("google-chrome")) if p), None)
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]

PROBE = """
<script>
window.addEventListener("load", function () {
  var out = [];
  document.querySelectorAll("img").forEach(function (im) {
    out.push(im.id + ":" + im.naturalWidth + "x" + im.naturalHeight + ":" + im.complete);
  });
  var corr = document.getElementById("correlation");
  var par = document.getElementById("parameters");
  var warn = document.getElementById("correlation-warnings");
  var p = document.createElement("pre");
  p.id = "probe";
  p.textContent = "images=" + out.join(",") + ";params_rows=" + par.rows.length +
      ";corr_rows=" + corr.rows.length + ";warning_visible=" + (warn && warn.offsetHeight > 0);
  document.body.appendChild(p);
});
</script>
"""


@pytest.fixture(scope="module")
def fitted():
    sim = simulate("paper", n_points=197, noise_px=0.04, seed=3)
    d = sim.data
    x = d.x.copy()
    x[42] += 5.0
    bad = LabData(d.theta1, d.theta2, x, d.y, source="sim.csv")
    res = calibrate(bad, "lm", loss="huber")
    return res, bad, cross_validate(bad, 4, seed=1, full=res, loss="huber")


def test_page_is_self_contained_and_has_its_parts(fitted, tmp_path):
    res, data, cv = fitted
    path = tmp_path / "r.html"
    write_report(path, res, cv=cv)
    text = path.read_text()
    # No external resource of any kind: no URL except the embedded data URIs.
    assert not re.search(r"(src|href)=\"(?!data:)", text)
    assert "http://" not in text and "https://" not in text
    assert text.count("data:image/png;base64,") == 3
    for part in ('id="parameters"', 'id="correlation"', 'id="correlation-warnings"',
                 'id="outliers"', 'id="residual-map"', 'id="distortion-field"',
                 'id="cross-validation"', 'id="pointing-map"', 'id="pointing"'):
        assert part in text, part
    # The warning names the pairs the paper's geometry cannot separate.
    warn = text.split('id="correlation-warnings"')[1].split("</div>")[0]
    assert "u0 and phi2" in warn and "v0 and phi1" in warn
    assert "1 position(s)" in text  # the 5 px centroid is listed
    assert "not-converged" not in text


def test_not_converged_is_loud(fitted):
    res, data, _ = fitted
    import dataclasses

    failed = dataclasses.replace(res, success=False, message="stopped: iteration limit")
    html = render_html(failed, {"residuals": "data:,", "distortion": "data:,"},
                       title="t")
    assert 'class="error" id="not-converged"' in html and "Do not use" in html
    # Converged but failing the diagnosis (status 7): said so, not "did not converge".
    doubtful = dataclasses.replace(res, success=False, status=7,
                                   message="converged: ftol; but the residuals are systematic")
    html = render_html(doubtful, {"residuals": "data:,", "distortion": "data:,"}, title="t")
    assert "not-converged" not in html and "DID NOT CONVERGE" not in html
    assert 'class="error" id="not-believable"' in html and "NOT BELIEVABLE" in html


@pytest.mark.skipif(CHROMIUM is None, reason="no Chromium found (install Debian's chromium "
                    "package to render the report in a browser)")
def test_chromium_renders_every_part(fitted, tmp_path):
    res, data, cv = fitted
    page = tmp_path / "report.html"
    write_report(page, res, cv=cv)
    probe = tmp_path / "probe.html"
    probe.write_text(page.read_text().replace("</body>", PROBE + "</body>"))
    base = [CHROMIUM, *FLAGS, f"--user-data-dir={tmp_path / 'profile'}"]
    run = subprocess.run(base + ["--virtual-time-budget=10000", "--dump-dom", probe.as_uri()],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    m = re.search(r'<pre id="probe">([^<]*)</pre>', run.stdout)
    assert m, "the probe did not run: " + run.stdout[:500]
    fields = dict(kv.split("=", 1) for kv in m.group(1).split(";"))
    images = dict((s.split(":")[0], s.split(":")[1:]) for s in fields["images"].split(","))
    for name in ("residual-map", "distortion-field", "pointing-map"):
        w, h = map(int, images[name][0].split("x"))
        assert w > 300 and h > 300 and images[name][1] == "true", (name, images[name])
    assert int(fields["params_rows"]) == 15  # header + 14 parameters
    assert int(fields["corr_rows"]) == 1 + res.n_free
    assert fields["warning_visible"] == "true"
    # And the page as a picture: not blank.
    shot = tmp_path / "shot.png"
    run = subprocess.run(base + ["--window-size=1000,3000", f"--screenshot={shot}",
                                 page.as_uri()], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0 and shot.exists(), run.stderr[-2000:]
    import matplotlib.image as mpimg

    img = mpimg.imread(shot)
    assert img.shape[0] == 3000 and img.shape[1] == 1000
    assert float(np.std(img[..., :3])) > 0.05  # text, tables and figures, not a white page


def test_cli_report(tmp_path, capsys):
    data = tmp_path / "d.csv"
    assert main(["simulate", "--noise", "0.04", "--seed", "8", "--points", "120",
                 "-o", str(data)]) == 0
    rep = tmp_path / "r.html"
    assert main(["calibrate", str(data), "--method", "lm", "--cv", "3", "--report",
                 str(rep)]) == 0
    assert f"wrote {rep}" in capsys.readouterr().out
    text = rep.read_text()
    assert 'id="cross-validation"' in text and text.count("data:image/png;base64,") == 3


def test_sky_report_with_many_images_lists_the_worst(tmp_path):
    # 250 images (above REPORT_MAX_IMAGES): the image table holds the REPORT_WORST of largest
    # RMS, in that order, and says so.
    from starcal.sky.details import REPORT_MAX_IMAGES, REPORT_WORST
    from starcal.sky.fit import fit_sky
    from starcal.sky.simulate import simulate_sky

    sim = simulate_sky(250, 16, 0.1, resolution=(1024, 768), seed=5)
    assert 250 > REPORT_MAX_IMAGES
    fit = fit_sky(sim.matches, (1024, 768), ["f", "u0", "v0", "q1"])
    page = tmp_path / "sky.html"
    write_report(page, fit)
    html = page.read_text(encoding="utf-8")
    assert f"250 images; the {REPORT_WORST} of largest RMS are listed" in html
    table = html.split('id="images"')[1].split("</table>")[0]
    names = re.findall(r"<td[^>]*>(sim\d+)</td>", table)
    worst = np.argsort(-fit.details.image_rms_px, kind="stable")[:REPORT_WORST]
    assert names == [fit.details.image_names[k] for k in worst]


def test_headline_rms_is_over_the_points_not_flagged(fitted, tmp_path):
    # Issue 21.9: one 5 px centroid made the headline the all-points RMS (an intact fit
    # looked bad).  The summary, the report and the JSON lead with the unflagged RMS, every
    # point's beside it.
    import json

    from starcal.io.calibration_json import fields_from_result
    from starcal.metrics import rms

    res, data, cv = fitted
    fl = np.asarray(res.flagged)
    assert fl.sum() == 1
    inliers = rms(np.asarray(res.residuals)[~fl])
    assert inliers < res.rms_px / 2
    assert res.rms_unflagged_px == pytest.approx(inliers)
    head = f"RMS {inliers:.5f} px"
    assert head in res.summary()
    assert res.summary().index(head) < res.summary().index(f"{res.rms_px:.5f} px")
    assert f"over the {res.n_points - 1} positions not flagged" in res.summary()
    page = render_html(res, {"residuals": "", "distortion": ""}, title="t")
    summary = page.split('id="summary"')[1].split("</p>")[0]
    assert f"RMS <b>{inliers:.5f} px</b>" in summary and f"{res.rms_px:.5f} px" in summary
    fit = json.loads(json.dumps(fields_from_result(res)["fit"], default=float))
    assert fit["rms_unflagged_px"] == pytest.approx(inliers) and fit["n_flagged"] == 1
    assert list(fit).index("rms_unflagged_px") < list(fit).index("rms_px")


def test_plate_solving_passes_reconciled_with_the_outliers(fitted):
    # Issue 21.9: the passes' table said 5 flagged beside an outlier table of 4, unexplained
    # (the passes fit the working model, the calibration its own).  The report says which
    # fit flagged what.
    res, data, cv = fitted
    solving = {"centroids": "moments", "images": [], "working_model": ["f", "u0", "v0", "q1"],
               "passes": [{"pass": 0, "stars": 197, "added": 0, "flagged": 5,
                           "rms_px": 0.05, "counts": {}}]}
    page = render_html(res, {"residuals": "", "distortion": ""}, title="t", solving=solving)
    note = page.split('id="passes-note"')[1].split("</p>")[0]
    assert "working model (f,u0,v0,q1)" in note and "last flagged 5 of 197" in note
    assert f"flags {len(res.outliers)} of {res.n_points}" in note
    assert "differ in their model" in note


def test_sky_report_states_the_apparent_places(tmp_path):
    # Issue 21.10: the report never said whether refraction and aberration were corrected,
    # nor the site, the weather and the times (the JSON's apparent_place block has them).
    from starcal.sky.apparent import Site, Weather
    from starcal.sky.simulate import simulate_sky
    from starcal.workflows.sky import calibrate_sky

    site = Site(52.0, 13.0, 100.0)
    sim = simulate_sky(6, 20, 0.1, seed=2, times_utc="2024-01-10T22:00:00", site=site)
    out = calibrate_sky(sim.matches, (1024, 768), terms="q1", site=site,
                        weather=Weather(990.0, 5.0, 0.4, 0.6), seed=1)
    page = render_html(out.result, {"residuals": "", "distortion": ""}, title="t")
    table = page.split('id="apparent-place"')[1].split("</table>")[0]
    for text in ("refraction", "annual aberration", "latitude 52°, longitude 13°, height 100 m",
                 "990 hPa, 5 °C", "6 images, 2024-01-10T22:00:00", "from the weather (ERFA)"):
        assert text in table, text
    # Without times nothing is corrected, and the table says so.
    bare = calibrate_sky(simulate_sky(6, 20, 0.1, seed=2).matches, (1024, 768), terms="q1",
                         seed=1)
    page = render_html(bare.result, {"residuals": "", "distortion": ""}, title="t")
    table = page.split('id="apparent-place"')[1].split("</table>")[0]
    assert "none given" in table and "not corrected" in table and "aberration" in table
    assert "colour: magnitude" not in page and "|distortion| in px" in page
