"""Running the command line inside a test."""

from __future__ import annotations

from starcal.cli import main


def run_cli(argv, capsys) -> tuple[int, str, str]:
    """``starcal argv`` in this process: (exit code, stdout, stderr) of that call alone.

    Earlier output is dropped first; a user mistake must never show a traceback.
    """
    capsys.readouterr()
    code = main([str(a) for a in argv])
    cap = capsys.readouterr()
    assert "Traceback" not in cap.err, cap.err
    return code, cap.out, cap.err
