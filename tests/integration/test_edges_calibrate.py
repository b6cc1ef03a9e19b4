"""``starcal calibrate``: an empty --free is an error; a bad --truth is reported before the fit."""

from __future__ import annotations

import pytest

import starcal.workflows.lab as workflows_lab
from starcal.cli import main


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    d = tmp_path_factory.mktemp("cal")
    assert main(["simulate", "--points", "60", "--seed", "3", "-o", str(d / "data.csv")]) == 0
    return d / "data.csv"


def _no_fit(monkeypatch):
    def fit(*a, **k):
        raise AssertionError("the fit ran before the bad input was reported")

    monkeypatch.setattr(workflows_lab, "calibrate_lab", fit)


@pytest.mark.parametrize("free", ["", " ", ",", " , ,"])
def test_empty_free_is_an_error_not_the_default(free, data, tmp_path, capsys):
    # It used to fall back to the default set and fit; now the front door refuses it.
    code = main(["calibrate", str(data), "--free", free, "-o", str(tmp_path / "c.json")])
    cap = capsys.readouterr()
    assert code == 2 and cap.out == ""
    assert cap.err == "starcal: error: no parameter is free: nothing to calibrate\n"
    assert list(tmp_path.iterdir()) == []


def test_free_names_still_work(data, capsys):
    # Spaces around the names are fine.  (With the distortion and tilts held at zero the
    # paper's data are not described: the fit is diagnosed as systematic and exits 3.)
    code = main(["calibrate", str(data), "--method", "lm", "--free", " f, u0 ,v0"])
    cap = capsys.readouterr()
    assert "3 free parameters" in cap.out
    assert code == 3 and "systematic" in cap.err


@pytest.mark.parametrize("content, words", [(None, "no such file"),
                                            ("{not json", "not a JSON file")])
def test_bad_truth_is_reported_before_the_fit(content, words, data, tmp_path, capsys,
                                              monkeypatch):
    truth = tmp_path / "truth.json"
    if content is not None:
        truth.write_text(content)
    _no_fit(monkeypatch)
    code = main(["calibrate", str(data), "--truth", str(truth), "-o", str(tmp_path / "c.json")])
    cap = capsys.readouterr()
    assert code == 2 and cap.out == ""
    assert cap.err.startswith(f"starcal: error: {truth}: {words}") and cap.err.count("\n") == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == (["truth.json"] if content else [])
