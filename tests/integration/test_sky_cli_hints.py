"""calibrate-sky's hints for apparent places that bias the answer (issue 21, item 3): times
without --site, times in local time given as UTC, a wrong height.  Each names the cause and the
option."""

from __future__ import annotations

import datetime as dt
import json

import pytest

from starcal.cli import main

from ..cli import run_cli as _run

GROUND = ["--site", "52,4.4", "--time-utc", "2019-07-29T20:47:26", "--cadence-s", "20"]


@pytest.fixture(scope="module")
def ground(tmp_path_factory):
    """10 ground images of 20 stars (σ 0.1 px, q1 lens), and the same with every time written
    two hours late (a clock at UTC+2 written as UTC)."""
    d = tmp_path_factory.mktemp("hints")
    csv = d / "ground.csv"
    assert main(["simulate-sky", "--images", "10", "--stars", "20", "--noise", "0.1",
                 "--q2", "0", "--p1", "0", "--p2", "0", *GROUND, "--seed", "3",
                 "-o", str(csv)]) == 0
    lines = csv.read_text().splitlines()
    head = [i for i, l in enumerate(lines) if l.startswith("image,")][0]
    col = lines[head].split(",").index("time_utc")
    out = lines[:head + 1]
    for line in lines[head + 1:]:
        cells = line.split(",")
        t = dt.datetime.fromisoformat(cells[col].rstrip("Z")) + dt.timedelta(hours=2)
        cells[col] = t.strftime("%Y-%m-%dT%H:%M:%S")
        out.append(",".join(cells))
    local = d / "local.csv"
    local.write_text("\n".join(out) + "\n")
    return csv, local


def test_times_without_site_warn_naming_site_and_refraction_fit(ground, tmp_path, capsys):
    csv, _ = ground
    j = tmp_path / "t.json"
    rc, out, err = _run(["calibrate-sky", csv, "--model", "q1", "-o", j], capsys)
    # Still a calibration (its f is biased, 6.8 stderr short here): exit 0, but not silently.
    assert rc == 0
    assert ("WARNING: refraction not corrected: the images have times (time_utc) but no --site "
            "was given") in err
    assert "give --site LAT,LON[,HEIGHT_M]" in err and "or --refraction fit" in err
    ap = json.loads(j.read_text())["apparent_place"]
    assert ap["attitude_frame"] == "gcrs"
    assert any("no --site was given" in n for n in ap["notes"])


def test_with_site_the_hint_is_gone(ground, tmp_path, capsys):
    csv, _ = ground
    j = tmp_path / "s.json"
    rc, out, err = _run(["calibrate-sky", csv, "--model", "q1", "--site", "52,4.4", "-o", j],
                        capsys)
    assert rc == 0, err
    assert "refraction not corrected" not in err and "local time" not in err
    assert "refraction than the weather applied" not in err
    assert json.loads(j.read_text())["apparent_place"]["notes"] == []


def test_local_time_given_as_utc_is_named_and_exits_3(ground, tmp_path, capsys):
    _, local = ground
    j = tmp_path / "l.json"
    rc, out, err = _run(["calibrate-sky", local, "--model", "q1", "--site", "52,4.4", "-o", j],
                        capsys)
    assert rc == 3
    first = err.splitlines()[0]
    assert first.startswith("starcal: WARNING: the images' times look like local time, not "
                            "UTC: every time 2 h earlier fits the calibrated camera")
    assert "a clock at UTC+2 written as UTC?" in first and "time_utc column in UTC" in first
    assert "+02:00" in first
    d = json.loads(j.read_text())
    assert d["fit"]["converged"] is False
    assert d["fit"]["diagnosis"]["causes"][0] == first.split("WARNING: ", 1)[1]


def test_a_wrong_height_is_named(ground, tmp_path, capsys):
    csv, _ = ground
    rc, out, err = _run(["calibrate-sky", csv, "--model", "q1", "--site", "52,4.4,3000",
                         "-o", tmp_path / "h.json"], capsys)
    # A warning (the night's weather may differ from the standard atmosphere): exit 0.
    assert rc == 0
    assert ("WARNING: the stars show more refraction than the weather applied: a refraction "
            "constant of 58.2 ± 5.0 arcsec against 40.3 (701.1 hPa") in err
    assert "is the site's height 3000 m right (--site LAT,LON,HEIGHT_M" in err


def test_simulate_sky_refuses_fewer_stars_than_a_fit_takes(tmp_path, capsys):
    # Issue 21.12: --stars 3 wrote a file that no fit accepts.
    code, out, err = _run(["simulate-sky", "--stars", "3", "--images", "4",
                           "-o", tmp_path / "s.csv"], capsys)
    assert code == 2 and "--stars 3" in err and "at least 4" in err
    assert not (tmp_path / "s.csv").exists()
    code, out, err = _run(["simulate-sky", "--stars", "4", "--images", "4", "--seed", "1",
                           "-o", tmp_path / "s.csv"], capsys)
    assert code == 0
    assert _run(["calibrate-sky", tmp_path / "s.csv", "--model", "pinhole"], capsys)[0] == 0


def test_simulate_sky_warns_when_the_sun_is_up(tmp_path, capsys):
    # Issue 21.12: images simulated at noon without a word.
    code, out, err = _run(["simulate-sky", "--images", "3", "--site", "52,13",
                           "--time-utc", "2024-06-21T12:00:00", "-o", tmp_path / "d.csv"],
                          capsys)
    assert code == 0 and "the Sun is above -12 deg at 3 of the 3 image times" in err
    assert "+59.9 deg" in err and "--time-utc" in err
    code, out, err = _run(["simulate-sky", "--images", "3", "--site", "52,13",
                           "--time-utc", "2024-01-10T22:00:00", "-o", tmp_path / "n.csv"],
                          capsys)
    assert code == 0 and "Sun" not in err
