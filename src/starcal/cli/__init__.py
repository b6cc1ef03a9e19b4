"""The ``starcal`` command: a thin layer over the library.

Each subcommand lives in its own module with ``add_parser(subparsers)`` and ``run(args)``;
:data:`COMMANDS` lists them.  Exit codes:

- 0: done; 3: a calibration that did not converge;
- 1: starcal could not finish for a reason that is not the input (a worker process killed);
  one line;
- 2: a user mistake (:class:`~starcal.errors.InputError`), one line on stderr; a write to
  standard output that fails (``> /dev/full``: disk full) is one line and 2 as well, like a
  failed ``-o`` file;
- 141 (128 + SIGPIPE): standard output was closed early (``starcal ... | head -1``); no message,
  as a Unix tool killed by SIGPIPE says nothing;
- 130 (SIGINT, Ctrl-C), 143 (SIGTERM) and 129 (SIGHUP: the terminal closed, an ssh session
  lost): one line, ``starcal: interrupted``, ``starcal: terminated`` or ``starcal: hung up``,
  after every worker process has been ended and every temporary file removed.

numpy's floating-point warnings (overflow, invalid value) are silenced here: they name source
lines, not the user's file, and would come before the one clear message; the commands check
their results for NaN and infinity themselves.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import threading
from collections.abc import Iterator
from typing import Sequence

EXIT_INPUT = 2
EXIT_NOT_CONVERGED = 3
EXIT_BROKEN_PIPE = 128 + 13
EXIT_INTERRUPTED = 128 + 2
EXIT_TERMINATED = 128 + 15
EXIT_HUNG_UP = 128 + 1


class Terminated(BaseException):
    """Raised in the main thread by SIGTERM or SIGHUP, so that cleanup runs as for Ctrl-C."""

    def __init__(self, signum: int = signal.SIGTERM) -> None:
        super().__init__(signum)
        self.signum = signum


#: The signals that end a command after its cleanup, with their exit codes and words.
_ENDINGS = {signal.SIGINT: (EXIT_INTERRUPTED, "starcal: interrupted"),
            signal.SIGTERM: (EXIT_TERMINATED, "starcal: terminated"),
            signal.SIGHUP: (EXIT_HUNG_UP, "starcal: hung up")}


class _StreamError(Exception):
    def __init__(self, name: str, error: OSError) -> None:
        super().__init__(name, error)
        self.name, self.error = name, error


class _Guarded:
    """A text stream whose write errors say which standard stream failed."""

    def __init__(self, stream, name: str) -> None:
        self._stream, self._name = stream, name

    def write(self, s: str) -> int:
        try:
            return self._stream.write(s)
        except OSError as e:
            raise _StreamError(self._name, e) from None

    def flush(self) -> None:
        try:
            self._stream.flush()
        except OSError as e:
            raise _StreamError(self._name, e) from None

    def __getattr__(self, name):
        return getattr(self._stream, name)


#: Each command and the module of this package that holds it, in the order ``starcal --help``
#: lists them.
COMMAND_MODULES = {"simulate": "simulate", "calibrate": "calibrate", "compare": "compare",
                   "apply": "apply", "validate": "validate", "diff": "diff",
                   "reproduce": "reproduce", "calibrate-sky": "sky",
                   "simulate-sky": "simulate_sky", "export": "export", "plan": "plan",
                   "budget": "budget", "demo": "demo"}


def _commands():
    # Imported inside main(), after the signal handlers are in place: Ctrl-C during these
    # (slow) imports then ends quietly like Ctrl-C anywhere else.
    import importlib

    return [importlib.import_module(f".{m}", __name__) for m in COMMAND_MODULES.values()]


def __getattr__(name: str):
    if name == "COMMANDS":
        return _commands()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # argparse's own errors: one line, exit 2
        self.exit(EXIT_INPUT, f"{self.prog}: error: {message}\n")


def command_summary(module: str) -> str:
    """The one-line help of a command, read from its module's source without importing it
    (:func:`~starcal.cli._common.add_command` reads the same line of the docstring)."""
    import ast
    from pathlib import Path

    text = (Path(__file__).parent / f"{module}.py").read_text(encoding="utf-8")
    doc = ast.get_docstring(ast.parse(text)) or ""
    first = doc.strip().partition("\n")[0]
    return first.split(": ", 1)[-1].rstrip(".")


def requested_command(argv: Sequence[str]) -> str | None:
    """The command ``argv`` names (its first word that is not an option), or None."""
    return next((a for a in argv if not a.startswith("-")), None)


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The ``starcal`` parser.  With ``argv``, only the command it names is imported (its
    options built); the others are listed by name and summary, so that ``starcal --help`` and
    a mistyped command never import the science stack.  Without, every command is built."""
    import importlib

    from .._version import __version__

    parser = _Parser(prog="starcal", description="Calibrate star sensors: turntable lab data, "
                     "simulation, and the paper's methods (WOA-LM and its rivals).")
    parser.add_argument("--version", action="version", version=f"starcal {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    wanted = None if argv is None else requested_command(argv)
    for name, module in COMMAND_MODULES.items():
        if argv is None or name == wanted:
            importlib.import_module(f".{module}", __name__).add_parser(sub)
        else:
            sub.add_parser(name, help=command_summary(module))
    return parser


#: The signal :func:`_on_signal` raised for, if any (an extension module that was loading
#: turns the KeyboardInterrupt into "ImportError: initialization failed").
_RECEIVED: list[int] = []


def _on_signal(signum, frame):
    # Raise once, in the main thread, so that every finally and context manager runs (worker
    # processes ended, temporary files removed); repeats are ignored while that cleanup runs.
    _RECEIVED.append(signum)
    for s in _ENDINGS:
        signal.signal(s, signal.SIG_IGN)
    raise KeyboardInterrupt if signum == signal.SIGINT else Terminated(signum)


@contextlib.contextmanager
def _signals() -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield  # only the main thread may set handlers; a caller's thread keeps its own
        return
    old = {s: signal.signal(s, _on_signal) for s in _ENDINGS}
    old_hooks = sys.excepthook, sys.unraisablehook
    sys.excepthook = _quiet_after_signal(old_hooks[0])
    sys.unraisablehook = _quiet_unraisable_after_signal(old_hooks[1])
    try:
        yield
    finally:
        sys.excepthook, sys.unraisablehook = old_hooks
        for s, h in old.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)


def _quiet_after_signal(previous):
    """``sys.excepthook`` that says nothing of the exception :func:`_on_signal` raised.

    A compiled module that imports numpy while it initialises reports a failed import with
    ``PyErr_Print`` (numpy's ``import_array``), which prints through this hook: a signal landing
    there printed its KeyboardInterrupt as a traceback before the one line (seen once in CI,
    0.3 s into ``starcal demo``).  The ImportError that follows is handled in :func:`main`.
    """
    def hook(kind, value, tb):
        if _RECEIVED and issubclass(kind, (KeyboardInterrupt, Terminated)):
            return
        previous(kind, value, tb)
    return hook


def _quiet_unraisable_after_signal(previous):
    """``sys.unraisablehook`` likewise: the signal's exception raised in a ``__del__`` or a
    callback would print "Exception ignored in ..." before the one line."""
    def hook(unraisable):
        if _RECEIVED and issubclass(unraisable.exc_type, (KeyboardInterrupt, Terminated)):
            return
        previous(unraisable)
    return hook


def _silence(stream) -> None:
    """Point a standard stream's descriptor at /dev/null (Python's recipe for SIGPIPE).

    The stream may still hold unwritten data, which Python flushes at exit: into /dev/null
    that cannot fail again and print "Exception ignored ... BrokenPipeError".
    """
    try:
        fd = stream.fileno()
    except (AttributeError, OSError, ValueError):
        return  # not a real file (captured in tests): nothing is flushed at exit
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, fd)
    os.close(devnull)


def _say(text: str) -> None:
    # The last word on stderr; if stderr itself is gone there is no one left to tell.
    try:
        print(text, file=sys.stderr, flush=True)
    except (OSError, _StreamError, ValueError, AttributeError):
        pass


def entry() -> None:
    """The ``starcal`` program (console script and ``python -m starcal``): :func:`main`, then exit.

    After a signal the process ends with ``os._exit`` once :func:`main` has cleaned up and
    flushed: CPython remembers a KeyboardInterrupt that interrupted code it ran through
    ``PyRun_*`` (some extension modules do, while they load) and would otherwise re-raise SIGINT
    at exit, turning exit code 130 into death by signal.
    """
    code = main()
    if code in (EXIT_INTERRUPTED, EXIT_TERMINATED, EXIT_HUNG_UP):
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        os._exit(code)
    sys.exit(code)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``starcal`` command line.

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit code (see the module docstring).
    """
    real_out, real_err = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = _Guarded(real_out, "standard output"), _Guarded(real_err,
                                                                              "standard error")
    try:
        with _signals():
            try:
                return _main(argv)
            except KeyboardInterrupt:
                _say("starcal: interrupted")
                return EXIT_INTERRUPTED
            except Terminated as e:
                code, words = _ENDINGS.get(e.signum, _ENDINGS[signal.SIGTERM])
                _say(words)
                return code
            except ImportError:
                if not _RECEIVED:
                    raise
                # The signal arrived while a compiled module initialised (scipy's HiGHS
                # wrapper, measured at 0.9 s into a command): an interrupt, not a fault.
                code, words = _ENDINGS.get(_RECEIVED[-1], _ENDINGS[signal.SIGTERM])
                _say(words)
                return code
            except _StreamError as e:
                broken = isinstance(e.error, BrokenPipeError)
                if e.name == "standard output":
                    _silence(real_out)
                    if not broken:
                        _say(f"starcal: error: cannot write to standard output: "
                             f"{e.error.strerror or e.error}")
                else:
                    _silence(real_err)
                return EXIT_BROKEN_PIPE if broken else EXIT_INPUT
    finally:
        sys.stdout, sys.stderr = real_out, real_err


def _main(argv: Sequence[str] | None) -> int:
    from ..io.atomic import pause_point

    pause_point("imports")
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    if not argv:
        # Bare "starcal": the usage and the command list, not "the following arguments are
        # required".  Exit 2 all the same: no command ran, so a script's "starcal && next"
        # must not go on; the help goes to stderr, as argparse's usage errors do.
        print(parser.format_help(), end="", file=sys.stderr)
        return EXIT_INPUT
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help, --version, or argparse's own one-line error (exit 2)
        sys.stdout.flush()
        return int(e.code or 0)
    import warnings

    import numpy as np

    from ..errors import ConvergenceError, InputError, StarcalError

    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # numpy's "Mean of empty slice" & co.
        try:
            code = int(args.run(args) or 0)
        except InputError as e:
            print(f"starcal: error: {e}", file=sys.stderr)
            code = EXIT_INPUT
        except ConvergenceError as e:
            print(f"starcal: error: {e}", file=sys.stderr)
            code = EXIT_NOT_CONVERGED
        except StarcalError as e:
            print(f"starcal: error: {e}", file=sys.stderr)
            code = 1
    # Now, not at exit: a full disk or a closed pipe behind stdout is then still ours to report.
    sys.stdout.flush()
    return code
