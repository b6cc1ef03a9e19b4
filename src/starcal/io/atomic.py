"""Write files whole or not at all: to a temporary file beside the target, then rename.

What happens to the path that is written (as a careful Unix tool does it):

- A symbolic link is written through: the temporary file goes beside the link's final target
  and is renamed over that target, so the link stays a link and points at the new content.
- Only regular files are replaced.  A folder, a device (``/dev/full``), a FIFO or a socket, or
  a link to one, is refused: renaming over it would turn it into an ordinary file.
- An existing file keeps its permission bits (and its owner and group, where the operating
  system lets this process set them).  A file this process may not write is refused, as the
  shell's ``>`` refuses it, even though its folder would allow the rename; so is a file with
  no write permission bit for anyone (mode ``0444``), even for root, whom ``os.access`` lets
  write anything: a file made read-only on purpose is not replaced (:func:`read_only`).
- Hard links are broken: the rename gives the path a new file, and the file's other names keep
  the old content (as ``sed -i``, ``rsync`` and most editors do).  Writing in place would keep
  the link but not the promise that an interrupted or failed write leaves the old file whole,
  under every one of its names (a hard-linked backup snapshot included).
"""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from ..errors import InputError

#: Environment variable of the test hook :func:`pause_point` (unset outside tests).
PAUSE_ENV = "STARCAL_TEST_PAUSE"


def file_kind(mode: int) -> str | None:
    """What a file is, from its ``st_mode``: None for a regular file, else a short name.

    Parameters
    ----------
    mode : int
        ``os.stat(...).st_mode``.

    Returns
    -------
    str or None
        ``"folder"``, ``"character device"``, ``"block device"``, ``"FIFO (named pipe)"``,
        ``"socket"``, ``"special file"``, or None for a regular file.
    """
    if stat.S_ISREG(mode):
        return None
    for test, name in ((stat.S_ISDIR, "folder"), (stat.S_ISCHR, "character device"),
                       (stat.S_ISBLK, "block device"), (stat.S_ISFIFO, "FIFO (named pipe)"),
                       (stat.S_ISSOCK, "socket")):
        if test(mode):
            return name
    return "special file"


def read_only(path: str | os.PathLike, st: os.stat_result) -> bool:
    """Whether an existing file ``path`` (its ``os.stat`` ``st``) is not to be replaced.

    True where no one has a write permission bit (``st_mode & 0o222 == 0``: made read-only on
    purpose; root's ``os.access`` would say "writable") or where ``os.access`` says this process
    may not write it.
    """
    return not st.st_mode & 0o222 or not os.access(path, os.W_OK)


def _stat(path: Path, shown: Path) -> os.stat_result | None:
    try:
        return os.stat(path)  # follows links; a FIFO is not opened, so this never blocks
    except FileNotFoundError:
        return None
    except OSError as e:  # a loop of links, a folder we may not search
        raise InputError(f"cannot write {shown}: {e.strerror or e}") from None


def output_target(path: str | os.PathLike) -> Path:
    """The regular file that writing ``path`` replaces: ``path``, or the target of its links.

    Parameters
    ----------
    path : str or path-like

    Returns
    -------
    Path
        Absolute, with every symbolic link resolved; it may not exist yet.

    Raises
    ------
    InputError
        Naming ``path``: it is (or links to) a folder or a file that is not regular (device,
        FIFO, socket), it may not be written, or its folder does not exist.
    """
    shown = Path(path)
    target = Path(os.path.realpath(shown))
    via = f" (a link to {target})" if os.path.islink(shown) else ""
    st = _stat(target, shown)
    if st is not None:
        kind = file_kind(st.st_mode)
        if kind == "folder":
            raise InputError(f"cannot write {shown}{via}: it is a folder")
        if kind is not None:
            raise InputError(f"cannot write {shown}{via}: it is a {kind}, not a regular file; "
                             "only regular files are written")
        if read_only(target, st):
            raise InputError(f"cannot write {shown}{via}: it is read-only (no write "
                             "permission); refusing to replace it")
    folder = target.parent
    if not folder.is_dir():
        raise InputError(f"cannot write {shown}: folder {folder} does not exist")
    return target


def _keep_attributes(tmp: Path, old: os.stat_result | None) -> None:
    if old is None:
        # mkstemp makes the file private (0600); give it the mode an ordinary open() would.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        return
    # Owner and group first: chown clears set-id bits, and only root may give a file away.
    with contextlib.suppress(OSError):
        os.chown(tmp, old.st_uid, old.st_gid)
    os.chmod(tmp, stat.S_IMODE(old.st_mode))


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``'s target; on success rename it over the target.

    On any exception the temporary file is removed and ``path`` is untouched.  See the module
    docstring for links, non-regular files, permission bits and hard links.

    Parameters
    ----------
    path : str or path-like
        The file to write.
    suffix : str, optional
        Suffix of the temporary file (default the target's), for writers that go by it.

    Yields
    ------
    Path
        The temporary file to write.

    Raises
    ------
    InputError
        Naming ``path``: see :func:`output_target`; or the operating system refused to create,
        write or rename the file (permissions, disk full, name too long).
    """
    shown = Path(path)
    target = output_target(shown)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.",
                                   suffix=target.suffix if suffix is None else suffix,
                                   dir=target.parent)
    except OSError as e:
        raise InputError(f"cannot write {shown}: {e.strerror or e}") from None
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        # Look again just before the rename: the target may have changed while we wrote.
        old = _stat(target, shown)
        if old is not None and file_kind(old.st_mode) is not None:
            raise InputError(f"cannot write {shown}: it became a {file_kind(old.st_mode)} "
                             "while starcal wrote it; not replaced")
        _keep_attributes(tmp_path, old)
        pause_point("rename")
        os.replace(tmp_path, target)
    except OSError as e:
        # Any OS refusal while writing or renaming is about this path: one clear message.
        with contextlib.suppress(OSError):
            tmp_path.unlink()
        raise InputError(f"cannot write {shown}: {e.strerror or e}") from None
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


def pause_point(moment: str) -> None:
    """Test hook: pause here while ``STARCAL_TEST_PAUSE`` is ``MOMENT:FLAGFILE``.

    With ``moment`` equal to MOMENT, create FLAGFILE and sleep (60 s at most), so that a test
    can send a signal at a known moment (``imports``, ``trials``, ``write``, ``commit``,
    ``rename``).  Outside tests the variable is unset and this costs one look-up.

    Parameters
    ----------
    moment : str
    """
    spec = os.environ.get(PAUSE_ENV)
    if not spec:
        return
    name, _, flag = spec.partition(":")
    if name != moment or not flag:
        return
    Path(flag).touch()
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        time.sleep(0.01)
