"""A stated centroid noise (``calibrate --noise``, ``calibrate(noise_px=)``) decides whether a fit
is accepted: residuals far above it exit 3 naming the cause, far below it warn only, honest data
pass at the stated false-alarm rate (:data:`starcal.core.diagnosis.NOISE_FALSE_ALARM`)."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from starcal import calibrate
from starcal.cli import main
from starcal.core.diagnosis import NOISE_FALSE_ALARM
from starcal.lab.simulate import simulate

from ..cli import run_cli as _cli


@pytest.fixture(scope="module")
def seed1(tmp_path_factory):
    """``starcal simulate --seed 1``: the paper preset, σ = 0.04 px, 197 positions."""
    p = tmp_path_factory.mktemp("noise") / "data.csv"
    assert main(["simulate", "--seed", "1", "-o", str(p)]) == 0
    return p


def test_two_step_far_above_the_stated_noise_exits_3_naming_the_method(seed1, tmp_path, capsys):
    # Two-step stops short: RMS / floor 1.42, χ² 775 on 384 dof (the bound at 1e-3 is 475).
    # Before, the fit exited 0 with "converged": true.
    out = tmp_path / "c.json"
    code, text, err = _cli(["calibrate", seed1, "--method", "two-step", "--noise", "0.04",
                            "-o", out], capsys)
    assert code == 3, err
    cause = [ln for ln in err.splitlines() if "far above the stated noise σ = 0.04 px" in ln]
    assert cause and "method two-step stops short" in cause[0]
    assert "false-alarm rate of 0.001 per calibration" in cause[0]
    assert "NOT BELIEVABLE" in err
    fit = json.loads(out.read_text())["fit"]
    assert fit["converged"] is False and fit["solver_converged"] is True
    t = fit["diagnosis"]["noise_test"]
    assert t["dof"] == 2 * 197 - 10 and t["false_alarm_rate"] == NOISE_FALSE_ALARM
    assert t["chi2"] > t["upper"] and fit["diagnosis"]["noise_like"] is False
    # The default path (no --noise) is what it was: exit 0, no noise test.
    out0 = tmp_path / "c0.json"
    assert _cli(["calibrate", seed1, "--method", "two-step", "-o", out0], capsys)[0] == 0
    d0 = json.loads(out0.read_text())["fit"]["diagnosis"]
    assert d0["noise_like"] is True and d0["noise_test"] is None


def test_noise_stated_too_small_exits_3_and_the_right_one_passes(seed1, capsys):
    # LM on σ = 0.04 px data: stating 0.02 px gives RMS / floor 1.82 (χ²/dof 3.3): exit 3 with
    # the cause; stating the true 0.04 px exits 0.
    code, text, err = _cli(["calibrate", seed1, "--method", "lm", "--noise", "0.02"], capsys)
    assert code == 3
    assert ("the residuals are far above the stated noise σ = 0.02 px: χ² = " in err
            and "the model does not describe the data, or the noise is larger than stated" in err)
    assert "RMS / floor = 1.8" in text and "noise test: χ² = " in text
    code, text, err = _cli(["calibrate", seed1, "--method", "lm", "--noise", "0.04"], capsys)
    assert code == 0, err
    assert "far above" not in err and "far below" not in err


def test_noise_stated_too_large_is_a_warning_not_a_failure(seed1, capsys):
    # Stating 0.1 px for σ = 0.04 px: χ²/dof 0.13, far below the lower 1e-3 quantile (0.79).
    code, _, err = _cli(["calibrate", seed1, "--method", "lm", "--noise", "0.1"], capsys)
    assert code == 0
    assert "WARNING: the residuals are far below the stated noise σ = 0.1 px" in err


@pytest.mark.parametrize("level", ["", "--frame-level"])
def test_noise_is_per_frame_and_frame_averaging_is_allowed_for(level, tmp_path, capsys):
    # simulate --frames 30 --noise 0.04: each position is a mean with σ 0.04/√30 = 0.0073 px.
    # The floor and the χ² test use that σ, so the honest --noise 0.04 passes (RMS / floor
    # about 1: before, the floor line said 0.18), and 0.1 px per frame warns.
    p = tmp_path / "f.csv"
    argv = ["simulate", "--frames", "30", "--noise", "0.04", "--seed", "1", "-o", p]
    assert main([str(a) for a in argv + ([level] if level else [])]) == 0
    code, text, err = _cli(["calibrate", p, "--method", "lm", "--noise", "0.04"], capsys)
    assert code == 0, err
    line = next(ln for ln in text.splitlines() if ln.startswith("statistical floor"))
    assert "0.04 px per frame (0.007303 px per position, 30 frames)" in line
    assert abs(float(line.rsplit("=", 1)[1]) - 1) < 0.11  # within the 1e-3 χ² bound (1.11)
    code, _, err = _cli(["calibrate", p, "--method", "lm", "--noise", "0.01"], capsys)
    assert code == 3 and "far above the stated noise σ = 0.01 px per frame" in err


def test_the_library_option_noise_px_decides_success(seed1):
    # woa-lm's option noise_px: its acceptance test said "the model may not describe the
    # data", yet the result was a success.
    from starcal import read_lab_csv

    d = read_lab_csv(seed1)
    r = calibrate(d, options={"noise_px": 0.02}, seed=0)
    assert r.converged and not r.success and r.status == 7
    assert "far above the stated noise σ = 0.02 px" in r.message
    assert calibrate(d, options={"noise_px": 0.04}, seed=0).success
    with pytest.raises(Exception, match="noise_px"):
        calibrate(d, "lm", noise_px=-1.0)


N_SETS = 200


def test_honest_data_fail_at_the_stated_rate():
    # 200 clean data sets (σ = 0.04 px, 197 positions), the default method, the true σ stated.
    # χ² ~ χ²(384) per set: the chance of a failure is NOISE_FALSE_ALARM = 1e-3, so the count
    # of failures is binomial(200, 1e-3): mean 0.2, P(>= 3) = 1.1e-3.  The mean of χ²/dof is
    # 1 with sd sqrt(2/384/200) = 0.0051 (bound: 4 sd) and its sd sqrt(2/384) = 0.072 (bound
    # ±20 %, the sd of a sample sd of 200 being 5 %).  Measured: 0 failures, mean 0.9998,
    # sd 0.070.
    fails, ratio = 0, []
    for s in range(N_SETS):
        sim = simulate("paper", n_points=197, noise_px=0.04, seed=50_000 + s)
        r = calibrate(sim.data, sensor=sim.sensor, seed=s, noise_px=0.04)
        t = r.diagnosis.noise_test
        fails += not r.success
        ratio.append(t.chi2 / t.dof)
    dof = 2 * 197 - 10
    print(f"{fails} of {N_SETS} failed; χ²/dof mean {np.mean(ratio):.4f}, sd {np.std(ratio):.4f}")
    assert fails <= 2
    assert abs(np.mean(ratio) - 1) < 4 * math.sqrt(2 / dof / N_SETS)
    assert abs(np.std(ratio, ddof=1) / math.sqrt(2 / dof) - 1) < 0.2


def test_positions_with_different_frame_counts_pass_at_their_own_sigma():
    # Positions averaging 1-30 frames (weighted by √n): position i has σ/√n_i.  40 seeded
    # sets, none may fail (expected 0.04 failures); with the per-frame σ taken for every
    # position (no √n) the residuals would be far below it, and a σ 30 % too small is caught.
    fails = 0
    for s in range(40):
        rng = np.random.default_rng(7_000 + s)
        sim = simulate("paper", n_points=197, noise_px=0.0, seed=s)
        n = rng.integers(1, 31, len(sim.data))
        e = 0.04 / np.sqrt(n)[:, None] * rng.standard_normal((len(n), 2))
        d = dataclasses.replace(sim.data, x=sim.data.x + e[:, 0], y=sim.data.y + e[:, 1],
                                n_frames=n)
        r = calibrate(d, "lm", sensor=sim.sensor, noise_px=0.04)
        assert r.weight_source == "frames"
        fails += not r.success
        if s == 0:
            assert "1-30 frames" in r.diagnosis.noise_test.label
            assert not calibrate(d, "lm", sensor=sim.sensor, noise_px=0.04 / 1.3).success
    assert fails == 0


def test_compare_reads_noise_as_calibrate_does(seed1, tmp_path, capsys):
    """compare --noise: σ of one frame too (it took it per position: RMS / floor 0.18 on honest
    30-frame means), and each method is held against it (two-step's χ² 775 on 384 dof)."""
    code, out, err = _cli(["compare", seed1, "--noise", "0.04", "--methods", "lm,two-step"],
                          capsys)
    assert code == 0
    rows = {line.split()[0]: line for line in out.splitlines() if line[:3] in ("lm ", "two")}
    assert rows["two-step"].endswith("not believable") and "far above the stated noise" in err
    assert rows["lm"].endswith("yes")
    frames = tmp_path / "avg30.csv"
    assert main(["simulate", "--frames", "30", "--seed", "1", "-o", str(frames)]) == 0
    code, out, _ = _cli(["compare", frames, "--noise", "0.04", "--methods", "lm"], capsys)
    ratio = float(next(line for line in out.splitlines() if line.startswith("lm ")).split()[2])
    # RMS / floor of honest data: sd about 1 / sqrt(2 (2N − P)) = 0.036; bound 4 sd.
    assert abs(ratio - 1) < 4 * 0.036, out
    assert "0.04 px per frame" in out


def test_compare_takes_a_sensor_file_as_calibrate_does(seed1, tmp_path, capsys):
    """README: the sensor options or --sensor TOML (compare refused --sensor)."""
    from pathlib import Path

    toml = Path(__file__).parents[2] / "src" / "starcal" / "examples" / "sensor.toml"
    code, out, _ = _cli(["compare", seed1, "--sensor", toml, "--methods", "lm"], capsys)
    assert code == 0 and out.splitlines()[2].startswith("lm ")
    code, _, err = _cli(["compare", seed1, "--sensor", toml, "--resolution", "1024x1024"],
                        capsys)
    assert code == 2 and "--sensor describes the sensor" in err


def test_validate_noise_is_per_frame_too(tmp_path, capsys):
    """validate --noise as calibrate's: σ of one frame (it took σ per position, so a two-step
    calibration that failed on 30-frame data passed validate at --noise 0.04)."""
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    assert main(["simulate", "--frames", "30", "--seed", "1", "-o", str(a)]) == 0
    assert main(["simulate", "--frames", "30", "--seed", "5", "-o", str(b)]) == 0
    cal = tmp_path / "ts.json"
    code, _, _ = _cli(["calibrate", a, "--method", "two-step", "-o", cal], capsys)
    code, out, err = _cli(["validate", cal, b, "--noise", "0.04", "--force"], capsys)
    assert code == 4 and "centroid σ 0.00730" in out and "does NOT FIT" in err
    good = tmp_path / "lm.json"
    assert main(["calibrate", str(a), "--method", "lm", "-o", str(good)]) == 0
    code, _, err = _cli(["validate", good, b, "--noise", "0.04"], capsys)
    assert code == 0 and "far below" not in err
    code, _, err = _cli(["validate", good, b, "--noise", "0.4"], capsys)  # 10x too large
    assert code == 0 and "far below the noise assumed" in err


def test_a_loose_ftol_that_stops_short_is_not_a_success(seed1, capsys):
    """woa-lm at --ftol 0.5 stopped at RMS 0.087 px (optimum 0.051), u0 25 stderr off, and
    exited 0 "global optimum accepted"; its residuals pass the whiteness test."""
    code, _, err = _cli(["calibrate", seed1, "--method", "woa-lm", "--seed", "1", "--ftol",
                         "0.5"], capsys)
    assert code == 3 and "stops short of the least-squares optimum (its loose ftol)" in err
    code, _, err = _cli(["calibrate", seed1, "--method", "woa-lm", "--seed", "1", "--ftol",
                         "1e-5"], capsys)
    assert code == 0, err  # loose, but within a stderr of the optimum: a warning only


@pytest.mark.parametrize("argv, words", [
    (["calibrate", "--noise", "1e-200"], "from 1e-09"),  # the floor underflowed: a traceback
    (["calibrate", "--free", "f,,u0"], "an empty name"),
    (["calibrate", "--free", "f,f,u0"], "names 'f' twice"),
    (["calibrate", "-o", "out.json/"], "a trailing slash names a folder"),
    (["compare", "--noise", "0"], "from 1e-09"),
])
def test_option_mistakes_of_the_lab_commands(seed1, tmp_path, capsys, argv, words, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = _cli([argv[0], seed1, *argv[1:]], capsys)
    assert code == 2 and words in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "out.json").exists()
