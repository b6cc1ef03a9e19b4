"""astrometry.net's ``solve-field`` as a plate solver, with a cache of its work files.

Install (Debian or Ubuntu; about 45 packages, 42 MB, no configuration: ``/etc/astrometry.cfg``
already says ``add_path /usr/share/astrometry`` and ``autoindex``)::

    sudo apt-get install --no-install-recommends astrometry.net astrometry-data-tycho2-10-19-littleendian

Each image is written as a float32 FITS (solve-field's own TIFF path cuts 16 bits to 8) and
solved with :func:`solve_field_command`'s options.  solve-field exits 0 whether or not the
field solved: the ``.solved`` file is the test.  Its ``--cpulimit`` is soft (5 CPU s was
measured to stop after 7.6 and 15 s), so a wall-clock timeout kills the whole process group.

Cache: one folder per image and set of options, ``CACHE/<key>``, the key a hash of the file's
bytes and the options, so that a renamed copy hits and an edited image misses.  An entry is
solved in a temporary folder (``CACHE/.<stem>-*``, with an ``owner`` file: host and process id)
and renamed into place when complete, so two runs never read each other's partial files.  A
field that did not solve is cached too (solve-field is deterministic with the same options), a
timeout is not.  The cache heals itself:

- ``solve.json`` records the size and SHA-256 of every file kept; an entry whose files do not
  match (truncated, edited, missing: a full disk, a crash while copying the cache) is solved
  again, as is an older entry without that record whose ``.corr`` or ``.xyls`` cannot be read;
- a temporary folder whose owner process is gone (killed by SIGKILL, a crash, a power cut) is
  removed by the next run that solves into the cache (one without an ``owner`` file after a
  day);
- a cache that cannot be written (read-only, or a read-only file system) is used as it is when
  it holds every entry a run needs; only a miss needs to write, and that is one
  :class:`InputError` naming the folder and the image.

Every position solve-field writes is FITS-style, (1, 1) the centre of the first pixel; the
readers here and :mod:`starcal.io.corr` return starcal's 0-based pixels.
"""

from __future__ import annotations

import dataclasses

import hashlib
import json
import os
import re
import resource
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError
from ..io.images import Image, image_stem, write_solver_fits

#: The packages that provide solve-field, query-starkd and the Tycho-2 index files.
PACKAGES = "astrometry.net astrometry-data-tycho2-10-19-littleendian"
INSTALL_HINT = f"sudo apt-get install --no-install-recommends {PACKAGES}"
#: Where solve-field's configuration lists its index folders (Debian's path first).
CONFIG_FILES = ("/etc/astrometry.cfg", "/usr/local/astrometry/etc/astrometry.cfg")
DEFAULT_INDEX_DIR = "/usr/share/astrometry"
#: solve-field's soft CPU limit per image, s: a 1024 x 768 field solves in 0.3-0.6 CPU s.
CPULIMIT_S = 20.0
#: Wall-clock limit per image, s (the process group is killed after it).
TIMEOUT_S = 60.0
#: Bumped whenever the command or the cached files change meaning.  2: an entry is named by
#: its key alone and holds ``field.*``, so that a renamed copy of an image hits.
CACHE_FORMAT = 2
#: The base name of solve-field's outputs inside a cache entry (whatever the image's name).
FIELD = "field"
#: solve-field outputs kept in the cache (``.new``, plots and the temporary FITS are not).
OUTPUTS = (".axy", ".corr", ".rdls", ".wcs", ".solved", ".match", "-indx.xyls", ".xyls")

#: A temporary folder without an ``owner`` file is left for this long (s) before a later run
#: removes it (another host's run may still be solving into a shared cache).
STALE_TEMP_S = 86400.0

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Solver:
    """The astrometry.net tools and index files found on this machine.

    Attributes
    ----------
    solve_field, query_starkd : str
        Paths of the programs.
    index_files : tuple of str
        Every ``index-*.fits`` in the configured index folders.
    version : str
    """

    solve_field: str
    query_starkd: str
    index_files: tuple[str, ...]
    version: str

    def densest_index(self) -> str:
        """The index with the most stars: the smallest scale number (``index-tycho2-10``,
        362 950 Tycho-2 stars to V_T ≈ 11.6, in the Debian package)."""
        def scale(path: str) -> tuple[int, str]:
            m = re.search(r"index-(?:tycho2-)?(\d+)", Path(path).name)
            return (int(m.group(1)) if m else 10**9, path)
        return min(self.index_files, key=scale)


def index_dirs() -> list[Path]:
    """The index folders solve-field's configuration names (``add_path``), else the default."""
    dirs = []
    for cfg in CONFIG_FILES:
        try:
            text = Path(cfg).read_text(encoding="utf-8", errors="replace")
        except OSError:
            continue
        dirs += [Path(m) for m in re.findall(r"^\s*add_path\s+(\S+)", text, re.M)]
        break
    return dirs or [Path(DEFAULT_INDEX_DIR)]


def find_solver() -> Solver:
    """The installed astrometry.net, or one :class:`InputError` saying how to install it.

    Raises
    ------
    InputError
        solve-field or query-starkd not on PATH, or no index file in the configured folders.
    """
    sf, qs = shutil.which("solve-field"), shutil.which("query-starkd")
    if sf is None or qs is None:
        missing = "solve-field" if sf is None else "query-starkd"
        raise InputError(f"{missing} (astrometry.net) is not installed; --images needs it: "
                         f"{INSTALL_HINT}")
    files = sorted(str(p) for d in index_dirs() if d.is_dir() for p in d.glob("index-*.fits"))
    if not files:
        where = ", ".join(str(d) for d in index_dirs())
        raise InputError(f"astrometry.net has no index files (none in {where}); --images needs "
                         f"them: {INSTALL_HINT}")
    try:
        out = subprocess.run([sf, "--version"], capture_output=True, text=True, timeout=30)
        version = out.stdout.strip() or out.stderr.strip()
    except (OSError, subprocess.SubprocessError):
        version = "unknown"
    return Solver(sf, qs, tuple(files), version)


def scale_hint(fov_deg: float | None) -> tuple[float, float]:
    """Bounds on the image width (deg) for solve-field: ±15 % of ``fov_deg``, else 1-60 deg.

    The wide default solved each of the eight tetra3 images (11.4 deg) in at most 3.8 s wall;
    with a hint the slowest took 1.1 s.
    """
    if fov_deg is None:
        return 1.0, 60.0
    return 0.85 * fov_deg, 1.15 * fov_deg


def crop_origin(resolution: tuple[int, int], crop_px: int) -> tuple[int, int]:
    """The full image's pixel of a central ``crop_px`` square's pixel (0, 0)."""
    w, h = resolution
    if not 16 <= crop_px <= min(w, h):
        raise InputError(f"--solve-crop {crop_px}: expected 16 to {min(w, h)} px (the "
                         f"image is {w}x{h})")
    return (w - crop_px) // 2, (h - crop_px) // 2


def solve_field_command(solver: Solver, image: str, out_dir: str, name: str,
                        scale_deg: tuple[float, float], cpulimit_s: float = CPULIMIT_S) -> list[str]:
    """solve-field's arguments.

    ``--fits-image`` skips its image-type sniffing and ``--no-remove-lines --uniformize 0``
    two Python post-processing steps that star fields do not need (together about 1 s per
    image); ``--tag-all`` carries the index's magnitudes into the ``.rdls``; ``--keep-xylist``
    keeps every detected source (the ``.xyls``, for more stars); ``--temp-dir`` keeps temporary
    files in the entry, so a killed run leaves none in /tmp; no ``.new`` image, no plots.
    """
    return [solver.solve_field, image, "--dir", out_dir, "--out", name, "--overwrite",
            "--no-plots", "--new-fits", "none", "--cpulimit", f"{cpulimit_s:g}",
            "--scale-units", "degwidth", "--scale-low", f"{scale_deg[0]:g}",
            "--scale-high", f"{scale_deg[1]:g}", "--fits-image", "--no-remove-lines",
            "--uniformize", "0", "--crpix-center", "--tag-all",
            "--keep-xylist", os.path.join(out_dir, name + ".xyls"), "--temp-dir", out_dir]


@dataclass(frozen=True)
class Solve:
    """What solve-field made of one image.

    Attributes
    ----------
    name : str
        The image's stem.
    path : str
        The image file.
    solved : bool
    reason : str
        Why it did not solve, in words ("solved" when it did).
    folder : str
        The cache entry holding solve-field's files (``field.corr``, ``field.xyls``, ...).
    wall_s, cpu_s : float
        Of the solve-field run (as recorded when it ran, for a cached entry).
    cached : bool
        Read from the cache, not solved in this run.
    """

    name: str
    path: str
    solved: bool
    reason: str
    folder: str
    wall_s: float
    cpu_s: float
    cached: bool

    def file(self, suffix: str) -> Path:
        """Path of one of solve-field's outputs (``".corr"``, ``".xyls"``, ...)."""
        return Path(self.folder) / (FIELD + suffix)


def file_sha256(path: str | os.PathLike):
    """A running SHA-256 of the file's bytes (``hashlib`` object), read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h


def cache_key(path: str | os.PathLike, command_options: str) -> str:
    """SHA-256 (first 16 hex digits) of the file's bytes and the solver options."""
    h = file_sha256(path)
    h.update(f"\0{CACHE_FORMAT}\0{command_options}".encode())
    return h.hexdigest()[:16]


def solve_image(solver: Solver, image: Image, cache_dir: str | os.PathLike, *,
                scale_deg: tuple[float, float], timeout_s: float = TIMEOUT_S,
                cpulimit_s: float = CPULIMIT_S, crop_px: int | None = None) -> Solve:
    """Solve one image with solve-field, or read its cached result.

    Parameters
    ----------
    solver : Solver
    image : Image
        As read (its ``path`` is hashed for the key, its pixels written for solve-field).
    cache_dir : path-like
        The cache folder (created where missing).
    scale_deg : (float, float)
        Bounds on the image width, deg (:func:`scale_hint`).
    timeout_s, cpulimit_s : float
        Wall-clock limit (the process group is killed) and solve-field's soft CPU limit, s.
    crop_px : int, optional
        Solve only the central ``crop_px`` × ``crop_px`` pixels (a fisheye's centre, which a
        TAN-SIP solution can represent; astrometry.net does not solve a whole 180° frame).
        The ``.corr`` then holds crop pixels: add :func:`crop_origin` to them.

    Returns
    -------
    Solve

    Raises
    ------
    InputError
        The image is not in the cache (or its entry is damaged) and the cache folder cannot be
        written.
    """
    name = image_stem(image.path)
    blank = blank_reason(image)
    if blank:  # nothing solve-field could find: said as it is, not as a wrong --fov-deg
        return Solve(name, image.path, False, blank, "", 0.0, 0.0, False)
    opts = f"{solver.version}|{scale_deg[0]:.6g}|{scale_deg[1]:.6g}|{cpulimit_s:g}"
    if crop_px is not None:
        x0, y0 = crop_origin(image.resolution, crop_px)
        opts += f"|crop {crop_px}"
        image = dataclasses.replace(image, data=image.data[y0:y0 + crop_px, x0:x0 + crop_px],
                                    saturated=image.saturated[y0:y0 + crop_px,
                                                              x0:x0 + crop_px])
    cache = Path(cache_dir)
    entry = cache / cache_key(image.path, opts)  # the bytes and options: a renamed copy hits
    cached = read_entry(entry, name, image.path)
    if cached is not None:
        return cached
    try:
        cache.mkdir(parents=True, exist_ok=True)
        sweep_cache(cache)
        work = Path(tempfile.mkdtemp(prefix=f".{name}-", dir=cache))
        (work / "owner").write_text(f"{socket.gethostname()} {os.getpid()}\n", encoding="utf-8")
    except OSError as e:
        raise InputError(f"--cache {cache}: cannot write there ({e.strerror or e}), and image "
                         f"{image.path} is not in it (not solved with these options before): "
                         "give a writable --cache, or one that holds every image") from None
    try:
        fits_path = write_solver_fits(image, work / f"{FIELD}-input.fits")
        cmd = solve_field_command(solver, str(fits_path), str(work), FIELD, scale_deg, cpulimit_s)
        rc, timed_out, log, wall, cpu = _run(cmd, timeout_s)
        fits_path.unlink(missing_ok=True)
        solved = (work / f"{FIELD}.solved").is_file() and (work / f"{FIELD}.corr").is_file()
        reason = _reason(solved, rc, timed_out, log, wall)
        if timed_out:  # might solve with more time or less load: not cached
            return Solve(name, image.path, False, reason, str(work), wall, cpu, False)
        for f in work.iterdir():  # keep the outputs, not solve-field's leftovers
            if not any(f.name == FIELD + s for s in OUTPUTS):
                _remove(f)
        files = {f.name: [f.stat().st_size, file_sha256(f).hexdigest()]
                 for f in sorted(work.iterdir())}
        (work / "solve.json").write_text(json.dumps(
            {"solved": solved, "reason": reason, "wall_s": wall, "cpu_s": cpu, "command": cmd,
             "image": image.path, "files": files}, indent=1), encoding="utf-8")
        try:
            if entry.exists():
                shutil.rmtree(entry, ignore_errors=True)
            os.replace(work, entry)
        except OSError:  # another run put it there first: use ours for this run
            (work / "owner").write_text(f"{socket.gethostname()} {os.getpid()}\n",
                                        encoding="utf-8")
            entry = work
        return Solve(name, image.path, solved, reason, str(entry), wall, cpu, False)
    finally:
        if work.exists() and work != entry and not (work / "solve.json").is_file():
            shutil.rmtree(work, ignore_errors=True)


def read_entry(entry: str | os.PathLike, name: str, image_path: str) -> Solve | None:
    """A cache entry's :class:`Solve` where the entry is whole, else None (to be solved again).

    Whole: its ``solve.json`` reads, and every file it records has the recorded size and
    SHA-256 (an entry written before that record: a solved one's ``.corr`` and ``.xyls`` can be
    read as FITS tables).
    """
    entry = Path(entry)
    try:
        r = json.loads((entry / "solve.json").read_text(encoding="utf-8"))
        s = Solve(name, image_path, bool(r["solved"]), str(r["reason"]), str(entry),
                  float(r["wall_s"]), float(r["cpu_s"]), True)
        files = r.get("files")
        if files is not None:
            for fname, (size, digest) in dict(files).items():
                f = entry / fname
                if f.stat().st_size != int(size) or file_sha256(f).hexdigest() != digest:
                    return None
            if s.solved and not all(FIELD + x in files for x in (".corr", ".xyls")):
                return None
        elif s.solved and not _tables_read(s.file(".corr"), s.file(".xyls")):
            return None
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None  # missing, unreadable or damaged: solved again
    return s


def _tables_read(*paths: Path) -> bool:
    # Whether each file is a FITS file with a binary table (its data read to the end).
    import warnings

    from astropy.io import fits

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # astropy's VerifyWarning of a truncated file
            for p in paths:
                with fits.open(p, memmap=False) as h:
                    if len(h) < 2 or h[1].data is None:
                        return False
                    np.asarray(h[1].data)
    except Exception:  # any reader error is a damaged file
        return False
    return True


def sweep_cache(cache: str | os.PathLike) -> list[Path]:
    """Remove the temporary folders (``.*``) that no running solve owns: their ``owner``
    process is gone on this host, or (without an ``owner`` file) they are older than
    :data:`STALE_TEMP_S`.  Returns the folders removed; a folder it cannot remove stays."""
    gone = []
    host = socket.gethostname()
    try:
        candidates = [p for p in Path(cache).iterdir() if p.name.startswith(".") and p.is_dir()]
    except OSError:
        return gone
    for p in candidates:
        try:
            owner = (p / "owner").read_text(encoding="utf-8").split()
            stale = len(owner) == 2 and owner[0] == host and not _alive(int(owner[1]))
        except FileNotFoundError:
            try:
                stale = time.time() - p.stat().st_mtime > STALE_TEMP_S
            except OSError:
                continue
        except (OSError, ValueError):
            continue
        if stale:
            shutil.rmtree(p, ignore_errors=True)
            if not p.exists():
                gone.append(p)
    return gone


def _alive(pid: int) -> bool:
    # Whether process ``pid`` runs on this host (a zombie counts as gone).
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # another user's
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        return state != "Z"
    except (OSError, IndexError):
        return True


def blank_reason(image: Image) -> str:
    """Why ``image`` holds nothing to solve, or ``""``: every finite pixel has one value (an
    all-black frame: a lens cap, a closed shutter, an exposure that failed; or one saturated
    white)."""
    d = image.data[np.isfinite(image.data)]
    if d.size and d.min() == d.max():
        return (f"every pixel is {float(d[0]):g}: a blank frame (a lens cap, a closed shutter "
                "or a failed exposure); nothing to solve, leave it out")
    return ""


def _remove(p: Path) -> None:
    if p.is_dir():
        shutil.rmtree(p, ignore_errors=True)
    else:
        p.unlink(missing_ok=True)


def _run(cmd: list[str], timeout_s: float) -> tuple[int | None, bool, str, float, float]:
    # (exit code or None, timed out, output, wall s, CPU s of the children).
    t0 = time.perf_counter()
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            errors="replace", start_new_session=True)
    timed_out = False
    try:
        out, _ = proc.communicate(timeout=timeout_s)
        rc: int | None = proc.returncode
    except subprocess.TimeoutExpired:
        _kill_group(proc)
        out, _ = proc.communicate()
        rc, timed_out = None, True
    except BaseException:  # Ctrl-C: astrometry-engine must not live on
        _kill_group(proc)
        proc.communicate()
        raise
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    return rc, timed_out, out or "", time.perf_counter() - t0, cpu


def _kill_group(proc: subprocess.Popen) -> None:
    # solve-field runs astrometry-engine (and image2xy) as children: kill the whole group.
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def _reason(solved: bool, rc: int | None, timed_out: bool, log: str, wall: float) -> str:
    # One line on why a field did not solve, for the image table.
    if solved:
        return "solved"
    if timed_out:
        return f"solve-field stopped after {wall:.3g} s (timeout)"
    if rc not in (0, None):
        last = [ln.strip() for ln in log.strip().splitlines() if ln.strip()][-1:]
        return f"solve-field failed (exit {rc}): {' '.join(last)[:160]}"
    if re.search(r"found 0 sources|simplexy: found 0", log):
        return "no stars detected"
    return "no astrometric solution (too few stars, or a wrong --fov-deg)"


def read_source_list(path: str | os.PathLike) -> tuple[Array, Array, Array]:
    """x, y (0-based px) and flux of a solve-field source list (``.xyls``, ``.axy``).

    Raises
    ------
    InputError
        Not a readable source list.
    """
    from astropy.io import fits

    try:
        with fits.open(path, memmap=False) as h:
            d = h[1].data
            names = {n.upper(): n for n in d.columns.names}
            x = np.asarray(d[names["X"]], dtype=float) - 1.0
            y = np.asarray(d[names["Y"]], dtype=float) - 1.0
            flux = (np.asarray(d[names["FLUX"]], dtype=float) if "FLUX" in names
                    else np.full(len(x), np.nan))
    except (OSError, KeyError, IndexError, TypeError, ValueError) as e:
        raise InputError(f"{path}: not a solve-field source list ({e})") from None
    return x, y, flux


def query_catalogue(solver: Solver, ra_deg: float, dec_deg: float, radius_deg: float,
                    out_path: str | os.PathLike, timeout_s: float = 30.0
                    ) -> tuple[Array, Array, Array]:
    """Catalogue stars within ``radius_deg`` of (RA, Dec) from the densest index (``query-starkd``),
    its table kept at ``out_path`` (in a temporary folder where that folder cannot be written).

    Returns
    -------
    ra_deg, dec_deg, mag : ndarray, shape (M,)
        J2000 positions, deg, and V_T magnitudes (NaN where the index has none).

    Raises
    ------
    InputError
        query-starkd failed (the message names the index).
    """
    from astropy.io import fits

    index = solver.densest_index()
    out_path = Path(out_path)
    if not os.access(out_path.parent, os.W_OK | os.X_OK):
        # A read-only cache that holds every entry: the table goes to a temporary folder.
        with tempfile.TemporaryDirectory(prefix="starcal-catalogue-") as tmp:
            return query_catalogue(solver, ra_deg, dec_deg, radius_deg,
                                   Path(tmp) / out_path.name, timeout_s)
    # Written beside its final name and renamed: an interrupted query leaves no half table.
    part = out_path.with_name(out_path.name + ".partial")
    cmd = [solver.query_starkd, "-o", str(part), "-r", f"{ra_deg:.8f}", "-d",
           f"{dec_deg:.8f}", "-R", f"{radius_deg:.6f}", "-t", "MAG_VT", index]
    try:
        subprocess.run(cmd, check=True, capture_output=True, timeout=timeout_s)
        os.replace(part, out_path)
        with fits.open(out_path, memmap=False) as h:
            d = h[1].data
            names = {n.upper(): n for n in d.columns.names}
            ra = np.asarray(d[names["RA"]], dtype=float)
            dec = np.asarray(d[names["DEC"]], dtype=float)
            mag = (np.asarray(d[names["MAG_VT"]], dtype=float) if "MAG_VT" in names
                   else np.full(len(ra), np.nan))
    except (OSError, subprocess.SubprocessError, KeyError, IndexError, TypeError) as e:
        part.unlink(missing_ok=True)
        raise InputError(f"{index}: query-starkd could not list its stars ({e})") from None
    return ra, dec, mag


__all__ = ["CPULIMIT_S", "INSTALL_HINT", "PACKAGES", "STALE_TEMP_S", "Solve", "Solver",
           "TIMEOUT_S", "blank_reason", "file_sha256", "find_solver", "query_catalogue", "read_entry",
           "read_source_list", "scale_hint", "solve_field_command", "solve_image",
           "sweep_cache"]
