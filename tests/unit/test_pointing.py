"""The pointing-uncertainty maps (starcal.core.pointing) and their place in the calibration file."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

import starcal
from starcal.calibration import Calibration
from starcal.core import pointing as pt
from starcal.errors import InputError
from starcal.model import camera
from starcal.model.parameters import DEFAULT_FREE
from starcal.sky.simulate import DEFAULT_TRUTH

LAB = list(starcal.simulate("paper").truth.intrinsics())
SKY = [DEFAULT_TRUTH[n] for n in ("f", "u0", "v0", "q1", "q2", "p1", "p2")] + [1.0, 1.0]
NAMES = ("f", "u0", "v0", "q1", "q2", "p1", "p2")
ORDER = ("f", "u0", "v0", "q1", "q2", "p1", "p2", "Dx", "Dy")


def _with(intr, **kw):
    out = list(intr)
    for k, v in kw.items():
        out[ORDER.index(k)] = v
    return out


def _pixels(n=30, res=(1024, 1024), seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-0.5, res[0] - 0.5, n), rng.uniform(-0.5, res[1] - 0.5, n)


@pytest.fixture(scope="module")
def lab_fit():
    sim = starcal.simulate("paper", noise_px=0.04, seed=2)
    return starcal.calibrate(sim.data, "lm", sensor=sim.sensor,
                             parameters=sim.truth.with_free(DEFAULT_FREE), seed=0)


@pytest.mark.parametrize("intr,res", [(LAB, (1024, 1024)), (SKY, (1024, 768)),
                                      (_with(LAB, Dy=6.1e-3), (1024, 1024))])
def test_direction_jacobian_matches_central_differences(intr, res):
    x, y = _pixels(res=res)
    V, G, ok = pt.direction_jacobian(x, y, intr, NAMES)
    assert ok.all()
    for j, n in enumerate(NAMES):
        v = intr[ORDER.index(n)]
        h = 1e-4 if n in ("u0", "v0") else (1e-3 * abs(v) if n[0] in "qp" else 1e-6 * abs(v))
        Vp, Vm = (camera.unproject(x, y, *_with(intr, **{n: v + s * h})).V for s in (1, -1))
        np.testing.assert_allclose(G[..., j], (Vp - Vm) / (2 * h),
                                   atol=1e-6 * np.abs(G[..., j]).max())
    # Every column is perpendicular to the direction: |δd| is the angle.
    assert np.abs(np.einsum("mi,mip->mp", V, G)).max() < 1e-12 * np.abs(G).max()


def test_remove_rotation_removes_exactly_the_rotations():
    rng = np.random.default_rng(1)
    x, y = _pixels(50)
    V, G, _ = pt.direction_jacobian(x, y, LAB, NAMES)
    Om = rng.normal(size=(3, len(NAMES)))
    rot = np.cross(Om.T[None], V[:, None]).transpose(0, 2, 1)  # ω × V for each column
    assert np.abs(pt.remove_rotation(V, rot, V, rot)).max() < 1e-12
    R1 = pt.remove_rotation(V, G, V, G)
    np.testing.assert_allclose(pt.remove_rotation(V, R1, V, R1), R1,
                               atol=1e-12 * np.abs(G).max())
    np.testing.assert_allclose(pt.remove_rotation(V, G + rot, V, G + rot), R1,
                               atol=1e-10 * np.abs(G).max())


def test_grids_nodes_and_alignment_cells():
    xs, ys = pt.map_grid((1024, 768))
    assert (len(xs), len(ys)) == (17, 13) and xs[-1] == 1023 and ys[-1] == 767
    assert [len(a) for a in pt.map_grid((1024, 1024))] == [17, 17]
    assert [len(a) for a in pt.map_grid((768, 1024))] == [13, 17]
    x, y = pt.alignment_points((1024, 768), 32)
    assert len(x) == 32 * 24
    assert x.min() == pytest.approx(-0.5 + 16) and y.max() == pytest.approx(767.5 - 16)


def test_relative_map_settles_with_the_alignment_cells_and_not_on_the_output_grid():
    cov = np.diag([1e-6, 4.0, 4.0, 1e-14, 1e-20, 1e-12, 1e-12])
    maps = [pt.pointing_map(SKY, cov, NAMES, (1024, 768), n_long=9, n_align=n).relative_arcsec
            for n in (32, 128)]
    # The midpoint rule of the area average: 32 cells are within 1 % of 128.
    assert np.abs(maps[0] / maps[1] - 1).max() < 0.01
    a = pt.pointing_map(SKY, cov, NAMES, (1024, 768), n_long=5)
    b = pt.pointing_map(SKY, cov, NAMES, (1024, 768), n_long=17)
    # The 5 x 4 nodes are among the 17 x 13: the alignment is the detector's, not the grid's.
    np.testing.assert_allclose(a.relative_arcsec, b.relative_arcsec[::4, ::4], rtol=1e-12)


def test_lab_map_uses_the_marginal_intrinsic_covariance(lab_fit):
    m = pt.result_map(lab_fit)
    idx = [lab_fit.free_names.index(n) for n in NAMES]
    C = lab_fit.covariance[np.ix_(idx, idx)]
    x, y = np.meshgrid(m.x_px, m.y_px)
    G, Gr, _ = pt.operators(x.ravel(), y.ravel(), lab_fit.parameters.intrinsics(), NAMES,
                            (1024, 1024))
    np.testing.assert_allclose(m.absolute_arcsec.ravel(),
                               pt.angle_sigma(G, C) * pt.ARCSEC_PER_RAD, rtol=1e-12)
    # The paper's coupling: the principal point and the tilts trade, so the absolute figure
    # (~120 arcsec) dwarfs the relative one (0.1-1 arcsec).  Holding phi fixed (conditioning on
    # it) would hide that: its absolute figure is far smaller.
    assert 100 < m.absolute_arcsec.min() and m.absolute_arcsec.max() < 150
    assert 0.1 < m.relative_arcsec.min() and m.relative_arcsec.max() < 1.2
    P = np.linalg.inv(lab_fit.covariance)
    cond = np.linalg.inv(P[np.ix_(idx, idx)])
    assert (pt.angle_sigma(G, cond) * pt.ARCSEC_PER_RAD).max() < 0.1 * m.absolute_arcsec.min()
    worst, wx, wy = m.worst_relative()
    assert worst == m.relative_arcsec.max() and (wx, wy) == (0.0, 0.0)


def test_map_of_a_saved_calibration_equals_the_results(lab_fit):
    cal = Calibration.from_dict(json.loads(Calibration.from_result(lab_fit).to_json()), "c.json")
    cov, names = cal.covariance()
    np.testing.assert_allclose(cov, lab_fit.covariance, rtol=1e-9,
                               atol=1e-12 * np.abs(lab_fit.covariance).max())
    assert names == lab_fit.free_names
    x, y = _pixels(20)
    for relative in (True, False):
        want = pt.pointing_sigma(x, y, lab_fit.parameters.intrinsics(), lab_fit.covariance,
                                 lab_fit.free_names, (1024, 1024), relative=relative)
        np.testing.assert_allclose(cal.pointing_uncertainty(x, y, relative=relative), want,
                                   rtol=1e-8)
    # Shapes follow the pixels.
    assert cal.pointing_uncertainty(np.zeros((2, 3)), 5.0).shape == (2, 3)
    # The stored grid: 17 x 17, rows following y_px, 6 significant digits.
    stored = cal.pointing_map
    fresh = pt.result_map(lab_fit)
    np.testing.assert_array_equal(stored.x_px, fresh.x_px)
    np.testing.assert_allclose(stored.relative_arcsec, fresh.relative_arcsec, rtol=1e-5)
    np.testing.assert_allclose(stored.absolute_arcsec, fresh.absolute_arcsec, rtol=1e-5)
    d = cal.to_dict()["pointing_uncertainty"]
    assert len(d["y_px"]) == len(d["relative_arcsec"]) == 17
    assert all(len(r) == len(d["x_px"]) for r in d["absolute_arcsec"])
    assert "alignment" in d


def test_sky_result_writes_its_map_too():
    sim = starcal.sky.simulate_sky(4, 20, 0.1, seed=3, truth={"q2": 0, "p1": 0, "p2": 0})
    fit = starcal.fit_sky(sim.matches, (1024, 768), starcal.sky.model_free(["q1"]), seed=0)
    d = Calibration.from_result(fit).to_dict()["pointing_uncertainty"]
    assert (len(d["x_px"]), len(d["y_px"])) == (17, 13)
    m = pt.result_map(fit)
    assert m.finite and m.absolute_arcsec.min() > m.relative_arcsec.max()


def _good_dict(lab_fit):
    return json.loads(Calibration.from_result(lab_fit).to_json())


@pytest.mark.parametrize("edit,message", [
    (lambda p: p.update(x_px="0,1"), "pointing_uncertainty.x_px must be a list"),
    (lambda p: p.update(y_px=[0.0]), "pointing_uncertainty.y_px must be a list of at least 2"),
    (lambda p: p["x_px"].reverse(), "pointing_uncertainty.x_px must increase"),
    (lambda p: p["x_px"].__setitem__(1, True), r"pointing_uncertainty.x_px\[1\] must be a number"),
    (lambda p: p["relative_arcsec"].pop(), "relative_arcsec must be a list of 17 rows"),
    (lambda p: p["absolute_arcsec"][3].pop(), r"absolute_arcsec\[3\] must be a list of 17"),
    (lambda p: p["relative_arcsec"][2].__setitem__(5, -1.0),
     r"relative_arcsec\[2\]\[5\] must be >= 0"),
    (lambda p: p["relative_arcsec"][2].__setitem__(5, "0.2"),
     r"relative_arcsec\[2\]\[5\] must be a number"),
])
def test_a_malformed_map_is_one_input_error(lab_fit, edit, message):
    d = _good_dict(lab_fit)
    edit(d["pointing_uncertainty"])
    with pytest.raises(InputError, match=message) as e:
        Calibration.from_dict(d, "calib.json")
    assert str(e.value).startswith("calib.json: ")
    d = _good_dict(lab_fit)
    d["pointing_uncertainty"] = [1, 2]
    with pytest.raises(InputError, match="must be an object"):
        Calibration.from_dict(d, "calib.json")


def test_null_values_mean_undetermined_and_a_file_without_map_has_none(lab_fit):
    d = _good_dict(lab_fit)
    d["pointing_uncertainty"]["relative_arcsec"][0][0] = None
    cal = Calibration.from_dict(d, "c.json")
    assert np.isnan(cal.pointing_map.relative_arcsec[0, 0])
    del d["pointing_uncertainty"]
    assert Calibration.from_dict(d, "c.json").pointing_map is None


def test_no_or_bad_covariance_in_the_file_is_one_input_error(lab_fit):
    d = _good_dict(lab_fit)
    bad = copy.deepcopy(d)
    del bad["correlation"]
    with pytest.raises(InputError, match="c.json: no \"correlation\""):
        Calibration.from_dict(bad, "c.json").pointing_uncertainty(0, 0)
    bad = copy.deepcopy(d)
    bad["correlation"]["matrix"][0].pop()
    with pytest.raises(InputError, match="correlation.matrix must be 10 x 10"):
        Calibration.from_dict(bad, "c.json").pointing_uncertainty(0, 0)
    bad = copy.deepcopy(d)
    bad["correlation"]["names"][0] = "zz"
    with pytest.raises(InputError, match="zz has no stderr"):
        Calibration.from_dict(bad, "c.json").pointing_uncertainty(0, 0)
    # An undetermined stderr (null) is an infinite uncertainty, not a crash.
    bad = copy.deepcopy(d)
    bad["stderr"]["q2"] = None
    assert np.isinf(Calibration.from_dict(bad, "c.json").pointing_uncertainty(10, 10))


def test_actual_errors_of_a_rotated_model_are_absolute_only():
    # A principal point 1 px off turns every direction by about one pixel's angle (less off
    # axis, by the field angle's cos²), but that is almost a rotation: after the best one, 2 %
    # of it is left (the pixel's angle shrinks towards the corners, about 0.9° away).
    x, y = _pixels(40)
    truth = LAB
    cal = _with(LAB, u0=LAB[1] + 1.0)
    a, r = pt.pointing_errors(truth, cal, x, y, (1024, 1024))
    one_px = pt.ARCSEC_PER_RAD * 5.5e-3 / LAB[0]
    assert (0.95 * one_px < a * pt.ARCSEC_PER_RAD).all()
    assert (a * pt.ARCSEC_PER_RAD < 1.001 * one_px).all()
    assert (r * pt.ARCSEC_PER_RAD).max() < 0.03 * one_px
    a0, r0 = pt.pointing_errors(truth, truth, x, y, (1024, 1024))
    assert a0.max() < 1e-12 and r0.max() < 1e-12
