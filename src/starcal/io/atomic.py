"""Write files whole or not at all: to a temporary file beside the target, then rename."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from ..errors import InputError


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path in ``path``'s folder; on success rename it to ``path``.

    On any exception the temporary file is removed and ``path`` is untouched.

    Parameters
    ----------
    path : str or path-like
        The file to write.
    suffix : str, optional
        Suffix of the temporary file (default ``path``'s), for writers that go by it.

    Yields
    ------
    Path
        The temporary file to write.

    Raises
    ------
    InputError
        Naming ``path``: it is a folder, its folder does not exist, or the operating system
        refused to create, write or rename the file (permissions, disk full, name too long).
    """
    target = Path(path)
    folder = target.parent if str(target.parent) else Path(".")
    # os.replace onto a folder raises IsADirectoryError only after all the work: say it now.
    if target.is_dir():
        raise InputError(f"cannot write {target}: it is a folder")
    if not folder.is_dir():
        raise InputError(f"cannot write {target}: folder {folder} does not exist")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=suffix or target.suffix,
                                   dir=folder)
    except OSError as e:
        raise InputError(f"cannot write {target}: {e.strerror or e}") from None
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        # mkstemp makes the file private (0600); give it the mode an ordinary open() would.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_path, 0o666 & ~umask)
        yield tmp_path
        os.replace(tmp_path, target)
    except OSError as e:
        # Any OS refusal while writing or renaming is about this path: one clear message.
        with contextlib.suppress(OSError):
            tmp_path.unlink()
        raise InputError(f"cannot write {target}: {e.strerror or e}") from None
    except BaseException:
        with contextlib.suppress(OSError):
            tmp_path.unlink()
        raise


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically (UTF-8).

    Parameters
    ----------
    path : str or path-like
    text : str

    Raises
    ------
    InputError
        See :func:`atomic_path`.
    """
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
