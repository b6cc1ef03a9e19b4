"""Output paths at the edges: symbolic links, devices, FIFOs, ``-``, permission bits, hard links.

Every command that writes goes through :func:`starcal.io.atomic.atomic_path` (and, on the
command line, :func:`starcal.cli._common.check_outputs` first).  What is promised (README,
"Outputs and signals"): a link is written through to its target; ``-`` is standard output for
text outputs and refused (exit 2) for figures and folders; anything but a regular file is
refused with exit 2 and left as it was; an existing file keeps its permission bits; a hard
link is broken (the path gets a new file, its other names keep the old content).
"""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import pytest

from starcal.cli import main
from starcal.errors import InputError
from starcal.io.atomic import atomic_path, output_target, write_text

from ..cli import run_cli as _run

PNG = b"\x89PNG\r\n\x1a\n"


def _refused(argv, capsys, *words):
    code, out, err = _run(argv, capsys)
    assert code == 2, (argv, err)
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in err, (w, err)
    return err


def _listing(folder: Path) -> dict[str, tuple[int, bytes]]:
    """Every entry's file type and, for regular files, content (links not followed)."""
    out = {}
    for p in sorted(folder.rglob("*")):
        st = os.lstat(p)
        body = p.read_bytes() if stat.S_ISREG(st.st_mode) else os.fsencode(
            os.readlink(p)) if stat.S_ISLNK(st.st_mode) else b""
        out[str(p.relative_to(folder))] = (stat.S_IFMT(st.st_mode), body)
    return out


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    d = tmp_path_factory.mktemp("lab")
    assert main(["simulate", "--points", "60", "--seed", "3", "-o", str(d / "data.csv"),
                 "--truth", str(d / "truth.json")]) == 0
    (d / "px.csv").write_text("x_px,y_px\n500,500\n100,900\n")
    return d


@pytest.fixture(scope="module")
def matches(tmp_path_factory):
    from starcal.io.matches_csv import format_matches_csv
    from starcal.sky.simulate import simulate_sky

    p = tmp_path_factory.mktemp("sky") / "matches.csv"
    p.write_text(format_matches_csv(simulate_sky(n_images=3, stars_per_image=20, noise_px=0.1,
                                                 seed=5).matches))
    return p


def _argv(which: str, lab: Path, matches: Path, target) -> list:
    """A fast command line of ``which`` ("command option") with that option set to target."""
    return {
        "simulate -o": ["simulate", "--points", "20", "--seed", "1", "-o", target],
        "simulate --truth": ["simulate", "--points", "20", "--seed", "1", "-o",
                             target.parent / "sim.csv" if isinstance(target, Path)
                             else "sim.csv", "--truth", target],
        "calibrate -o": ["calibrate", lab / "data.csv", "--method", "lm", "-o", target],
        "calibrate --plot": ["calibrate", lab / "data.csv", "--method", "lm", "--plot", target],
        "apply -o": ["apply", lab / "truth.json", "--to-vectors", lab / "px.csv", "-o", target],
        "calibrate-sky -o": ["calibrate-sky", matches, "--resolution", "1024x1024",
                             "--model", "q1", "-o", target],
    }[which]


WRITERS = ["simulate -o", "simulate --truth", "calibrate -o", "calibrate --plot", "apply -o",
           "calibrate-sky -o"]


# -- symbolic links ----------------------------------------------------------------------------
@pytest.mark.parametrize("which", WRITERS)
def test_output_through_a_symlink_replaces_its_target(which, lab, matches, tmp_path, capsys):
    real = tmp_path / "results"
    real.mkdir()
    target = real / ("target.png" if "plot" in which else "target.out")
    target.write_text("old")
    here = tmp_path / "here"
    here.mkdir()
    link = here / ("latest.png" if "plot" in which else "latest.out")
    link.symlink_to(os.path.relpath(target, here))  # a relative link, as people make them
    code, _, err = _run(_argv(which, lab, matches, link), capsys)
    assert code == 0, err
    assert link.is_symlink() and os.readlink(link) == os.path.relpath(target, here)
    body = target.read_bytes()
    assert body != b"old"
    if "plot" in which:
        assert body.startswith(PNG)
    elif "simulate -o" == which:
        assert b"theta1_deg" in body
    elif "apply" not in which:
        assert json.loads(body)["format"] == "starcal.calibration/1"
    # No temporary file left beside the link or beside the target.
    assert not [p for p in here.iterdir() if p.name.startswith(".")]
    assert not [p for p in real.iterdir() if p.name.startswith(".")]


def test_dangling_symlink_creates_its_target(lab, tmp_path, capsys):
    link = tmp_path / "latest.csv"
    link.symlink_to("made.csv")
    code, _, err = _run(["simulate", "--points", "20", "--seed", "1", "-o", link], capsys)
    assert code == 0, err
    assert link.is_symlink() and (tmp_path / "made.csv").read_text().count("\n") > 20


def test_symlink_loop_is_refused(tmp_path, capsys):
    (tmp_path / "a").symlink_to("b")
    (tmp_path / "b").symlink_to("a")
    before = _listing(tmp_path)
    _refused(["simulate", "--points", "20", "-o", tmp_path / "a"], capsys, "-o",
             str(tmp_path / "a"))
    assert _listing(tmp_path) == before
    with pytest.raises(InputError, match="cannot write .*a: Too many levels of symbolic links"):
        write_text(tmp_path / "a", "x")


# -- devices, FIFOs, sockets ---------------------------------------------------------------------
def _device(tmp_path: Path) -> Path:
    if os.geteuid() != 0:
        pytest.skip("os.mknod of a character device needs root; this run is not root")
    dev = tmp_path / "full"
    os.mknod(dev, 0o666 | stat.S_IFCHR, os.makedev(1, 7))  # the numbers of /dev/full
    return dev


@pytest.mark.parametrize("which", WRITERS)
def test_device_file_is_refused_and_left_a_device(which, lab, matches, tmp_path, capsys):
    dev = _device(tmp_path)
    before = _listing(tmp_path)
    _refused(_argv(which, lab, matches, dev), capsys, which.split()[1], str(dev),
             "character device", "not a regular file")
    assert stat.S_ISCHR(os.lstat(dev).st_mode)
    assert _listing(tmp_path) == before


def test_link_to_a_device_is_refused(lab, matches, tmp_path, capsys):
    dev = _device(tmp_path)
    link = tmp_path / "out.csv"
    link.symlink_to(dev)
    before = _listing(tmp_path)
    _refused(["simulate", "--points", "20", "-o", link], capsys, f"a link to {dev}",
             "character device", "-o - > ")
    assert _listing(tmp_path) == before
    with pytest.raises(InputError, match="character device, not a regular file"):
        output_target(link)


@pytest.mark.parametrize("which", WRITERS)
def test_fifo_is_refused_without_blocking(which, lab, matches, tmp_path, capsys):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    before = _listing(tmp_path)
    _refused(_argv(which, lab, matches, fifo), capsys, str(fifo), "FIFO (named pipe)")
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    assert _listing(tmp_path) == before


def test_socket_is_refused(tmp_path, capsys):
    import socket

    path = tmp_path / "s.sock"
    with socket.socket(socket.AF_UNIX) as s:
        s.bind(str(path))
        _refused(["simulate", "--points", "20", "-o", path], capsys, "socket")
        assert stat.S_ISSOCK(os.lstat(path).st_mode)


def test_atomic_path_refuses_non_regular_files_itself(tmp_path):
    # The library refuses too, for callers that never went through check_outputs.
    fifo = tmp_path / "p"
    os.mkfifo(fifo)
    with pytest.raises(InputError, match=r"^cannot write .*p: it is a FIFO \(named pipe\), not "
                                         r"a regular file; only regular files are written$"):
        with atomic_path(fifo):
            raise AssertionError("not reached")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p"]


def test_target_that_turns_into_a_fifo_while_writing_is_not_replaced(tmp_path):
    target = tmp_path / "out.csv"
    with pytest.raises(InputError, match="became a FIFO"):
        with atomic_path(target) as tmp:
            tmp.write_text("new")
            os.mkfifo(target)
    assert stat.S_ISFIFO(os.lstat(target).st_mode)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv"]


# -- "-" is standard output ---------------------------------------------------------------------
def test_simulate_to_stdout(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = _run(["simulate", "--points", "20", "--seed", "1", "-o", "-"], capsys)
    assert code == 0, err
    assert out.startswith("# starcal simulate") and out.count("\n") == 22  # comment, header
    assert err.strip() == "wrote 20 positions to standard output"
    assert list(tmp_path.iterdir()) == []  # no file called "-"
    code, out, err = _run(["simulate", "--points", "20", "--seed", "1", "-o", "s.csv",
                           "--truth", "-"], capsys)
    assert code == 0, err
    assert json.loads(out)["fit"]["method"] == "simulation truth"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.csv"]


def test_calibrate_json_to_stdout_table_to_stderr(lab, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = _run(["calibrate", lab / "data.csv", "--method", "lm", "-o", "-"], capsys)
    assert code == 0, err
    assert json.loads(out)["format"] == "starcal.calibration/1"  # nothing but the JSON
    assert "parameter" in err and "RMS" in err
    assert list(tmp_path.iterdir()) == []


def test_apply_and_sky_to_stdout(lab, matches, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = _run(["apply", lab / "truth.json", "--to-vectors", lab / "px.csv", "-o",
                           "-"], capsys)
    assert code == 0 and out.splitlines()[0] == "v1,v2,v3" and len(out.splitlines()) == 3
    code, out, err = _run(["calibrate-sky", matches, "--resolution", "1024x1024",
                           "--model", "q1", "-o", "-"], capsys)
    assert code == 0, err
    assert json.loads(out)["fit"]["model"] == ["f", "u0", "v0", "q1"]
    assert "leave-one-image-out" in err
    assert list(tmp_path.iterdir()) == []


def test_dot_slash_dash_is_a_file_named_dash(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, _ = _run(["simulate", "--points", "20", "--seed", "1", "-o", "./-"], capsys)
    assert code == 0 and out.startswith("wrote 20 positions to ./-")
    assert (tmp_path / "-").read_text().startswith("# starcal simulate")


@pytest.mark.parametrize("argv, words", [
    (["calibrate", "DATA", "--plot", "-"], ["--plot -", "binary"]),
    (["calibrate", "DATA", "--report", "-"], ["--report -", "only -o can write to standard"]),
    (["calibrate", "DATA", "-o", "-", "--plot", "-"], ["--plot -", "binary"]),
    (["simulate", "-o", "-", "--truth", "-"], ["-o and --truth", "cannot both"]),
    (["compare", "DATA", "--methods", "lm", "--plot", "-"], ["--plot -", "folder"]),
    (["reproduce", "--trials", "1", "--out", "-"], ["--out -", "folder"]),
    (["demo", "--points", "30", "--out", "-"], ["--out -", "folder"]),
])
def test_dash_refused_for_figures_reports_and_folders(argv, words, lab, tmp_path, capsys,
                                                      monkeypatch):
    monkeypatch.chdir(tmp_path)
    argv = [lab / "data.csv" if a == "DATA" else a for a in argv]
    _refused(argv, capsys, *words)
    assert list(tmp_path.iterdir()) == []


# -- permission bits and hard links ---------------------------------------------------------------
@pytest.mark.parametrize("mode", [0o640, 0o600, 0o664, 0o755])
def test_overwrite_keeps_permission_bits(mode, tmp_path, capsys):
    out = tmp_path / "data.csv"
    out.write_text("old")
    os.chmod(out, mode)
    code, _, err = _run(["simulate", "--points", "20", "--seed", "1", "-o", out], capsys)
    assert code == 0, err
    assert stat.S_IMODE(os.stat(out).st_mode) == mode
    assert out.read_text().startswith("# starcal simulate")


def test_new_file_gets_the_umask_mode(tmp_path):
    old = os.umask(0o027)
    try:
        write_text(tmp_path / "n.txt", "x")
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(tmp_path / "n.txt").st_mode) == 0o640


def test_overwrite_through_symlink_keeps_the_targets_bits(tmp_path):
    target = tmp_path / "t.json"
    target.write_text("{}")
    os.chmod(target, 0o604)
    (tmp_path / "l.json").symlink_to("t.json")
    write_text(tmp_path / "l.json", "[]")
    assert stat.S_IMODE(os.stat(target).st_mode) == 0o604 and target.read_text() == "[]"


def test_hard_link_is_broken_and_keeps_the_old_content(tmp_path, capsys):
    # Documented choice: atomic rename, so the named path gets a new file and its other names
    # (a hard-linked backup, say) keep the old content whole.
    out = tmp_path / "data.csv"
    out.write_text("old")
    os.link(out, tmp_path / "backup.csv")
    code, _, err = _run(["simulate", "--points", "20", "--seed", "1", "-o", out], capsys)
    assert code == 0, err
    assert out.read_text().startswith("# starcal simulate")
    assert (tmp_path / "backup.csv").read_text() == "old"
    assert os.stat(out).st_nlink == 1 and os.stat(tmp_path / "backup.csv").st_nlink == 1


@pytest.mark.parametrize("mode", [0o444, 0o400, 0o000], ids=["0444", "0400", "0000"])
def test_read_only_file_is_refused(tmp_path, capsys, mode):
    # No write bit for anyone: refused whoever runs it, root included (root's os.access says
    # "writable"; before, root replaced the file and exited 0).
    out = tmp_path / "data.csv"
    out.write_text("old")
    os.chmod(out, mode)
    _refused(["simulate", "--points", "20", "-o", out], capsys, f"-o {out}", "is read-only")
    with pytest.raises(InputError, match="it is read-only .*refusing to replace it"):
        write_text(out, "new")
    os.chmod(out, 0o600)
    assert out.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["data.csv"]


def test_read_only_calibration_json_is_refused_before_the_fit(tmp_path, capsys):
    # The reviewer's case: chmod 444 ro.json; calibrate data.csv -o ro.json (as root: exit 0).
    data, ro = tmp_path / "data.csv", tmp_path / "ro.json"
    assert main(["simulate", "--seed", "1", "--points", "60", "-o", str(data)]) == 0
    ro.write_text("{}")
    os.chmod(ro, 0o444)
    capsys.readouterr()
    _refused(["calibrate", data, "-o", ro], capsys, f"-o {ro}", "is read-only")
    assert ro.read_text() == "{}" and stat.S_IMODE(os.stat(ro).st_mode) == 0o444


def test_a_file_writable_by_its_group_only_is_still_written(tmp_path, capsys):
    # Some write bit set and os.access saying yes: written, bits kept (the rule is "no write
    # bit for anyone", not "not writable by its owner").
    out = tmp_path / "g.csv"
    out.write_text("old")
    os.chmod(out, 0o464)
    if not os.access(out, os.W_OK):
        pytest.skip("this user may not write a group-writable file it owns")
    code, _, err = _run(["simulate", "--points", "20", "--seed", "1", "-o", out], capsys)
    assert code == 0, err
    assert out.read_text().startswith("# starcal") and stat.S_IMODE(os.stat(out).st_mode) == 0o464


def test_read_only_file_is_refused_whoever_runs_the_test(tmp_path, capsys, monkeypatch):
    # Root may write anything, so the refusal is shown with os.access saying "no" for the file.
    out = tmp_path / "data.csv"
    out.write_text("old")
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, mode, **kw: False if (
        Path(p).name == "data.csv" and mode == os.W_OK) else real(p, mode, **kw))
    _refused(["simulate", "--points", "20", "-o", out], capsys, f"-o {out}", "is read-only")
    with pytest.raises(InputError, match="it is read-only .*refusing to replace it"):
        write_text(out, "new")
    assert out.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["data.csv"]
