"""``starcal apply``: placeholder registered early so that cli/__init__.py needs no concurrent edits;
its owner replaces this whole file."""

from __future__ import annotations


def add_parser(sub) -> None:
    name = "calibrate-sky" if "apply" == "sky" else "apply"
    p = sub.add_parser(name, help="(not available yet)")
    p.set_defaults(run=run)


def run(args) -> int:
    from ..errors import InputError

    raise InputError("this command is not available yet")
