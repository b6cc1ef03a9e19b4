"""``starcal --help`` and a mistyped command start at once: the parser lists the commands
from their modules' sources and imports only the command asked for (issue 20, item 1).
Speed is a benchmark's business; here, what must not be imported."""

from __future__ import annotations

import subprocess
import sys

import pytest

from starcal.cli import COMMAND_MODULES, build_parser, command_summary


def _imports_after(argv) -> set[str]:
    code = ("import sys\nfrom starcal.cli import main\n"
            f"try:\n    main({argv!r})\nexcept SystemExit:\n    pass\n"
            "print(' '.join(sorted(m for m in sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    return set(out.stdout.split())


@pytest.mark.parametrize("argv", [["--help"], [], ["calibrat"], ["--version"]])
def test_the_command_list_imports_no_science(argv):
    mods = _imports_after(argv)
    for heavy in ("numpy", "scipy", "astropy", "numba", "starcal.cli.calibrate"):
        assert heavy not in mods, (argv, heavy)


#: What a parser must not import (issue 20, item 1: every ``COMMAND --help`` under 0.3 s).
SCIENCE = ("numpy", "scipy", "astropy", "numba", "matplotlib")


@pytest.mark.parametrize("command", list(COMMAND_MODULES))
def test_a_command_parser_imports_no_science(command):
    # Build the command's parser and parse --help, then a bad option (argparse's one-line
    # error, exit 2), in a fresh process: the science stack stays out of sys.modules.
    code = ("import contextlib, io, sys\nfrom starcal.cli import build_parser\n"
            "codes = []\n"
            f"for argv in ([{command!r}, '--help'], [{command!r}, '--no-such-option']):\n"
            "    parser = build_parser(argv)\n"
            "    with contextlib.redirect_stdout(io.StringIO()), "
            "contextlib.redirect_stderr(io.StringIO()):\n"
            "        try:\n            parser.parse_args(argv)\n"
            "        except SystemExit as e:\n            codes.append(e.code)\n"
            "print(codes)\n"
            "print(' '.join(sorted(m for m in sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    codes, mods = out.stdout.split("\n", 1)
    assert codes == "[0, 2]", (command, codes)  # help, then the argument error
    mods = set(mods.split())
    assert f"starcal.cli.{COMMAND_MODULES[command]}" in mods
    for heavy in SCIENCE:
        assert heavy not in mods, (command, heavy)


@pytest.mark.parametrize("argv", [["calibrate", "x.csv", "--correction", "splines"],
                                  ["calibrate-sky", "x.csv", "--correction", "spline:2x2"]])
def test_a_bad_option_value_imports_no_science(argv):
    # A value the option's own type refuses (here --correction's) is an argument error too.
    code = ("import contextlib, io, sys\nfrom starcal.cli import main\n"
            "err = io.StringIO()\n"
            "with contextlib.redirect_stderr(err):\n"
            f"    code = main({argv!r})\n"
            "print(code, err.getvalue().count('\\n'))\n"
            "print(' '.join(sorted(m for m in sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    first, mods = out.stdout.split("\n", 1)
    assert first == "2 1", (argv, first)  # exit 2, one line
    for heavy in SCIENCE:
        assert heavy not in set(mods.split()), (argv, heavy)


def test_a_command_imports_itself_only():
    mods = _imports_after(["diff", "--help"])
    assert "starcal.cli.diff" in mods
    assert "starcal.cli.sky" not in mods and "starcal.cli.reproduce" not in mods


def test_the_list_says_what_each_command_says_of_itself():
    # The summaries read from the sources are the ones each command's parser gives.
    full = build_parser()
    sub = next(a for a in full._actions if a.dest == "command")
    helps = {c.dest: c.help for c in sub._choices_actions}
    assert set(helps) == set(COMMAND_MODULES)
    for name, module in COMMAND_MODULES.items():
        assert command_summary(module) == helps[name], name


def test_bare_starcal_prints_the_command_list_and_exits_2():
    # Issue 21.12: bare "starcal" said "the following arguments are required: COMMAND".
    # The list goes to stderr and the exit is 2: no command ran (a script's "starcal && ..."
    # must not go on), as for argparse's other usage errors.
    out = subprocess.run([sys.executable, "-m", "starcal"], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 2 and out.stdout == ""
    assert out.stderr.startswith("usage: starcal")
    assert "required" not in out.stderr
    for name in COMMAND_MODULES:
        assert f"    {name}" in out.stderr, name


def test_ctrl_c_while_the_package_imports_is_one_line():
    # Issue 21.12: before the command's handlers, Ctrl-C was a KeyboardInterrupt traceback.
    # The package, imported as the command (argv[0] "starcal"), installs a one-line handler
    # first thing; imported as a library it leaves SIGINT alone.
    code = ("import sys\nsys.argv[0] = '/usr/bin/starcal'\nimport starcal, os, signal, time\n"
            "os.kill(os.getpid(), signal.SIGINT)\ntime.sleep(10)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 130 and out.stderr == "starcal: interrupted\n", out.stderr
    lib = subprocess.run([sys.executable, "-c", "import signal, starcal\n"
                          "print(signal.getsignal(signal.SIGINT) is signal.default_int_handler)"],
                         capture_output=True, text=True, timeout=60)
    assert lib.stdout.strip() == "True", lib.stderr
