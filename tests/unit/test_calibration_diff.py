"""``starcal diff`` (starcal.calibration_diff): the projection difference of two calibrations
after the best-aligning rotation, held against both covariances by a χ² over the grid.

The statistics: under "both calibrate one camera" the verdict "differ" comes at the stated
false-alarm rate.  Checked on 300 pairs of honest lab calibrations of one simulated camera
(60 positions each, σ 0.04 px, LM from the truth, fixed seeds) at a rate of 0.05, where the
binomial standard deviation of the fraction is sqrt(0.05 · 0.95 / 300) = 0.0126: the bound
0.05 ± 3σ = [0.012, 0.088] fails a broken χ² by far (without the rotation taken out of the
covariance, or with each calibration linearised at its own parameters, nearly every pair
"differs").  Measured: 0.077 at these seeds (seeds 1000-1599, fixed before looking: 2.1σ
above 0.05, the luck of these seeds); over 3000 pairs (seeds 1000-2999, 5000-6999,
9000-10999) 0.054 at 0.05, 0.013 at 0.01, 0.001 at 0.001.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

import starcal
from starcal.calibration import Calibration
from starcal.calibration_diff import CalibrationDiff, calibration_diff
from starcal.core.pointing import PointingOutcome
from starcal.errors import InputError
from starcal.lab.simulate import simulate
from starcal.model.parameters import DEFAULT_FREE
from starcal.model.rotations import rotation_from_vector
from tests.cli import run_cli

NO_MAP = PointingOutcome(None, "not needed here")
#: The paper's f at +18.5 ppm/°C over 40 °C (MDIS's slope, issue 18): 740 ppm.
F_40C = 35.042 * (1 + 18.5e-6 * 40)


def _lab(seed: int, n_points: int = 60, truth=None, camera_model=None, free=None):
    sim = simulate("paper", n_points=n_points, noise_px=0.04, seed=seed, truth=truth)
    if camera_model is not None:  # from the nominal values of that model
        return starcal.calibrate(sim.data, "lm", camera_model=camera_model, free=free, seed=0)
    free = tuple(free.split(",")) if isinstance(free, str) else free
    start = sim.truth.with_free(free or DEFAULT_FREE)  # LM from the truth
    return starcal.calibrate(sim.data, "lm", parameters=start, seed=0)


def _cal(result) -> Calibration:
    assert result.success, result.message
    return Calibration.from_result(result, pointing=NO_MAP)


@pytest.fixture(scope="module")
def pair():
    return _cal(_lab(1)), _cal(_lab(2))


def test_identical_calibrations_have_no_difference(pair):
    a, _ = pair
    d = calibration_diff(a, a)
    assert isinstance(d, CalibrationDiff)
    assert np.nanmax(d.difference_arcsec) < 1e-9 and d.chi2 < 1e-12
    assert d.dof == 7 and not d.differ and d.rotation_arcsec < 1e-6
    assert d.difference_arcsec.shape == (17, 17) and d.difference_px.shape == (17, 17, 2)
    json.dumps(d.to_json())


def test_a_rotated_copy_differs_by_nothing_after_the_alignment(pair):
    a, _ = pair
    # The installation (turntable mounting) is no part of the projection: exactly nothing.
    moved = dataclasses.replace(a, parameters={**a.parameters, "phi1": 0.01, "phi3": 0.3})
    assert calibration_diff(a, moved).chi2 < 1e-12
    # A sensor frame turned by 0.5 deg (a boresight change): aligned away.
    R0 = rotation_from_vector(np.array([0.004, -0.006, 0.005]))

    class Turned(Calibration):
        def unproject(self, x, y):
            V, ok = super().unproject(x, y)
            return V @ R0.T, ok

    turned = Turned(**{f.name: getattr(a, f.name) for f in dataclasses.fields(a)})
    d = calibration_diff(turned, a)
    assert abs(d.rotation_arcsec - math.degrees(np.linalg.norm([0.004, -0.006, 0.005]))
               * 3600) < 1e-3
    assert np.nanmax(d.difference_arcsec) < 1e-6 and d.chi2 < 1e-6 and not d.differ


def test_false_alarms_of_300_honest_pairs_come_at_the_stated_rate():
    # 300 pairs of one camera, one temperature, independent sessions (about 4 s).
    sim = simulate("paper", n_points=60, noise_px=0.04, seed=0)
    start = sim.truth.with_free(DEFAULT_FREE)

    def cal(seed):
        s = simulate("paper", n_points=60, noise_px=0.04, seed=seed, truth=sim.truth)
        return _cal(starcal.calibrate(s.data, "lm", parameters=start, seed=0))

    n, rate = 300, 0.05
    differ = [calibration_diff(cal(1000 + 2 * i), cal(1001 + 2 * i), false_alarm=rate).differ
              for i in range(n)]
    frac = float(np.mean(differ))
    sd = math.sqrt(rate * (1 - rate) / n)
    print(f"false alarms: {frac:.3f} of {n} pairs at a stated rate of {rate}")
    assert abs(frac - rate) <= 3 * sd, frac


def test_f_moved_by_740_ppm_is_a_clear_difference():
    # The paper's sensor at 0 and 40 °C with f at +18.5 ppm/°C: 197 positions each.
    a = _cal(_lab(11, 197))
    b = _cal(_lab(12, 197, truth={"f": F_40C}))
    d = calibration_diff(a, b)
    print(d.summary())
    assert d.differ and d.chi2 > 1000 and d.dof == 7
    big, px, x, y = d.largest()
    # A scale change about the detector's centre once the rotation is out: 740 ppm of the
    # corner's 724 px is 0.54 px, at a corner.
    assert 0.4 < px < 0.65 and x in (0, 1023) and y in (0, 1023)
    same = calibration_diff(a, _cal(_lab(13, 197)))
    assert not same.differ


def test_across_camera_models():
    # A lens both models describe (no tangential terms): Brown and Kannala-Brandt.
    flat = {"p1": 0.0, "p2": 0.0}
    bfree, kfree = "f,u0,v0,q1,q2,phi1,phi2,phi3", "f,u0,v0,k1,k2,phi1,phi2,phi3"
    b1 = _cal(_lab(21, 197, truth=flat, camera_model="brown", free=bfree))
    k1 = _cal(_lab(21, 197, truth=flat, camera_model="kannala-brandt", free=kfree))
    k2 = _cal(_lab(22, 197, truth=flat, camera_model="kannala-brandt", free=kfree))
    same_data = calibration_diff(b1, k1)
    assert same_data.linearised == "each" and not same_data.differ
    assert same_data.rms_px < 0.01  # the models' shapes differ by thousandths of a px
    two_sessions = calibration_diff(b1, k2)
    assert not two_sessions.differ and two_sessions.dof == 5
    assert calibration_diff(k2, b1).chi2 == pytest.approx(two_sessions.chi2, rel=1e-6)
    # The paper's lens has tangential terms Kannala-Brandt lacks: its calibration is a
    # different projection (0.35 px at a corner), and diff says so.
    brown = _cal(_lab(23, 197))
    kb = _cal(_lab(23, 197, camera_model="kannala-brandt",
                   free="f,u0,v0,k1,k2,k3,k4,phi1,phi2,phi3"))
    assert calibration_diff(brown, kb).differ


def test_two_sky_calibrations_of_one_camera_agree():
    from starcal.sky.fit import fit_from_start, model_free
    from starcal.sky.simulate import simulate_sky

    free = model_free(("q1",))
    truth = {"q2": 0.0, "p1": 0.0, "p2": 0.0}
    cals = []
    for seed in (31, 32):
        s = simulate_sky(5, 24, 0.15, seed=seed, truth=truth)
        r = fit_from_start(s.matches, (1024, 768), free, s.truth["f"], s.attitudes,
                           values={"u0": s.truth["u0"], "v0": s.truth["v0"],
                                   "q1": s.truth["q1"]})
        cals.append(_cal(r))
    d = calibration_diff(*cals)
    assert d.dof == 4 and not d.differ
    assert d.difference_arcsec.shape == (13, 17)


def test_different_detectors_and_no_covariance_are_clear_errors(pair, tmp_path):
    a, b = pair
    other = dataclasses.replace(b, sensor=dataclasses.replace(b.sensor,
                                                              resolution_px=(2048, 2048)))
    with pytest.raises(InputError, match="different detectors"):
        calibration_diff(a, other)
    bare = dataclasses.replace(b, extra={})
    with pytest.raises(InputError, match="no \"correlation\""):
        calibration_diff(a, bare)
    with pytest.raises(InputError, match="false-alarm"):
        calibration_diff(a, b, false_alarm=1.5)


def test_cli_exit_codes_map_and_bad_input(tmp_path, capsys):
    a = _cal(_lab(41, 197))
    b = _cal(_lab(42, 197))
    hot = _cal(_lab(43, 197, truth={"f": F_40C}))
    for name, c in (("a", a), ("b", b), ("hot", hot)):
        c.save(tmp_path / f"{name}.json")
    A, B, H = (str(tmp_path / f"{n}.json") for n in ("a", "b", "hot"))
    code, out, err = run_cli(["diff", A, B], capsys)
    assert code == 0 and "agree within their uncertainty" in out and not err
    assert "largest" in out and "RMS" in out and "degrees of freedom" in out
    png = tmp_path / "map.png"
    code, out, err = run_cli(["diff", A, H, "--plot", png, "--false-alarm", "1e-6"], capsys)
    assert code == 4 and "DIFFER" in err and png.stat().st_size > 10_000
    # Bad input: one line, exit 2.
    starcal.simulate("paper", seed=1)
    truth = tmp_path / "truth.json"
    code, _, _ = run_cli(["simulate", "--seed", "1", "--points", "20", "-o",
                          tmp_path / "s.csv", "--truth", truth], capsys)
    assert code == 0
    for argv, words in ((["diff", A, tmp_path / "missing.json"], "missing.json"),
                        (["diff", A, truth], "covariance"),
                        (["diff", A, B, "--false-alarm", "2"], "between 0 and 1"),
                        (["diff", A, B, "--grid", "1"], "--grid"),
                        (["diff", A, B, "--plot", tmp_path / "map.xyz"], "xyz")):
        code, out, err = run_cli(argv, capsys)
        assert code == 2, (argv, err)
        assert len(err.strip().splitlines()) == 1 and words in err, err
