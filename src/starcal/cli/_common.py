"""Options, output checks and printing shared by subcommands."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import sys
import time
from collections.abc import Callable, Collection, Iterator, Mapping, Sequence
from pathlib import Path
from typing import TextIO

from typing import TYPE_CHECKING

from ..errors import InputError
from ..io.atomic import atomic_path, file_kind, read_only, write_text
from ._names import (MIN_NOISE_PX, SENSOR_FOCAL_LENGTH_MM, SENSOR_PIXEL_SIZE_MM,
                     SENSOR_RESOLUTION_PX)

if TYPE_CHECKING:
    from ..model.sensor import Sensor

PathLike = str | os.PathLike


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows an option's default only where it has one and the help does not say it already."""

    def _get_help_string(self, action):
        text = action.help or ""
        if action.default in (None, False, argparse.SUPPRESS) or "default" in text:
            return text
        return super()._get_help_string(action)


def add_command(sub, name: str, doc: str) -> argparse.ArgumentParser:
    """The subcommand ``name``, documented by its module's docstring ``doc``.

    The docstring's first line (after "``starcal name``: ") is the one-line help of
    ``starcal --help``; the rest is the command's description.
    """
    first, _, rest = doc.strip().partition("\n")
    summary = first.split(": ", 1)[-1].rstrip(".")
    p = sub.add_parser(name, help=summary, description=" ".join(rest.split()),
                       formatter_class=HelpFormatter)
    # "--site -33.9,18.5" and "--p2 -1e-7" give values, not options (as Python 3.13 reads
    # them; 3.11 takes only plain negative numbers): no starcal option starts "-digit".
    p._negative_number_matcher = re.compile(r"^-\.?\d")
    return p


def _option_type(name: str, convert: Callable[[str], float], noun: str,
                 valid: Callable[[float], bool], what: str) -> Callable[[str], float]:
    # An argparse ``type``: ``convert`` the text, refuse it unless ``valid`` (one message each).
    def parse(text: str):
        try:
            v = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {text!r} is not {noun}") from None
        if not valid(v):  # also refuses nan, which compares False
            raise argparse.ArgumentTypeError(f"{name} must be {what}, got {text!r}")
        return v
    return parse


def finite_float(name: str) -> Callable[[str], float]:
    """An argparse ``type`` for option ``name``: a finite number (its range checked later)."""
    return _option_type(name, float, "a number", math.isfinite, "a finite number")


def positive_float(name: str) -> Callable[[str], float]:
    """An argparse ``type`` for option ``name``: a finite number > 0."""
    return _option_type(name, float, "a number", lambda v: math.isfinite(v) and v > 0,
                        "a positive finite number")


def utc_offset_type(name: str, max_h: float) -> Callable[[str], float]:
    """An argparse ``type`` for a clock's offset from UTC, h: finite, at most ``max_h``
    either way."""
    return _option_type(name, float, "a number of hours",
                        lambda v: math.isfinite(v) and abs(v) <= max_h,
                        f"an offset from UTC in hours, -{max_h:g} to {max_h:g}")


def noise_option(name: str = "--noise") -> Callable[[str], float]:
    """An argparse ``type`` for a stated centroid σ, px: from 1e-9 (no centroid is known
    better; below it the floor and χ² underflow) to 1e6 (larger than any detector)."""
    return _option_type(name, float, "a number", lambda v: MIN_NOISE_PX <= v <= 1e6,
                        "a centroid σ in px from 1e-09 to 1e+06")


def nonneg_float(name: str) -> Callable[[str], float]:
    """An argparse ``type`` for option ``name``: a finite number >= 0 (a noise level)."""
    return _option_type(name, float, "a number", lambda v: math.isfinite(v) and v >= 0,
                        "a finite number >= 0")


def nonneg_int(name: str) -> Callable[[str], int]:
    """An argparse ``type`` for option ``name``: a whole number >= 0 (numpy refuses negative
    seeds)."""
    return _option_type(name, int, "a whole number", lambda v: v >= 0, "a whole number >= 0")


def positive_int(name: str) -> Callable[[str], int]:
    """An argparse ``type`` for option ``name``: a whole number >= 1 (a count)."""
    return _option_type(name, int, "a whole number", lambda v: v >= 1, "at least 1")


def _same(a: Path, b: Path) -> bool:
    # Resolved paths catch ./x vs x and symlinks; samefile also catches hard links.
    if a.resolve() == b.resolve():
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:  # one does not exist (yet): then only the resolved paths can tell
        return False


#: The output path that means standard output (``-o -``); ``./-`` names a file called ``-``.
STDOUT = "-"


def is_stdout(path: PathLike | None) -> bool:
    """Whether an output option names standard output (``-``).

    Parameters
    ----------
    path : path-like or None

    Returns
    -------
    bool
    """
    return path is not None and os.fspath(path) == STDOUT


def _not_stdout(opt: str, allowed: Collection[str], folder: bool = False) -> InputError:
    if folder:
        return InputError(f"{opt} -: standard output cannot take a folder of files; give a "
                          "folder name (./- names a folder called '-')")
    if opt in BINARY_OUTPUTS:
        why = "a figure is binary, not text for standard output; give a file name"
    else:
        only = " or ".join(allowed) if allowed else "no option of this command"
        why = f"only {only} can write to standard output; give a file name"
    return InputError(f"{opt} -: {why} (./- names a file called '-')")


#: Options that write binary files (never to standard output).
BINARY_OUTPUTS = frozenset({"--plot"})


def check_outputs(inputs: Mapping[str, PathLike | None],
                  outputs: Mapping[str, PathLike | None],
                  folders: Mapping[str, PathLike | None] | None = None, *,
                  stdout: Collection[str] = ()) -> None:
    """Refuse, before any work, output paths that would fail or destroy something.

    Run before reading or computing anything, so that a bad path never leaves some outputs
    written and others not, nor overwrites an input.  A path that is a symbolic link is judged
    by its target, which is what :func:`starcal.io.atomic.atomic_path` replaces.

    Parameters
    ----------
    inputs : mapping of str -> path or None
        The files read, by the option or argument that names them (``"DATA.csv"``,
        ``"--truth"``); None entries are skipped.
    outputs : mapping of str -> path or None
        The files to write, by option (``"-o"``, ``"--plot"``); None entries are skipped.
    folders : mapping of str -> path or None, optional
        Folders to write into (created where missing), by option (``"--out"``).
    stdout : collection of str, optional
        The output options that may be ``-`` (standard output): text outputs only.

    Raises
    ------
    InputError
        Naming the option(s): an output that is an input or another output, an output that is
        a folder, a device, FIFO or socket, read-only, or whose folder does not exist or is not
        writable; ``-`` for an option that cannot write to standard output, or for two options;
        a folder option that is ``-``, an existing file or cannot be created.
    """
    ins = [(k, Path(v)) for k, v in inputs.items() if v is not None]
    to_stdout = [k for k, v in outputs.items() if is_stdout(v)]
    for opt in to_stdout:
        if opt not in stdout:
            raise _not_stdout(opt, stdout)
    if len(to_stdout) > 1:
        raise InputError(f"{to_stdout[0]} and {to_stdout[1]} cannot both write to standard "
                         "output; give one of them a file name")
    for opt, v in (folders or {}).items():
        if is_stdout(v):
            raise _not_stdout(opt, stdout, folder=True)
    for opt, v in outputs.items():
        # Path() drops a trailing slash, which names a folder: "-o out.json/" is no file name.
        if v is not None and not is_stdout(v) and str(v).endswith(("/", os.sep)):
            raise InputError(f"{opt} {v}: a trailing slash names a folder; {opt} writes a "
                             "file (give its name without the slash)")
    files = [(k, Path(v)) for k, v in outputs.items() if v is not None and not is_stdout(v)]
    dirs = [(k, Path(v)) for k, v in (folders or {}).items() if v is not None]
    written = files + dirs
    for opt, path in written:
        for label, inp in ins:
            if _same(path, inp):
                raise InputError(f"{opt} {path}: that is the input {label}; refusing to "
                                 "overwrite it (write the output elsewhere)")
    for i, (a, pa) in enumerate(written):
        for b, pb in written[i + 1:]:
            if _same(pa, pb):
                raise InputError(f"{a} and {b} must name different files (both are {pa})")
    for opt, path in files:
        target = Path(os.path.realpath(path))  # a link is written through to its target
        via = f" (a link to {target})" if os.path.islink(path) else ""
        if target.is_dir():
            raise InputError(f"{opt} {path}{via}: is a folder; give a file name")
        try:
            st = os.stat(target)
        except FileNotFoundError:
            st = None
        except OSError as e:
            raise InputError(f"{opt} {path}: {e.strerror or e}") from None
        mode = None if st is None else st.st_mode
        kind = file_kind(mode) if mode is not None else None
        if kind is not None:
            hint = (f"; for standard output give {opt} - (then redirect it: {opt} - > {path})"
                    if opt in stdout else "")
            raise InputError(f"{opt} {path}{via}: is a {kind}, not a regular file; starcal "
                             f"writes only regular files{hint}")
        if st is not None and read_only(target, st):  # mode 0444 even for root
            raise InputError(f"{opt} {path}{via}: is read-only; refusing to replace it")
        folder = target.parent
        if not folder.is_dir():
            raise InputError(f"{opt} {path}: folder {folder} does not exist")
        if not os.access(folder, os.W_OK | os.X_OK):
            raise InputError(f"{opt} {path}: folder {folder} is not writable")
    for opt, path in dirs:
        if path.exists() and not path.is_dir():
            raise InputError(f"{opt} {path}: exists and is not a folder")
        parent = path
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent  # the nearest existing ancestor is where mkdir starts
        if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
            raise InputError(f"{opt} {path}: cannot create files under {parent}")


@contextlib.contextmanager
def data_to_stdout(active: bool) -> Iterator[TextIO]:
    """Yield the stream for data; while ``active``, ``print()`` goes to standard error.

    With ``-o -`` the data (CSV, JSON) take standard output, so the messages that usually go
    there (tables, "wrote ...") move to standard error instead of mixing with the data.

    Parameters
    ----------
    active : bool
        Whether an output is standard output.

    Yields
    ------
    text stream
        Standard output as it was on entry.
    """
    data = sys.stdout
    if not active:
        yield data
        return
    with contextlib.redirect_stdout(sys.stderr):
        yield data


def write_output(path: PathLike, text: str, stream: TextIO | None = None) -> None:
    """Write a text output: to ``stream`` (standard output) for ``-``, else atomically.

    Parameters
    ----------
    path : path-like
        The output option's value.
    text : str
    stream : text stream, optional
        Where ``-`` goes (default ``sys.stdout``; see :func:`data_to_stdout`).

    Raises
    ------
    InputError
        See :func:`starcal.io.atomic.atomic_path`.
    """
    if is_stdout(path):
        write_stream(stream if stream is not None else sys.stdout, text)
    else:
        write_text(path, text)


#: Largest piece written to a stream at once: a pipe takes 64 KiB, and a text stream ignores a
#: short write of a larger piece, so a reader that closes early would cut the data silently.
_CHUNK = 1 << 15


def write_stream(stream: TextIO, text: str) -> None:
    """Write ``text`` to ``stream`` in pieces, flushing each, so that a closed pipe is an error
    (BrokenPipeError) and never a silently truncated output."""
    for i in range(0, len(text), _CHUNK):
        stream.write(text[i:i + _CHUNK])
        stream.flush()
    if not text:
        stream.flush()


def write_all(texts: Mapping[str, str], stream: TextIO,
              writers: Mapping[str, Callable[[Path], None]] | None = None) -> None:
    """Write several outputs ({path: text}) all or none: every file's temporary is written before
    any is renamed into place, so that a failure (disk full, permissions) leaves none of them
    behind; ``-`` goes to ``stream`` last, once the files are in place.  ``writers``
    ({path: write(temporary)}): binary outputs written by a function into their temporary,
    in the same all-or-none.
    """
    with contextlib.ExitStack() as stack:
        for path, write in (writers or {}).items():
            write(stack.enter_context(atomic_path(path)))
        for path, text in texts.items():
            if not is_stdout(path):
                stack.enter_context(atomic_path(path)).write_text(text, encoding="utf-8")
    for path, text in texts.items():
        if is_stdout(path):
            write_stream(stream, text)


def destinations(output: PathLike, truth: PathLike | None) -> str:
    """``"to OUTPUT[ and the truth to TRUTH]"`` for a simulator's closing line."""
    name = lambda p: "standard output" if is_stdout(p) else str(p)  # noqa: E731
    return f"to {name(output)}" + (f" and the truth to {name(truth)}" if truth else "")


def make_folder(opt: str, path: PathLike) -> Path:
    """Create a folder option's folder (after :func:`check_outputs` passed), as an InputError.

    Parameters
    ----------
    opt : str
        The option, for the message.
    path : path-like

    Returns
    -------
    Path
    """
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"{opt} {p}: cannot create the folder ({e.strerror or e})") from None
    return p


def add_sensor_options(p: argparse.ArgumentParser) -> None:
    # The defaults of Sensor(), from the light copy (the parser imports no numpy).
    w, h = SENSOR_RESOLUTION_PX
    p.add_argument("--pixel-size", type=positive_float("--pixel-size"), default=None,
                   metavar="MM", help=f"pixel pitch in mm, square pixels "
                   f"(default {SENSOR_PIXEL_SIZE_MM:g}, the paper's)")
    p.add_argument("--resolution", default=None, metavar="WxH",
                   help=f"detector size in px (default {w}x{h})")
    p.add_argument("--focal-length", type=positive_float("--focal-length"), default=None,
                   metavar="MM", help=f"nominal (design) focal length in mm; starts the fit "
                   f"(default {SENSOR_FOCAL_LENGTH_MM:g})")


def add_sensor_file_option(p: argparse.ArgumentParser) -> None:
    """``--sensor TOML``, beside :func:`add_sensor_options` (and exclusive of them)."""
    p.add_argument("--sensor", metavar="TOML", help="sensor description file (pixel size, "
                   "resolution, nominal values, free parameters, bounds); excludes "
                   "--pixel-size, --resolution, --focal-length.  Example: "
                   "src/starcal/examples/sensor.toml")


def check_sensor_options(args) -> None:
    """Refuse ``--sensor`` together with the options it replaces (before any work)."""
    if args.sensor and any(getattr(args, a) is not None
                           for a in ("pixel_size", "resolution", "focal_length")):
        raise InputError("--sensor describes the sensor: give it without --pixel-size, "
                         "--resolution or --focal-length")


def sensor_and_parameters(args):
    """``(Sensor, Parameters)`` of ``--sensor TOML``, else of the sensor options with the
    nominal parameters."""
    from ..model.parameters import Parameters

    if args.sensor:
        from ..io.sensor_toml import read_sensor_toml

        desc = read_sensor_toml(args.sensor)
        return desc.sensor, desc.parameters
    sensor = sensor_from_args(args)
    return sensor, Parameters.nominal(sensor)


def sensor_from_args(args) -> Sensor:
    from ..model.sensor import Sensor, parse_resolution

    d = Sensor()
    px = args.pixel_size if args.pixel_size is not None else d.pixel_size_mm[0]
    if px > 1.0:
        raise InputError(f"--pixel-size {px:g} mm makes no sense for a star sensor "
                         "(pixels are micrometres: e.g. 0.0055)")
    res = parse_resolution(args.resolution) if args.resolution else d.resolution_px
    f = args.focal_length if args.focal_length is not None else d.focal_length_mm
    return Sensor((px, px), res, f)


def add_force_option(p: argparse.ArgumentParser, verb: str = "use") -> None:
    """``--force``: go on with a calibration marked ``"converged": false``."""
    p.add_argument("--force", action="store_true",
                   help=f"{verb} a calibration marked \"converged\": false (with a warning)")


def parse_temperatures(opt: str, text: str, n: int | None = None) -> list[float]:
    """``--temperatures T1,T2,...``: deg C, each above absolute zero; ``n`` of them where
    given (one per file)."""
    try:
        temps = [float(t) for t in text.split(",")]
    except ValueError:
        temps = []
    if (not temps or (n is not None and len(temps) != n)
            or not all(math.isfinite(t) and t > -273.15 for t in temps)):
        raise InputError(f"{opt} {text!r}: expected " + (f"{n} temperatures in deg C, one per "
                         "file," if n is not None else "temperatures in deg C")
                         + " separated by commas, e.g. -20,0,20,40,60")
    return temps


def check_distinct_files(paths: Sequence[PathLike], what: str = "session") -> None:
    """Refuse a file given twice (under two names, or two copies of the same bytes): one
    session counted twice would halve its variance and predict itself when held out."""
    import hashlib

    seen: dict[bytes, str] = {}
    for p in paths:
        h = hashlib.sha256(Path(p).read_bytes()).digest()
        if h in seen:
            raise InputError(f"{p} and {seen[h]} hold the same bytes: one {what} given twice "
                             "would count twice; give each once")
        seen[h] = str(p)


def add_temperature_option(p) -> None:
    """``--temperature-c``: the temperature a thermal calibration is used at."""
    p.add_argument("--temperature-c", type=finite_float("--temperature-c"), default=None,
                   metavar="C", help="the sensor's temperature, deg C: required for a "
                   "calibration with a thermal model (calibrate --thermal), refused for one "
                   "without")


def load_calibration(path: PathLike, force: bool, temperature_c: float | None = None,
                     option: str = "--temperature-c", mounting_for: str | None = None):
    """The calibration file ``path``, refused where it is marked ``"converged": false`` unless
    ``force`` (then with a warning): :meth:`starcal.calibration.Calibration.check_usable`; a
    thermal calibration at ``temperature_c`` (:meth:`~starcal.calibration.Calibration.at`),
    which it must be given (``option`` names where, in the messages).  ``mounting_for``: the
    command that needs one mounting (validate, plan), which refuses a sessions calibration."""
    from ..calibration import Calibration

    cal = Calibration.load(path)
    if mounting_for is not None and cal.kind == "sessions":
        raise InputError(f"{path}: a calibration of several sessions, each its own mounting "
                         f"(its \"sessions\" block): {mounting_for} needs a one-session lab "
                         "calibration, with its installation angles")
    note = cal.check_usable(force)
    if note:
        warn(note)
    if cal.thermal is not None:
        if temperature_c is None:
            t0 = cal.thermal.get("reference_temperature_c")
            raise InputError(f"{path}: a thermal calibration (reference temperature "
                             f"{t0} deg C): give the sensor's temperature with "
                             f"{option}")
        span = cal.thermal.get("temperature_range_c")
        if (isinstance(span, list) and len(span) == 2
                and not span[0] <= temperature_c <= span[1]):
            warn(f"{option} {temperature_c:g}: beyond the sessions' temperatures "
                 f"({span[0]:g} to {span[1]:g} deg C): the thermal model is extrapolated")
        return cal.at(temperature_c)
    if temperature_c is not None:
        raise InputError(f"{option} {temperature_c:g}: {path} has no thermal model (it "
                         "holds at one temperature); leave the temperature out")
    return cal


def warn(text: str) -> None:
    print(f"starcal: WARNING: {text}", file=sys.stderr)


class ProgressBar:
    """A plain-text progress bar on stderr (redrawn in place on a terminal, else every 10 %).

    Call it with (done, total) after each item; ``noun`` names the items.
    """

    def __init__(self, stream=None, width: int = 30, noun: str = "data sets") -> None:
        self.stream = stream or sys.stderr
        self.width = width
        self.noun = noun
        self.t0 = time.perf_counter()
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._last_decile = -1
        self._open = False  # a redrawn line not yet ended

    def __call__(self, done: int, total: int) -> None:
        frac = done / total if total else 1.0
        el = time.perf_counter() - self.t0
        eta = el / frac - el if frac > 0 else float("nan")
        n = int(round(frac * self.width))
        line = (f"[{'#' * n}{'.' * (self.width - n)}] {done}/{total} {self.noun} "
                f"{el:5.1f} s elapsed, ~{eta:4.0f} s left")
        if self.tty:
            self.stream.write("\r" + line + ("\n" if done >= total else ""))
            self.stream.flush()
            self._open = done < total
        elif int(frac * 10) > self._last_decile or done >= total:
            self._last_decile = int(frac * 10)
            self.stream.write(line + "\n")
            self.stream.flush()

    def close(self) -> None:
        """End a bar left half-drawn (by an interruption), so the next message has its line."""
        if self._open:
            self._open = False
            self.stream.write("\n")
            self.stream.flush()
