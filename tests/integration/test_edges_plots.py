"""Figures are written in the format their file name's suffix names (matplotlib's savefig).

``--plot r.jpg`` used to write PNG bytes into r.jpg.  Now the suffix decides (PNG without
one); a suffix matplotlib cannot write is refused before the fit, exit 2, nothing written.
"""

from __future__ import annotations

import pytest

from starcal.cli import main
from starcal.errors import InputError
from starcal.plots import image_format, image_formats

MAGIC = {"png": b"\x89PNG\r\n\x1a\n", "jpg": b"\xff\xd8\xff", "jpeg": b"\xff\xd8\xff",
         "pdf": b"%PDF-", "svg": b"<?xml", "tif": b"II*\x00", "webp": b"RIFF",
         "gif": b"GIF89a", "eps": b"%!PS-Adobe"}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    d = tmp_path_factory.mktemp("plots")
    assert main(["simulate", "--points", "60", "--seed", "3", "-o", str(d / "data.csv")]) == 0
    return d / "data.csv"


@pytest.mark.parametrize("name, fmt", [("r.jpg", "jpg"), ("r.JPEG", "jpeg"), ("r.pdf", "pdf"),
                                       ("r.svg", "svg"), ("r.tif", "tif"), ("r.webp", "webp"),
                                       ("r.png", "png"), ("residuals", "png")])
def test_plot_writes_the_format_its_suffix_names(name, fmt, data, tmp_path, capsys):
    out = tmp_path / name
    assert main(["calibrate", str(data), "--method", "lm", "--plot", str(out)]) == 0
    body = out.read_bytes()
    assert body.startswith(MAGIC[fmt]), body[:16]
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]  # no temporary file left


@pytest.mark.parametrize("name", ["r.xyz", "r.pgf", "r.png.bak"])
def test_unknown_suffix_is_refused_before_the_fit(name, data, tmp_path, capsys):
    capsys.readouterr()
    code = main(["calibrate", str(data), "--method", "woa-lm", "--plot", str(tmp_path / name),
                 "-o", str(tmp_path / "c.json")])
    cap = capsys.readouterr()
    assert code == 2
    assert cap.err.startswith(f"starcal: error: --plot {tmp_path / name}: '.")
    assert "not an image format" in cap.err and ".jpg" in cap.err
    assert len(cap.err.splitlines()) == 1 and cap.out == ""  # no table: no fit was run
    assert list(tmp_path.iterdir()) == []


def test_image_format_unit():
    assert image_format("a/b.PNG") == "png" and image_format("noext") == "png"
    assert "jpg" in image_formats() and "pgf" not in image_formats()
    with pytest.raises(InputError, match=r"^--plot x\.doc: '\.doc' is not an image format"):
        image_format("x.doc", "--plot")


def test_distortion_field_follows_the_suffix(tmp_path):
    from starcal.plots.distortion import distortion_field

    params = {"f": 35.0, "u0": 512.0, "v0": 512.0, "q1": -4e-5, "q2": 7e-7, "p1": -4e-5,
              "p2": -3.5e-5, "Dx": 0.0055, "Dy": 0.0055}
    distortion_field(tmp_path / "d.pdf", params, (1024, 1024))
    assert (tmp_path / "d.pdf").read_bytes().startswith(b"%PDF-")
