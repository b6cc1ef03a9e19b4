"""The simulator: stars where it aims them, noise as stated, seeds that reproduce."""

from __future__ import annotations

import numpy as np
import pytest

from starcal.lab.simulate import PRESETS, grid_targets, simulate
from starcal.errors import InputError
from starcal.model.sensor import Sensor
from starcal.lab.problem import LabProblem


def test_noise_free_stars_land_on_their_targets():
    sim = simulate("paper", n_points=197, noise_px=0.0, seed=0)
    pb = LabProblem(sim.data, sim.truth)
    model = pb.predict(sim.truth.values).T
    np.testing.assert_allclose(model, sim.true_xy, atol=1e-9)
    np.testing.assert_array_equal(sim.data.xy, sim.true_xy)


def test_targets_cover_the_detector_evenly():
    s = Sensor(resolution_px=(1024, 1024))
    xy = grid_targets(s, 197)
    assert xy.shape == (197, 2)
    assert len(np.unique(np.round(xy, 6), axis=0)) == 197
    # Within the 2 % margin and spanning most of the detector.
    assert xy.min() >= -0.5 + 0.02 * 1024 - 1e-9 and xy.max() <= 1023.5 - 0.02 * 1024 + 1e-9
    assert np.ptp(xy[:, 0]) > 0.85 * 1024 and np.ptp(xy[:, 1]) > 0.85 * 1024
    # Every quadrant holds about a quarter of the points.
    q = (xy[:, 0] > 511.5).astype(int) * 2 + (xy[:, 1] > 511.5)
    assert np.bincount(q).min() >= 0.2 * 197


def test_non_square_detector():
    xy = grid_targets(Sensor(resolution_px=(1024, 512)), 60)
    assert xy.shape == (60, 2)
    assert xy[:, 1].max() < 512


@pytest.mark.parametrize("sigma", [0.02, 0.14])
def test_noise_has_the_stated_sigma(sigma):
    sim = simulate("paper", n_points=197, noise_px=sigma, seed=5)
    d = sim.data.xy - sim.true_xy
    # 394 draws: the sample sd has relative sd 1/sqrt(2·394) = 3.6 %; 15 % is > 4 sd.
    assert abs(d.std() / sigma - 1) < 0.15
    assert abs(d.mean()) < 4 * sigma / np.sqrt(d.size)


def test_frames_are_averaged():
    sim = simulate("paper", n_points=50, noise_px=0.1, n_frames=30, seed=2)
    assert sim.frames.shape == (50, 30, 2)
    np.testing.assert_allclose(sim.data.xy, sim.frames.mean(axis=1))
    assert (sim.data.n_frames == 30).all()
    d = sim.data.xy - sim.true_xy
    # The mean of 30 frames has σ/sqrt(30); 100 draws: relative sd of the sd is 7 %.
    assert abs(d.std() / (0.1 / np.sqrt(30)) - 1) < 0.3


def test_seed_reproduces_and_differs():
    a = simulate("paper", noise_px=0.04, seed=11).data.xy
    b = simulate("paper", noise_px=0.04, seed=11).data.xy
    c = simulate("paper", noise_px=0.04, seed=12).data.xy
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_custom_truth_and_sensor():
    sensor = Sensor((6e-3, 6e-3), (800, 600), 25.0)
    sim = simulate("paper", sensor=sensor, truth={"f": 25.3, "u0": 390.0, "v0": 310.0,
                                                  "phi3": 2.0}, n_points=40, seed=0)
    assert sim.truth["f"] == 25.3 and sim.truth["Dx"] == 6e-3 and sim.truth["phi3"] == 2.0
    assert sensor.contains(sim.data.x, sim.data.y).all()


@pytest.mark.parametrize("kw", [{"preset": "nope"}, {"noise_px": -1.0}, {"n_frames": 0},
                                {"n_points": 0}, {"noise_px": float("nan")}])
def test_bad_arguments(kw):
    with pytest.raises(InputError):
        simulate(**kw)


def test_presets_are_documented():
    assert "paper" in PRESETS
    sensor, truth = PRESETS["paper"]
    assert sensor.resolution_px == (1024, 1024) and truth["u0"] == 988.0
