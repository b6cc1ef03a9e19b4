"""``validate``'s verdict: does new data fit a calibration?  Its false-alarm rate, and exit 4."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from starcal import Calibration, calibrate
from starcal.cli import main
from starcal.io.labcsv import format_lab_csv
from starcal.lab.simulate import PRESETS, simulate
from starcal.lab.validation import validate
from starcal.model.parameters import Parameters


@pytest.mark.slow
def test_false_alarm_rate_of_the_fit_test():
    # 300 pairs (calibrate one session, validate on an independent one of the same sensor):
    # under the null the p-value is uniform, so p < 0.05 in 15 ± 3.8 pairs (binomial); bound:
    # 3 sd.  (With the calibration's σ taken as exact, χ² instead of F, it was 2.2 % at the
    # stated 0.1 % over 2000 pairs.)
    ps = []
    for i in range(300):
        a = simulate("paper", n_points=197, noise_px=0.04, seed=i)
        start = a.truth.with_free(Parameters.nominal(a.sensor).free_names)
        r = calibrate(a.data, "lm", sensor=a.sensor, parameters=start)
        cal = Calibration.from_dict(Calibration.from_result(r).to_dict())
        ps.append(validate(cal, simulate("paper", n_points=197, noise_px=0.04,
                                         seed=10_000 + i).data).p_value)
    hits = int(np.sum(np.array(ps) < 0.05))
    print(f"p < 0.05 in {hits} of 300 pairs (expected 15 ± 3.8)")
    assert abs(hits - 15) <= 3 * math.sqrt(300 * 0.05 * 0.95)


def test_exit_4_when_the_sensor_moved(tmp_path, capsys):
    sim = simulate("paper", n_points=120, noise_px=0.04, seed=2)
    r = calibrate(sim.data, "lm", sensor=sim.sensor, seed=1)
    cal = tmp_path / "c.json"
    Calibration.from_result(r).save(cal)
    same = tmp_path / "same.csv"
    same.write_text(format_lab_csv(simulate("paper", n_points=120, noise_px=0.04, seed=3).data))
    assert main(["validate", str(cal), str(same)]) == 0
    assert "probability" in capsys.readouterr().out
    # The sensor re-mounted 1 arcmin off about its boresight: a star 600 px from the axis moves
    # 0.17 px (σ 0.04 px).
    sensor, values = PRESETS["paper"]
    moved = simulate("paper", n_points=120, noise_px=0.04, seed=4,
                     truth={**values, "phi3": values.get("phi3", 0.0) + math.radians(60 / 3600)})
    p = tmp_path / "moved.csv"
    p.write_text(format_lab_csv(moved.data))
    assert main(["validate", str(cal), str(p)]) == 4
    err = capsys.readouterr().err
    assert "does NOT FIT" in err and "Traceback" not in err


@pytest.mark.parametrize("calib_frames", [30, "30 but one 29"])
def test_new_data_of_another_frame_count_are_judged_by_their_own_noise(tmp_path, capsys,
                                                                       calib_frames):
    """A calibration from means of 30 frames, validated on single frames: the expected noise
    is the calibration's noise of one frame, not that of its 30-frame means (was exit 4 with
    "expected 0.0105 px", p = 3e-176, on correct data; and the file's noise meant per frame or
    per mean depending on whether the frame counts differed)."""
    a = simulate("paper", n_points=197, noise_px=0.04, n_frames=30, seed=1)
    data = a.data
    if calib_frames != 30:
        data = dataclasses.replace(data, n_frames=np.where(np.arange(197) == 1, 29, 30))
    src, cal, new = tmp_path / "a.csv", tmp_path / "a.json", tmp_path / "one.csv"
    src.write_text(format_lab_csv(data))
    assert main(["calibrate", str(src), "-o", str(cal)]) == 0
    d = Calibration.load(cal).fit
    # σ 0.04 px per frame, estimated on 2N − P = 384 dof: within 4 sd (0.04 / sqrt(768)).
    assert abs(d["noise_per_frame_px"] - 0.04) < 4 * 0.04 / math.sqrt(2 * 384)
    new.write_text(format_lab_csv(simulate("paper", n_points=197, noise_px=0.04, n_frames=1,
                                           seed=3).data))
    capsys.readouterr()
    code = main(["validate", str(cal), str(new)])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "centroid σ 0.040" in out
