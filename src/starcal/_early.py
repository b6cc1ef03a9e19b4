"""The starcal command's first signal handler, before anything else is imported.

Until :func:`starcal.cli.main` installs its handlers (which end worker processes and remove
temporary files) nothing needs cleaning up: Ctrl-C, SIGTERM or SIGHUP ends the process at once
with the command's one line and exit code (130, 143, 129), not with a KeyboardInterrupt
traceback from the middle of an import.  Only ``os`` and ``signal`` are used: both are loaded
by the interpreter already.
"""

from __future__ import annotations

import os
import signal

_WORDS = {signal.SIGINT: b"starcal: interrupted\n", signal.SIGTERM: b"starcal: terminated\n",
          signal.SIGHUP: b"starcal: hung up\n"}


def _end(signum, frame):  # pragma: no cover - runs in a process that ends here
    try:
        os.write(2, _WORDS.get(signum, b"starcal: interrupted\n"))
    finally:
        os._exit(128 + signum)


def install_early_sigint() -> None:
    """End the process with one line on SIGINT (and SIGTERM, SIGHUP where their handlers
    are the default), until the command installs its own."""
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _end)
    for s in (signal.SIGTERM, signal.SIGHUP):
        if signal.getsignal(s) is signal.SIG_DFL:
            signal.signal(s, _end)
