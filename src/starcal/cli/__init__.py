"""The ``starcal`` command: a thin layer over the library.

Each subcommand lives in its own module with ``add_parser(subparsers)`` and ``run(args)``;
:data:`COMMANDS` lists them.  User mistakes (:class:`~starcal.errors.InputError`) become one
line on stderr and exit code 2; a calibration that did not converge exits with 3.
"""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

from ..errors import ConvergenceError, InputError
from . import apply, calibrate, compare, demo, reproduce, simulate, sky, validate

COMMANDS = [simulate, calibrate, compare, apply, validate, reproduce, sky, demo]

EXIT_INPUT = 2
EXIT_NOT_CONVERGED = 3


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # argparse's own errors: one line, exit 2
        self.exit(EXIT_INPUT, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    from .. import __version__

    parser = _Parser(prog="starcal", description="Calibrate star sensors: turntable lab data, "
                     "simulation, and the paper's methods (WOA-LM and its rivals).")
    parser.add_argument("--version", action="version", version=f"starcal {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for mod in COMMANDS:
        mod.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help, --version, or argparse's own one-line error (exit 2)
        return int(e.code or 0)
    try:
        return int(args.run(args) or 0)
    except InputError as e:
        print(f"starcal: error: {e}", file=sys.stderr)
        return EXIT_INPUT
    except ConvergenceError as e:
        print(f"starcal: error: {e}", file=sys.stderr)
        return EXIT_NOT_CONVERGED
    except KeyboardInterrupt:
        print("starcal: interrupted", file=sys.stderr)
        return 130
