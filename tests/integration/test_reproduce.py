"""``starcal reproduce``: the reduced run (--trials 2) end to end, worker-count independence,
Dask, and bad input."""

from __future__ import annotations

import base64
import csv
import math
import re
from collections import defaultdict

import numpy as np
import pytest

from starcal import statistical_floor
from starcal.cli import main
from starcal.experiments import reproduce
from starcal.experiments.paper import PAPER_RMS
from starcal.experiments.runner import run_tasks
from starcal.experiments.trials import Task
from starcal.reports.experiments import SUMMARY_COLUMNS, TRIAL_COLUMNS

TRIALS = 2
FIGURES = ("fig5_noise.png", "fig6_size.png", "table2.png", "fig7_residuals.png",
           "model_error.png", "success_rate.png")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    import contextlib
    import io

    err, std = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(std):
        code = main(["reproduce", "--trials", str(TRIALS), "--seed", "0", "--workers", "2",
                     "--out", str(out)])
    return out, code, std.getvalue(), err.getvalue()


def _csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_reduced_run_writes_every_file(run_dir):
    out, code, stdout, stderr = run_dir
    assert code == 0, stderr
    for name in FIGURES:
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, name
    for name in ("trials.csv", "summary.csv", "report.md", "report.html"):
        assert (out / name).stat().st_size > 0
    assert not list(out.glob(".*")), "temporary files left behind"
    assert re.search(r"reproduce took \d+\.\d s", stdout)
    assert "data sets" in stderr  # the progress bar


def test_trials_csv_has_a_row_per_trial_and_method(run_dir):
    out = run_dir[0]
    rows = _csv(out / "trials.csv")
    assert tuple(rows[0]) == TRIAL_COLUMNS
    methods = sorted({r["method"] for r in rows})
    n_sets = TRIALS * (7 + 8 + 1 + 7)  # noise, size, table2, guess
    assert len(rows) == n_sets * len(methods)
    per = defaultdict(int)
    for r in rows:
        per[r["method"]] += 1
        assert float(r["floor_px"]) == pytest.approx(statistical_floor(
            float(r["effective_noise_px"]), int(r["n_points"]), 10), rel=1e-12)
    assert set(per.values()) == {n_sets}
    assert not [r for r in rows if r["error"]], "a method raised"


def test_summary_is_the_data_behind_the_figures(run_dir):
    out = run_dir[0]
    trials = _csv(out / "trials.csv")
    summary = _csv(out / "summary.csv")
    assert tuple(summary[0]) == SUMMARY_COLUMNS
    groups = defaultdict(list)
    for r in trials:
        groups[(r["experiment"], r["point"], r["method"])].append(float(r["rms_px"]))
    assert len(summary) == len(groups)
    for s in summary:
        v = np.array(groups[(s["experiment"], s["point"], s["method"])])
        assert float(s["rms_px"]) == pytest.approx(math.sqrt(np.mean(v**2)), rel=1e-12)
        if s["paper_rms_px"]:
            x = None if s["experiment"] == "table2" else float(s["x"])
            curve = PAPER_RMS[s["experiment"]][s["method"]]
            key = x if s["experiment"] == "noise" else (None if x is None else int(x))
            assert float(s["paper_rms_px"]) == curve[key]
    # Every end point the paper reports, for every method run, is in the summary.
    run = {s["method"] for s in summary}
    n_paper = sum(len(c) for e in PAPER_RMS.values() for m, c in e.items() if m in run)
    assert sum(bool(s["paper_rms_px"]) for s in summary) == n_paper


def test_headline_method_sits_on_the_floor(run_dir):
    # The reduced run's mean over T = 2 trials of RMS²/floor² has sd sqrt(2 / ((2N−P) T))
    # from sampling alone (χ²), i.e. ratio_sd ≈ 3.3 % at N = 60; we allow the 2 % criterion
    # plus 3.5 ratio_sd (under 1 % chance that any of the 15 points exceeds it by chance).
    # Against each data set's own optimum there is no sampling noise: 0.1 % (the optimum is
    # found to ~1e-12; the criterion itself is 2 %).
    out = run_dir[0]
    summary = _csv(out / "summary.csv")
    head = "woa-lm" if any(s["method"] == "woa-lm" for s in summary) else "lm"
    pts = [s for s in summary if s["method"] == head and s["experiment"] in ("noise", "size")]
    assert len(pts) == 15
    for s in pts:
        ratio, sd = float(s["rms_over_floor"]), float(s["ratio_sd"])
        assert abs(ratio - 1) <= 0.02 + 3.5 * sd, s
        assert float(s["rms_over_optimum"]) <= 1.001, s
        # The control-variate estimate of E[RMS]: per trial its RMS²/floor² has sd about
        # sqrt(2P)/(2N−P) (χ²(P)-like), so over T = 2 trials the ratio's sd is at most
        # ½·sqrt(20)/110/sqrt(2) = 1.4 % (N = 60); same allowance of 2 % + 3.5 sd.
        n = int(s["n_points"])
        cv_sd = 0.5 * (2 * 10) ** 0.5 / (2 * n - 10) / 2 ** 0.5
        assert abs(float(s["cv_over_floor"]) - 1) <= 0.02 + 3.5 * cv_sd, s
        # Model error: at the limit within sampling (a few λ of χ²: generous factor 2).
        assert 0.5 < float(s["model_error_over_crb"]) < 2.0, s


def test_reports_are_complete_and_self_contained(run_dir):
    out = run_dir[0]
    md = (out / "report.md").read_text(encoding="utf-8")
    page = (out / "report.html").read_text(encoding="utf-8")
    for name in FIGURES:
        assert f"]({name})" in md
    imgs = re.findall(r'<img [^>]*src="([^"]+)"', page)
    assert len(imgs) == len(FIGURES)
    for src in imgs:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1])[:4] == b"\x89PNG"
    assert "http://" not in page and "https://" not in page
    # Our number and the paper's side by side: the noise table's first row holds both.
    row = next(line for line in md.splitlines() if line.startswith("| 0.02 |"))
    assert "0.049" in row and "0.0279" in row
    assert "Reading: where we and the paper differ" in md


def _strip(rows):
    return [{k: v for k, v in r.items() if k != "time_ms"} for r in rows]


def test_results_do_not_depend_on_the_number_of_workers():
    kw = dict(trials=2, seed=3, experiments=("guess", "table2"))
    one = reproduce(workers=1, **kw)
    two = reproduce(workers=2, **kw)
    assert _strip(one.rows) == _strip(two.rows)
    np.testing.assert_array_equal(one.residual_map["residuals"], two.residual_map["residuals"])


def test_dask_local_cluster_gives_the_same_results():
    distributed = pytest.importorskip("distributed", reason="Dask support is the optional "
                                      "extra starcal[dask]; not installed here")
    kw = dict(trials=1, seed=5, experiments=("size",), methods=("lm",))
    here = reproduce(workers=1, **kw)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        there = reproduce(dask_client=client, **kw)
        by_address = reproduce(dask_address=cluster.scheduler_address, **kw)
    assert _strip(there.rows) == _strip(here.rows)
    assert _strip(by_address.rows) == _strip(here.rows)


def test_unreachable_dask_scheduler_is_an_input_error():
    pytest.importorskip("distributed", reason="Dask support is the optional extra "
                        "starcal[dask]; not installed here")
    from starcal.errors import InputError

    task = Task("size", 0, 0, 60.0, 0.04, 60, 1, None, ("lm",), 0)
    with pytest.raises(InputError, match="cannot reach a Dask scheduler"):
        run_tasks([task], dask_address="tcp://127.0.0.1:1", dask_timeout_s=1.0)


@pytest.mark.parametrize("argv, text", [
    (["--trials", "0"], "--trials must be at least 1"),
    (["--workers", "0"], "--workers must be at least 1"),
    (["--methods", "nope"], "--methods: unknown method 'nope'; expected some of "
     "woa-lm, lm, woa, two-step, li"),
    # A typo beside a good name was a note ("'wao' ... skipped") and exit 0; compare exits 2.
    (["--methods", "lm,wao", "--trials", "1", "--experiments", "guess"],
     "--methods: unknown method 'wao'; expected some of woa-lm, lm, woa, two-step, li"),
    (["--experiments", "noise,bogus"], "unknown experiment 'bogus'"),
])
def test_bad_options_exit_2_with_one_line(tmp_path, capsys, argv, text):
    out = tmp_path / "out"
    code = main(["reproduce", "--out", str(out)] + argv)
    err = capsys.readouterr().err
    assert code == 2
    assert text in err and err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists()


def test_out_that_is_a_file_is_refused_before_running(tmp_path, capsys):
    f = tmp_path / "taken"
    f.write_text("x")
    assert main(["reproduce", "--trials", "1", "--out", str(f)]) == 2
    assert "is not a folder" in capsys.readouterr().err
    assert f.read_text() == "x"


def test_few_trials_are_not_judged_against_the_floor(run_dir):
    # With 2 trials per point the empirical sd of the control variate means nothing: the
    # verdict must say "not judged", never "within 2 %".
    out, code, stdout, _ = run_dir
    assert "not judged" in stdout and "within 2 % everywhere" not in stdout
    assert "not judged below 10 trials" in (out / "report.md").read_text(encoding="utf-8")
