"""Applying a calibration: pixel <-> vector round trips over the detector, and ``starcal apply``."""

from __future__ import annotations

import numpy as np
import pytest

from starcal.calibration import Calibration
from starcal.cli import main
from starcal.lab.simulate import PRESETS
from starcal.errors import ConvergenceError, InputError


@pytest.fixture(scope="module")
def cal():
    sensor, values = PRESETS["paper"]
    params = dict(values, Dx=sensor.pixel_size_mm[0], Dy=sensor.pixel_size_mm[1],
                  alpha=0.0, beta=0.0)
    return Calibration(sensor, params, {}, {"method": "test"})


def _angle(a, b):
    # Angle between unit vectors, accurate for tiny angles (unlike arccos).
    return 2 * np.arcsin(np.clip(np.linalg.norm(a - b, axis=-1) / 2, 0, 1))


def test_vector_pixel_vector_round_trip_over_the_detector(cal):
    # Directions covering the whole detector (and a 5 % margin beyond it): 101 x 101 pixels,
    # unprojected, then vector -> pixel -> vector.
    w, h = cal.sensor.resolution_px
    gx, gy = np.meshgrid(np.linspace(-0.05 * w, 1.05 * w, 101), np.linspace(-0.05 * h, 1.05 * h, 101))
    V = cal.pixel_to_vector(gx.ravel(), gy.ravel())
    np.testing.assert_allclose(np.linalg.norm(V, axis=1), 1.0, atol=1e-15)
    xy = cal.vector_to_pixel(V)
    V2 = cal.pixel_to_vector(xy[:, 0], xy[:, 1])
    assert _angle(V, V2).max() < 1e-10  # the criterion (rad)
    np.testing.assert_allclose(xy, np.column_stack([gx.ravel(), gy.ravel()]), atol=1e-8)


def test_boresight_and_principal_point(cal):
    xy = cal.vector_to_pixel([0.0, 0.0, 1.0])
    np.testing.assert_allclose(xy, [cal.parameters["u0"], cal.parameters["v0"]], atol=1e-12)


def test_errors_of_the_python_side(cal):
    with pytest.raises(InputError, match="behind the sensor"):
        cal.vector_to_pixel([[0, 0, 1], [0, 0, -1]])
    with pytest.raises(InputError, match="3 components"):
        cal.vector_to_pixel([1.0, 2.0])
    # The paper's distortion is invertible everywhere (1 + q1 r² + q2 r⁴ > 0 for all r), so
    # a barrel distortion that folds over: with q1 = −1e-3 mm⁻², q2 = 0 the distorted radius
    # peaks at 12.2 mm (about 2200 px) and no ideal point maps beyond it.
    for p in (3e3, 1e4):  # no root at all; a root beyond the fold (x, y mirrored)
        with pytest.raises(ConvergenceError, match="did not converge"):
            _folding(cal).pixel_to_vector(p, p)
    assert _folding(cal).unproject(2e3, 2e3)[1]  # still on the good side of the fold


def _folding(cal):
    return Calibration(cal.sensor, dict(cal.parameters, q1=-1e-3, q2=0.0), {}, {})


def test_save_load_apply(cal, tmp_path):
    p = tmp_path / "c.json"
    cal.save(p)
    again = Calibration.load(p)
    x = np.array([10.0, 500.0, 1000.0])
    np.testing.assert_array_equal(again.pixel_to_vector(x, x), cal.pixel_to_vector(x, x))


# -- the command ----------------------------------------------------------------------------
@pytest.fixture
def files(cal, tmp_path):
    c = tmp_path / "calib.json"
    cal.save(c)
    px = tmp_path / "pixels.csv"
    px.write_text("# star pixels\nstar,x_px,y_px\nA,0,0\nB,511.5,511.5\nC,1023,1023\n")
    return c, px


def test_cli_round_trip(files, tmp_path, capsys):
    c, px = files
    vec = tmp_path / "vectors.csv"
    back = tmp_path / "back.csv"
    assert main(["apply", str(c), "--to-vectors", str(px), "-o", str(vec)]) == 0
    lines = vec.read_text().splitlines()
    assert lines[0] == "star,v1,v2,v3" and lines[2].startswith("B,")
    V = np.array([[float(t) for t in l.split(",")[1:]] for l in lines[1:]])
    np.testing.assert_allclose(np.linalg.norm(V, axis=1), 1.0, atol=1e-15)
    assert main(["apply", str(c), "--to-pixels", str(vec), "-o", str(back)]) == 0
    xy = np.array([[float(t) for t in l.split(",")[1:]] for l in back.read_text().splitlines()[1:]])
    np.testing.assert_allclose(xy, [[0, 0], [511.5, 511.5], [1023, 1023]], atol=1e-8)
    # Without -o the CSV goes to stdout.
    capsys.readouterr()
    assert main(["apply", str(c), "--to-vectors", str(px)]) == 0
    assert capsys.readouterr().out.splitlines()[0] == "star,v1,v2,v3"


def _bad(files, tmp_path):
    c, px = files
    t = tmp_path
    fold = t / "fold.json"
    _folding(Calibration.load(c)).save(fold)
    (t / "nocol.csv").write_text("x,y\n1,2\n")
    (t / "text.csv").write_text("x_px,y_px\n1,abc\n")
    (t / "behind.csv").write_text("v1,v2,v3\n0,0,1\n0.1,0,-1\n")
    (t / "fold.csv").write_text("x_px,y_px\n1e7,1e7\n")
    (t / "notjson.json").write_text("{")
    (t / "other.json").write_text('{"format": "something else"}')
    return [
        (["apply", str(c), "--to-vectors", str(t / "missing.csv")], "no such file"),
        (["apply", str(t / "missing.json"), "--to-vectors", str(px)], "no such file"),
        (["apply", str(t / "notjson.json"), "--to-vectors", str(px)], "not a JSON file"),
        (["apply", str(t / "other.json"), "--to-vectors", str(px)], "not a starcal calibration"),
        (["apply", str(c), "--to-vectors", str(t / "nocol.csv")], "missing column(s) x_px"),
        (["apply", str(c), "--to-vectors", str(t / "text.csv")], "line 2"),
        (["apply", str(c), "--to-pixels", str(t / "behind.csv")], "line 3"),
        (["apply", str(c), "--to-pixels", str(px)], "missing column"),
        (["apply", str(fold), "--to-vectors", str(t / "fold.csv")], "cannot be inverted"),
        (["apply", str(c), "--to-vectors", str(px), "--to-pixels", str(px)], "not allowed"),
        (["apply", str(c)], "required"),
        (["apply", str(c), "--to-vectors", str(px), "-o", str(t / "nodir" / "o.csv")],
         "does not exist"),
    ]


def test_cli_bad_input_exit_2_one_line_nothing_written(files, tmp_path, capsys):
    out = tmp_path / "out.csv"
    for argv, words in _bad(files, tmp_path):
        capsys.readouterr()
        code = _run(argv + (["-o", str(out)] if "-o" not in argv else []))
        err = capsys.readouterr().err
        assert code == 2, (argv, err)
        assert words in err, (argv, err)
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
        assert not out.exists()
        assert not list(tmp_path.glob(".out.csv*"))  # no temporary file left either


def _run(argv):
    # argparse's own errors leave through SystemExit; the others return the code.
    try:
        return main(argv)
    except SystemExit as e:
        return e.code
