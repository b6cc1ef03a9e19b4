"""The solve-field wrapper without astrometry.net: fake programs on PATH check the cache, the
timeout (the whole process group killed) and the messages when the solver is missing."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest

from starcal.errors import InputError
from starcal.io.images import Image
from starcal.imaging import platesolve as PS

FAKE_SOLVE = """#!/bin/sh
# A stand-in for solve-field: counts its runs, then behaves as $FAKE_MODE says.
echo run >> "$FAKE_COUNT"
[ "$1" = "--version" ] && { echo 0.93; exit 0; }
while [ $# -gt 0 ]; do
  case "$1" in --dir) D="$2"; shift;; --out) N="$2"; shift;; esac; shift
done
case "$FAKE_MODE" in
  solve) for x in solved corr xyls wcs; do echo "$x of $N" > "$D/$N.$x"; done
         touch "$D/junk.tmp";;
  nosolve) echo "Did not solve (or no WCS file was written).";;
  hang) sleep 60 & echo $! > "$FAKE_PID"; wait;;
esac
exit 0
"""


@pytest.fixture
def fake_solver(tmp_path, monkeypatch):
    """solve-field and query-starkd stand-ins on PATH, an index folder with one file."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for name in ("solve-field", "query-starkd"):
        p = bin_dir / name
        p.write_text(FAKE_SOLVE)
        p.chmod(0o755)
    idx = tmp_path / "index"
    idx.mkdir()
    (idx / "index-tycho2-10.littleendian.fits").write_bytes(b"")
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
    monkeypatch.setattr(PS, "index_dirs", lambda: [idx])
    monkeypatch.setenv("FAKE_COUNT", str(tmp_path / "count"))
    monkeypatch.setenv("FAKE_PID", str(tmp_path / "pid"))
    return tmp_path


def _image(path: Path) -> Image:
    data = np.arange(32 * 32, dtype=float).reshape(32, 32)
    path.write_bytes(b"pixels of " + path.name.encode())  # the cache key hashes the file
    return Image(data, np.zeros(data.shape, bool), 65535.0, 16, 1, str(path))


def _runs(tmp_path) -> int:
    f = tmp_path / "count"
    return len(f.read_text().splitlines()) if f.exists() else 0


def test_second_solve_is_read_from_the_cache(fake_solver, monkeypatch):
    monkeypatch.setenv("FAKE_MODE", "solve")
    solver = PS.find_solver()
    im = _image(fake_solver / "a.tiff")
    n0 = _runs(fake_solver)
    s1 = PS.solve_image(solver, im, fake_solver / "cache", scale_deg=(10, 13))
    assert s1.solved and not s1.cached and _runs(fake_solver) == n0 + 1
    assert not (Path(s1.folder) / "junk.tmp").exists()  # only solve-field's outputs kept
    s2 = PS.solve_image(solver, im, fake_solver / "cache", scale_deg=(10, 13))
    assert s2.solved and s2.cached and s2.folder == s1.folder and _runs(fake_solver) == n0 + 1
    # Other options are another entry; so is an edited image.
    s3 = PS.solve_image(solver, im, fake_solver / "cache", scale_deg=(5, 30))
    assert not s3.cached and s3.folder != s1.folder
    # No temporary folders left behind.
    assert not [p for p in (fake_solver / "cache").iterdir() if p.name.startswith(".")]


def test_unsolved_field_is_reported_and_cached(fake_solver, monkeypatch):
    monkeypatch.setenv("FAKE_MODE", "nosolve")
    solver = PS.find_solver()
    im = _image(fake_solver / "b.tiff")
    s = PS.solve_image(solver, im, fake_solver / "cache", scale_deg=(10, 13))
    assert not s.solved and "no astrometric solution" in s.reason
    assert PS.solve_image(solver, im, fake_solver / "cache", scale_deg=(10, 13)).cached


def test_timeout_kills_the_process_group(fake_solver, monkeypatch):
    monkeypatch.setenv("FAKE_MODE", "hang")
    solver = PS.find_solver()
    im = _image(fake_solver / "c.tiff")
    t0 = time.perf_counter()
    s = PS.solve_image(solver, im, fake_solver / "cache", scale_deg=(10, 13), timeout_s=1.0)
    took = time.perf_counter() - t0
    assert not s.solved and "timeout" in s.reason
    assert took < 15  # 1 s limit; generous for a loaded 2-core machine
    pid = int((fake_solver / "pid").read_text())
    # The grandchild (sleep 60) died with the group: gone, or a zombie awaiting its reaper.
    deadline = time.time() + 5
    while time.time() < deadline:
        try:
            state = Path(f"/proc/{pid}/status").read_text()
        except FileNotFoundError:
            break
        if "State:\tZ" in state:
            break
        time.sleep(0.1)
    else:
        pytest.fail(f"solve-field's child {pid} still runs after the timeout")
    # A timeout is not cached: the next run tries again.
    monkeypatch.setenv("FAKE_MODE", "solve")
    assert PS.solve_image(solver, im, fake_solver / "cache", scale_deg=(10, 13)).solved


def test_missing_solver_and_missing_index(tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path))  # nothing on PATH
    with pytest.raises(InputError, match="apt-get install --no-install-recommends "
                       "astrometry.net astrometry-data-tycho2-10-19-littleendian"):
        PS.find_solver()


def test_missing_index_files(fake_solver, tmp_path, monkeypatch):
    empty = tmp_path / "empty"
    empty.mkdir()
    monkeypatch.setattr(PS, "index_dirs", lambda: [empty])
    with pytest.raises(InputError, match="no index files.*apt-get install"):
        PS.find_solver()


def test_scale_hint_and_densest_index():
    assert PS.scale_hint(None) == (1.0, 60.0)
    lo, hi = PS.scale_hint(11.4)
    assert lo < 11.4 < hi and abs(lo / 11.4 - 0.85) < 1e-12
    s = PS.Solver("sf", "qs", ("/x/index-tycho2-12.fits", "/x/index-tycho2-10.fits"), "0.93")
    assert s.densest_index() == "/x/index-tycho2-10.fits"


def test_a_damaged_entry_is_solved_again(fake_solver, monkeypatch):
    """Issue 21, item 6: a truncated ``field.corr`` in the cache failed every later run (exit 2,
    "not an astrometry.net correspondence file"); the entry records its files' sizes and
    SHA-256, and one that does not match is solved again."""
    import json

    monkeypatch.setenv("FAKE_MODE", "solve")
    solver = PS.find_solver()
    im = _image(fake_solver / "d.tiff")
    s1 = PS.solve_image(solver, im, fake_solver / "cache", scale_deg=(10, 13))
    record = json.loads((Path(s1.folder) / "solve.json").read_text())
    assert set(record["files"]) == {"field.solved", "field.corr", "field.xyls", "field.wcs"}
    n = _runs(fake_solver)
    corr = s1.file(".corr")
    corr.write_bytes(corr.read_bytes()[:3])  # truncated
    s2 = PS.solve_image(solver, im, fake_solver / "cache", scale_deg=(10, 13))
    assert s2.solved and not s2.cached and _runs(fake_solver) == n + 1
    assert s2.folder == s1.folder and corr.read_text() == "corr of field\n"
    assert PS.solve_image(solver, im, fake_solver / "cache", scale_deg=(10, 13)).cached
    # An entry written before the record (no "files"): its tables must read as FITS.
    del record["files"]
    (Path(s1.folder) / "solve.json").write_text(json.dumps(record))
    s3 = PS.solve_image(solver, im, fake_solver / "cache", scale_deg=(10, 13))
    assert not s3.cached and _runs(fake_solver) == n + 2


def test_a_read_only_cache_that_holds_every_entry_is_used(fake_solver, monkeypatch):
    """Issue 21, item 6: only a miss needs to write; it is one error naming the image."""
    monkeypatch.setenv("FAKE_MODE", "solve")
    solver = PS.find_solver()
    im = _image(fake_solver / "e.tiff")
    PS.solve_image(solver, im, fake_solver / "cache", scale_deg=(10, 13))

    def read_only(*a, **k):
        raise OSError(30, "Read-only file system")

    monkeypatch.setattr(PS.tempfile, "mkdtemp", read_only)
    monkeypatch.setattr(PS, "sweep_cache", read_only)
    assert PS.solve_image(solver, im, fake_solver / "cache", scale_deg=(10, 13)).cached
    other = _image(fake_solver / "f.tiff")
    with pytest.raises(InputError, match=r"--cache .*cache: cannot write there \(Read-only file "
                       r"system\), and image .*f.tiff is not in it"):
        PS.solve_image(solver, other, fake_solver / "cache", scale_deg=(10, 13))


def test_temporary_folders_of_dead_runs_are_swept(fake_solver, monkeypatch):
    """Issue 21, item 6: a run killed while solving (SIGKILL: no handler runs) left its
    temporary folder in the cache for good; the next run that solves removes it."""
    import socket
    import subprocess

    monkeypatch.setenv("FAKE_MODE", "solve")
    cache = fake_solver / "cache"
    p = subprocess.Popen(["true"])  # a process that has exited: its pid is no one's
    p.wait()
    host = socket.gethostname()
    for name, owner in ((".a-dead", f"{host} {p.pid}"), (".b-alive", f"{host} {os.getpid()}"),
                        (".c-elsewhere", f"another-host {p.pid}"), (".d-old", None),
                        (".e-new", None)):
        (cache / name).mkdir(parents=True)
        (cache / name / "field.axy").write_text("half")
        if owner is not None:
            (cache / name / "owner").write_text(owner)
    old = time.time() - PS.STALE_TEMP_S - 60
    os.utime(cache / ".d-old", (old, old))
    PS.solve_image(PS.find_solver(), _image(fake_solver / "g.tiff"), cache, scale_deg=(10, 13))
    left = sorted(q.name for q in cache.iterdir() if q.name.startswith("."))
    assert left == [".b-alive", ".c-elsewhere", ".e-new"]


def test_a_blank_frame_is_named_not_solved(fake_solver, monkeypatch):
    """Issue 21, item 8: an all-black image got "no astrometric solution (too few stars, or a
    wrong --fov-deg)", which sends one to the wrong option."""
    monkeypatch.setenv("FAKE_MODE", "nosolve")
    im = _image(fake_solver / "black.fits")
    im = Image(np.zeros((32, 32)), np.zeros((32, 32), bool), 65535.0, 16, 1, im.path)
    solver = PS.find_solver()
    n = _runs(fake_solver)
    s = PS.solve_image(solver, im, fake_solver / "cache", scale_deg=(10, 13))
    assert not s.solved and _runs(fake_solver) == n
    assert s.reason.startswith("every pixel is 0: a blank frame") and "fov" not in s.reason
