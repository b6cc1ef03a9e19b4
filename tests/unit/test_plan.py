"""Planning turntable positions (starcal.lab.plan) and the positions file."""

from __future__ import annotations

import numpy as np
import pytest

import starcal
from starcal.core import pointing as pt
from starcal.solvers.covariance import covariance_from_jacobian
from starcal.errors import InputError
from starcal.io.labcsv import format_positions_csv, read_positions_csv
from starcal.lab import plan as pl
from starcal.lab.problem import LabProblem
from starcal.model.parameters import DEFAULT_FREE

SIM = starcal.simulate("paper", noise_px=0.0)
TRUTH = SIM.truth.with_free(DEFAULT_FREE)
RES = SIM.sensor.resolution_px


@pytest.fixture(scope="module")
def planner():
    return pl.Planner(TRUTH, SIM.sensor)


def test_position_jacobian_is_the_calibrations():
    J = pl.position_jacobian(TRUTH, SIM.data.theta1, SIM.data.theta2)  # (N, 2, P)
    _, Jk = LabProblem(SIM.data, TRUTH).residuals_and_jacobian(TRUTH.pack())  # (2N, P)
    err = np.abs(np.concatenate([J[:, 0], J[:, 1]]) - Jk) / np.abs(Jk).max(axis=0)
    assert err.max() < 1e-9


def test_prediction_is_the_pointing_map_of_the_cramer_rao_covariance():
    J = pl.position_jacobian(TRUTH, SIM.data.theta1, SIM.data.theta2)
    rel = pl.predicted_relative(J, pl.relative_operator(TRUTH, RES, 9), 0.04)
    cov = covariance_from_jacobian(np.concatenate([J[:, 0], J[:, 1]]), 0.04**2,
                                   TRUTH.free_names, [])
    m = pt.pointing_map(TRUTH.intrinsics(), cov, TRUTH.free_names, RES, n_long=9)
    np.testing.assert_allclose(rel, m.relative_arcsec.ravel(), rtol=1e-7)


def test_even_design_is_the_simulators_grid(planner):
    e = planner.even(197)
    assert np.abs(e.theta1 - SIM.data.theta1).max() < 1e-15
    assert np.abs(e.theta2 - SIM.data.theta2).max() < 1e-15
    np.testing.assert_allclose(e.targets, SIM.true_xy, atol=1e-9)
    # The research prototype's figures for this design: mean 0.2626, worst 1.082 arcsec.
    assert e.mean_arcsec == pytest.approx(0.2626, abs=1e-4)
    assert e.worst_arcsec == pytest.approx(1.0819, abs=1e-4)
    assert e.relative_arcsec.shape == (17, 17)


def _small(seed=0):
    cand = np.column_stack([g.ravel() for g in np.meshgrid(np.linspace(30, 990, 9),
                                                          np.linspace(30, 990, 9))])
    t1, t2 = starcal.lab.simulate.angles_for_pixels(TRUTH, cand)
    Jc = pl.position_jacobian(TRUTH, t1, t2)
    G = pl.relative_operator(TRUTH, RES, 5)
    start = np.random.default_rng(seed).choice(len(cand), 14, replace=False)
    return Jc, G, start


def test_woodbury_scores_equal_brute_force():
    Jc, G, start = _small()
    s = pl._scales(Jc.reshape(-1, Jc.shape[-1]))
    Js, Gs = Jc * s, G * s
    Jd = Js[start].reshape(-1, Js.shape[-1])
    C = np.linalg.inv(Jd.T @ Jd)
    B = Gs @ C
    score = pl._scores(B, np.einsum("mip,mip->m", B, Gs), Js, C)
    for k in (0, 7, 40, 80):
        Jk = np.concatenate([Jd, Js[k]])
        assert score[k] == pytest.approx(pt.angle_sigma(Gs, np.linalg.inv(Jk.T @ Jk)).mean(),
                                         rel=1e-8)


def test_exchange_improves_and_keeps_positions_distinct():
    Jc, G, start = _small()
    design, hist = pl.exchange(Jc, G, start, max_passes=10, tol=0.0)
    assert len(design) == len(start) == len(set(design.tolist()))
    assert all(b <= a * (1 + 1e-12) for a, b in zip(hist, hist[1:])) and hist[-1] < hist[0]
    # The criterion reported is that of the design returned.
    got = pl.predicted_relative(Jc[design], G, 1.0) / pt.ARCSEC_PER_RAD
    assert got.mean() == pytest.approx(hist[-1], rel=1e-9)
    with pytest.raises(ValueError, match="repeats"):
        pl.exchange(Jc, G, [0, 0, 1, 2, 3, 4, 5, 6])


def test_optimal_design_beats_the_even_one_and_the_smallest_n_is_the_smallest():
    planner = pl.Planner(TRUTH, SIM.sensor, candidates=(21, 21))  # a reduced size: fast
    even = planner.even(30)
    opt = planner.optimal(30)
    assert opt.mean_arcsec < even.mean_arcsec and opt.n_points == 30
    assert len({(a, b) for a, b in zip(opt.theta1, opt.theta2)}) == 30
    # Its angles aim where it says (at the nominal values, which are the truth here).
    xy = starcal.lab.simulate.pixels_at_angles(TRUTH, SIM.sensor, opt.theta1, opt.theta2)
    np.testing.assert_allclose(xy, opt.targets, atol=1e-8)
    # Inside the margin.
    assert (opt.targets > -0.5 + 0.02 * 1024 - 1e-9).all()
    assert (opt.targets < 1023.5 - 0.02 * 1024 + 1e-9).all()
    n, match = planner.smallest_matching(even.mean_arcsec, 30)
    assert match.n_points == n < 30 and match.mean_arcsec <= even.mean_arcsec
    assert planner.optimal(n - 1).mean_arcsec > even.mean_arcsec


def test_planner_refuses_a_bad_margin_or_noise():
    with pytest.raises(InputError, match="--margin 0.5"):
        pl.Planner(TRUTH, SIM.sensor, margin=0.5)
    with pytest.raises(InputError, match="--noise"):
        pl.Planner(TRUTH, SIM.sensor, sigma_px=0.0)


def test_positions_file_round_trip_and_its_mistakes(tmp_path, planner):
    e = planner.even(12)
    path = tmp_path / "p.csv"
    path.write_text(format_positions_csv(e.theta1, e.theta2, e.targets, ["a comment"]))
    text = path.read_text()
    assert text.startswith("# a comment\ntheta1_deg,theta2_deg,target_x_px,target_y_px\n")
    a, b = read_positions_csv(path)
    np.testing.assert_allclose(a, e.theta1, rtol=1e-15, atol=1e-17)
    np.testing.assert_allclose(b, e.theta2, rtol=1e-15, atol=1e-17)
    lines = text.splitlines()
    (tmp_path / "dup.csv").write_text("\n".join(lines + [lines[3]]) + "\n")
    with pytest.raises(InputError, match=r"dup.csv, line 15: the same turntable position as "
                       r"line 4"):
        read_positions_csv(tmp_path / "dup.csv")
    (tmp_path / "far.csv").write_text("theta1_deg,theta2_deg\n400,0\n")
    with pytest.raises(InputError, match=r"far.csv, line 2: theta1_deg = 400 is beyond"):
        read_positions_csv(tmp_path / "far.csv")
    (tmp_path / "cols.csv").write_text("theta1,theta2_deg\n1,0\n")
    with pytest.raises(InputError, match="cols.csv"):
        read_positions_csv(tmp_path / "cols.csv")
