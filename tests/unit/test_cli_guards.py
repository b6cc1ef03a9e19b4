"""Guards of the command line: option types, output paths, BOMs, help, seeds, --ftol.

Every refused input must give exit code 2, one line on stderr naming the option (or file) and
the problem, no traceback, and leave nothing written (not even a temporary file).
"""

from __future__ import annotations

import errno
import json
import os
from pathlib import Path

import pytest

from starcal.cli import main
from starcal.cli._common import check_outputs
from starcal.errors import InputError
from starcal.io.atomic import atomic_path, write_text


def _run(argv) -> int:
    # argparse's own errors leave main() as a return code; --help leaves through SystemExit.
    try:
        return main([str(a) for a in argv])
    except SystemExit as e:
        return int(e.code or 0)


def _listing(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else b"<dir>")
            for p in sorted(folder.rglob("*"))}


def _refused(argv, capsys, *words) -> str:
    """Run ``argv``; assert exit 2 and one stderr line holding every word; return it."""
    capsys.readouterr()
    code = _run(argv)
    err = capsys.readouterr().err
    assert code == 2, (argv, err)
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, (argv, err)
    for w in words:
        assert w in err, (w, err)
    return err


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """A small simulated lab CSV and its truth, in their own folder."""
    d = tmp_path_factory.mktemp("lab")
    assert main(["simulate", "--points", "60", "--seed", "3", "-o", str(d / "data.csv"),
                 "--truth", str(d / "truth.json")]) == 0
    return d / "data.csv", d / "truth.json"


@pytest.fixture(scope="module")
def matches(tmp_path_factory):
    from starcal.io.matches_csv import format_matches_csv
    from starcal.sky.simulate import simulate_sky

    d = tmp_path_factory.mktemp("sky")
    p = d / "matches.csv"
    sim = simulate_sky(n_images=3, stars_per_image=20, noise_px=0.1, seed=5)
    p.write_text(format_matches_csv(sim.matches))
    return p


# -- 1. --seed and other counts ---------------------------------------------------------------
def _seed_commands(lab, matches, tmp_path):
    data, _ = lab
    return {
        "simulate": ["simulate", "-o", tmp_path / "s.csv"],
        "calibrate": ["calibrate", data, "-o", tmp_path / "c.json"],
        "compare": ["compare", data, "--methods", "lm"],
        "reproduce": ["reproduce", "--trials", "1", "--out", tmp_path / "rep"],
        "calibrate-sky": ["calibrate-sky", matches, "-o", tmp_path / "k.json"],
        "demo": ["demo", "--points", "40", "--out", tmp_path / "demo"],
    }


@pytest.mark.parametrize("command", ["simulate", "calibrate", "compare", "reproduce",
                                     "calibrate-sky", "demo"])
@pytest.mark.parametrize("seed, words", [("-1", ["--seed", ">= 0", "'-1'"]),
                                         ("1.5", ["--seed", "not a whole number"])])
def test_bad_seed_is_refused(command, seed, words, lab, matches, tmp_path, capsys):
    argv = _seed_commands(lab, matches, tmp_path)[command] + ["--seed", seed]
    _refused(argv, capsys, *words)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("argv, words", [
    (["simulate", "--points", "0"], ["--points", "at least 1"]),
    (["simulate", "--frames", "0"], ["--frames", "at least 1"]),
    (["simulate", "--noise", "nan"], ["--noise", ">= 0"]),
    (["simulate", "--noise", "-0.1"], ["--noise", ">= 0"]),
    (["demo", "--points", "-3"], ["--points", "at least 1"]),
    (["demo", "--noise", "inf"], ["--noise", ">= 0"]),
    (["reproduce", "--workers", "-2"], ["--workers", "at least 1"]),
])
def test_bad_counts_and_noise_are_refused(argv, words, tmp_path, capsys):
    out = {"simulate": ["-o", tmp_path / "s.csv"], "demo": ["--out", tmp_path / "d"],
           "reproduce": ["--out", tmp_path / "r"]}[argv[0]]
    _refused(argv + out, capsys, *words)
    assert list(tmp_path.iterdir()) == []


# -- 2. an output path that is a folder; OS errors while writing ------------------------------
def test_atomic_write_refuses_a_folder(tmp_path):
    target = tmp_path / "adir"
    target.mkdir()
    with pytest.raises(InputError, match=r"^cannot write .*adir: it is a folder$"):
        write_text(target, "x")
    assert _listing(tmp_path) == {"adir": b"<dir>"}


def test_atomic_write_maps_os_errors_and_cleans_up(tmp_path, monkeypatch):
    target = tmp_path / "out.txt"

    def full(src, dst):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "replace", full)
    with pytest.raises(InputError, match=r"cannot write .*out\.txt: No space left"):
        write_text(target, "x")
    assert list(tmp_path.iterdir()) == []


def test_atomic_path_maps_an_os_error_of_the_writer(tmp_path):
    target = tmp_path / "fig.png"
    with pytest.raises(InputError, match=r"cannot write .*fig\.png: Permission denied"), \
            atomic_path(target):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES))
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("which", ["simulate -o", "simulate --truth", "calibrate -o",
                                   "calibrate --plot", "calibrate --report", "apply -o",
                                   "calibrate-sky -o"])
def test_output_that_is_a_folder(which, lab, matches, tmp_path, capsys):
    data, truth = lab
    adir = tmp_path / "adir"
    adir.mkdir()
    command, opt = which.split()
    argv = {
        "simulate": ["simulate", "-o", tmp_path / "s.csv", "--truth", tmp_path / "t.json"],
        "calibrate": ["calibrate", data, "--method", "lm", "-o", tmp_path / "c.json",
                      "--plot", tmp_path / "p.png", "--report", tmp_path / "r.html"],
        "apply": ["apply", truth, "--to-pixels", tmp_path / "v.csv", "-o", tmp_path / "o.csv"],
        "calibrate-sky": ["calibrate-sky", matches, "-o", tmp_path / "k.json"],
    }[command]
    argv[argv.index(opt) + 1] = adir
    if command == "apply":
        (tmp_path / "v.csv").write_text("v1,v2,v3\n0,0,1\n")
    before = _listing(tmp_path)
    _refused(argv, capsys, opt, str(adir), "is a folder")
    assert _listing(tmp_path) == before


# -- 4. outputs that overwrite inputs or each other -------------------------------------------
def test_calibrate_refuses_to_overwrite_its_data(lab, tmp_path, capsys):
    data = tmp_path / "data.csv"
    data.write_bytes(lab[0].read_bytes())
    before = _listing(tmp_path)
    _refused(["calibrate", data, "-o", data], capsys, "-o", "input DATA.csv")
    # Another spelling of the same file, and the --truth input, are caught too.
    _refused(["calibrate", data, "--plot", tmp_path / "." / "data.csv"], capsys, "--plot",
             "input DATA.csv")
    truth = tmp_path / "truth.json"
    truth.write_bytes(lab[1].read_bytes())
    before["truth.json"] = truth.read_bytes()
    _refused(["calibrate", data, "--truth", truth, "--report", truth], capsys, "--report",
             "input --truth")
    assert _listing(tmp_path) == before


def test_symlinked_input_is_caught(lab, tmp_path, capsys):
    data = tmp_path / "data.csv"
    data.write_bytes(lab[0].read_bytes())
    (tmp_path / "link.csv").symlink_to(data)
    _refused(["calibrate", tmp_path / "link.csv", "-o", data], capsys, "input DATA.csv")
    assert data.read_bytes() == lab[0].read_bytes()


def test_simulate_outputs_must_differ(tmp_path, capsys):
    d = tmp_path / "d.csv"
    _refused(["simulate", "-o", d, "--truth", d], capsys, "-o and --truth",
             "different files")
    assert list(tmp_path.iterdir()) == []


def test_simulate_bad_truth_leaves_no_csv(tmp_path, capsys):
    _refused(["simulate", "-o", tmp_path / "d2.csv", "--truth", tmp_path / "nodir" / "t.json"],
             capsys, "--truth", "does not exist")
    assert list(tmp_path.iterdir()) == []


def test_apply_refuses_to_overwrite_its_inputs(lab, tmp_path, capsys):
    _, truth = lab
    px = tmp_path / "px.csv"
    px.write_text("x_px,y_px\n500,500\n")
    cal = tmp_path / "cal.json"
    cal.write_bytes(truth.read_bytes())
    before = _listing(tmp_path)
    _refused(["apply", cal, "--to-vectors", px, "-o", px], capsys, "-o", "--to-vectors")
    _refused(["apply", cal, "--to-vectors", px, "-o", cal], capsys, "-o", "CALIB.json")
    assert _listing(tmp_path) == before


def test_sky_refuses_to_overwrite_its_matches(matches, tmp_path, capsys):
    m = tmp_path / "m.csv"
    m.write_bytes(matches.read_bytes())
    _refused(["calibrate-sky", m, "-o", m], capsys, "-o", "MATCHES")
    assert m.read_bytes() == matches.read_bytes()


@pytest.mark.parametrize("command, opt", [("compare", "--plot"), ("reproduce", "--out"),
                                          ("demo", "--out")])
def test_folder_options(command, opt, lab, tmp_path, capsys):
    data = tmp_path / "data.csv"
    data.write_bytes(lab[0].read_bytes())
    base = {"compare": ["compare", data, "--methods", "lm"],
            "reproduce": ["reproduce", "--trials", "1"], "demo": ["demo", "--points", "40"]}
    taken = tmp_path / "taken"
    taken.write_text("x")
    before = _listing(tmp_path)
    _refused(base[command] + [opt, taken], capsys, opt, "is not a folder")
    _refused(base[command] + [opt, taken / "sub"], capsys, opt, "cannot create files under")
    if command == "compare":
        _refused(base[command] + [opt, data], capsys, opt, "input DATA.csv")
    assert _listing(tmp_path) == before


def test_compare_creates_no_plot_folder_on_bad_input(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("theta1_deg,theta2_deg,x_px\n1,2,3\n")
    _refused(["compare", bad, "--plot", tmp_path / "plots"], capsys, str(bad), "y_px")
    assert not (tmp_path / "plots").exists()


def test_check_outputs_unit(tmp_path, monkeypatch):
    (tmp_path / "a.csv").write_text("x")
    check_outputs({"DATA.csv": tmp_path / "a.csv", "--truth": None},
                  {"-o": tmp_path / "b.json", "--plot": None},
                  folders={"--out": tmp_path / "new" / "deeper"})
    with pytest.raises(InputError, match=r"^-o .*: folder .*nodir does not exist$"):
        check_outputs({}, {"-o": tmp_path / "nodir" / "b.json"})
    with pytest.raises(InputError, match=r"^-o and --out must name different files"):
        check_outputs({}, {"-o": tmp_path / "x"}, folders={"--out": tmp_path / "x"})
    monkeypatch.chdir(tmp_path)  # a relative and an absolute spelling of one file
    (tmp_path / "b.json").write_text("{}")
    with pytest.raises(InputError, match=r"^-o .*b\.json: that is the input DATA\.csv"):
        check_outputs({"DATA.csv": "b.json"}, {"-o": tmp_path / "b.json"})
    # A hard link is the same file under another name.
    os.link(tmp_path / "b.json", tmp_path / "c.json")
    with pytest.raises(InputError, match=r"that is the input DATA\.csv"):
        check_outputs({"DATA.csv": "b.json"}, {"-o": "c.json"})


# -- 5. a UTF-8 byte-order mark ----------------------------------------------------------------
BOM = b"\xef\xbb\xbf"


def test_lab_csv_with_bom_calibrates(lab, tmp_path, capsys):
    data = tmp_path / "excel.csv"
    data.write_bytes(BOM + lab[0].read_bytes())
    out = tmp_path / "c.json"
    assert _run(["calibrate", data, "--method", "lm", "-o", out]) == 0, capsys.readouterr().err
    assert json.loads(out.read_text())["fit"]["n_points"] == 60


def test_bom_in_apply_sky_and_calibration_json(lab, matches, tmp_path, capsys):
    from starcal.calibration import Calibration
    from starcal.io.matches_csv import read_matches_csv

    cal = tmp_path / "cal.json"
    cal.write_bytes(BOM + lab[1].read_bytes())
    assert Calibration.load(cal).parameters == Calibration.load(lab[1]).parameters
    px = tmp_path / "px.csv"
    px.write_bytes(BOM + b"x_px,y_px\n500,500\n")
    assert _run(["apply", cal, "--to-vectors", px]) == 0
    assert capsys.readouterr().out.startswith("v1,v2,v3\n")
    m = tmp_path / "m.csv"
    m.write_bytes(BOM + matches.read_bytes())
    assert read_matches_csv(m).n_images == 3


# -- 6. help ----------------------------------------------------------------------------------
@pytest.mark.parametrize("command", ["apply", "calibrate-sky", "reproduce"])
def test_help_shows_no_none_defaults(command, capsys):
    assert _run([command, "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "(default: None)" not in text
    assert text.count("(default: stdout)") <= 1
    if command == "calibrate-sky":
        assert "(default: lm)" in text  # real defaults are still shown


# -- 7. simulate without --seed ---------------------------------------------------------------
def test_simulate_without_seed_records_the_seed_it_drew(tmp_path, capsys):
    a, t = tmp_path / "a.csv", tmp_path / "a.json"
    assert _run(["simulate", "--points", "30", "--frames", "2", "-o", a, "--truth", t]) == 0
    first = a.read_text().splitlines()[0]
    assert "--seed None" not in first
    seed = int(first.split("--seed ")[1].split()[0])
    fit = json.loads(t.read_text())["fit"]
    assert fit["seed"] == seed
    assert fit["rms_px"] == 0.0 and fit["converged"] is True and fit["noise_px"] == 0.04
    # The comment regenerates the file.
    b = tmp_path / "b.csv"
    assert _run(["simulate", "--points", "30", "--frames", "2", "--seed", seed, "-o", b]) == 0
    assert b.read_text() == a.read_text()


def test_simulate_truth_loads_as_a_calibration(lab):
    from starcal.calibration import Calibration

    cal = Calibration.load(lab[1])
    assert cal.fit["seed"] == 3 and cal.fit["converged"] is True and cal.fit["rms_px"] == 0.0


# -- 8. --ftol --------------------------------------------------------------------------------
@pytest.mark.parametrize("ftol", ["nan", "-1", "0", "abc"])
def test_bad_ftol_is_refused(ftol, lab, tmp_path, capsys):
    _refused(["calibrate", lab[0], "--ftol", ftol, "-o", tmp_path / "c.json"], capsys, "--ftol")
    assert list(tmp_path.iterdir()) == []


def test_loose_ftol_warns_once(lab, tmp_path, capsys):
    assert _run(["calibrate", lab[0], "--method", "lm", "--ftol", "0.01"]) in (0, 3)
    err = [l for l in capsys.readouterr().err.splitlines() if "--ftol" in l]
    assert len(err) == 1 and "stop short of the least-squares optimum" in err[0]
    assert _run(["calibrate", lab[0], "--method", "lm", "--ftol", "1e-10"]) == 0
    assert "--ftol" not in capsys.readouterr().err


def test_loose_ftol_with_bad_input_gives_only_the_error(tmp_path, capsys):
    _refused(["calibrate", tmp_path / "none.csv", "--ftol", "0.01"], capsys, "no such file")
