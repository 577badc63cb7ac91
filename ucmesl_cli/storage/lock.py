"""One writer per output file: an exclusive advisory lock on a sidecar file.

A command that writes a file holds ``fcntl.flock(LOCK_EX)`` on ``.<name>.lock`` beside it for
its whole run (:func:`output_lock`), so a second command on the same output is refused at
once, in one line naming the file and the holder's pid, instead of both running and the
later rename silently discarding the other's work. The lock is on a sidecar, not on the HDF5
file itself, because the file is replaced by a rename at every checkpoint (a lock on it
would be on the old inode) and because HDF5's own file locking is unreliable on some
filesystems (NFS, some container overlays).

The kernel drops an ``flock`` when its holder dies, however it dies, so a lock left by a
killed process never blocks the next run: the sidecar stays behind but is free. The holder
writes its pid into the sidecar only for the message. Holding the lock also makes every
temporary file of the same output an orphan of a dead writer; they are removed when the
lock is taken (:func:`remove_stale_temporaries`).
"""

from __future__ import annotations

import errno
import fcntl
import os
import re
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from ucmesl_cli.errors import UcmeslError

TEMP_SUFFIX = ".tmp"
"""Temporary files of ``NAME`` are ``.NAME.<8 random characters>.tmp`` (``tempfile.mkstemp``)."""


class OutputLockedError(UcmeslError):
    """Another process is writing the same output file."""


_held: dict[Path, int] = {}
"""Resolved target -> how many times this process holds its lock (it is re-entrant)."""
_guard = threading.Lock()


def lock_path(target: str | os.PathLike) -> Path:
    """The sidecar lock file of ``target``: ``.<name>.lock`` in the same folder."""
    t = Path(target)
    return t.with_name(f".{t.name}.lock")


def _key(target: str | os.PathLike) -> Path:
    t = Path(target)
    parent = t.parent if str(t.parent) else Path(".")
    return parent.resolve() / t.name


def holds_lock(target: str | os.PathLike) -> bool:
    """This process holds the lock of ``target``."""
    with _guard:
        return _held.get(_key(target), 0) > 0


def _holder(path: Path) -> str:
    try:
        text = path.read_text(encoding="ascii", errors="replace").strip()
    except OSError:
        return "another process"
    return f"pid {text}" if text.isdigit() else "another process"


def _open_locked(target: Path) -> int:
    """An fd of the sidecar with the exclusive lock held; raises if another process holds it.

    A holder removes the sidecar when it is done, so the file we locked may have been
    unlinked between our open and our lock: then it is locked by nobody else and a new one is
    tried, so two processes can never each hold a lock on a different inode of one path.
    """
    sidecar = lock_path(target)
    folder = sidecar.parent
    while True:
        try:
            fd = os.open(sidecar, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
        except OSError as exc:
            if not folder.is_dir():
                raise UcmeslError(f"output folder does not exist: {folder}") from None
            raise UcmeslError(f"output folder is not writable: {folder} "
                              f"({exc.strerror or exc})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise OutputLockedError(
                    f"{target} is being written by {_holder(sidecar)} (lock {sidecar.name}); "
                    "wait for it to finish or choose another output") from None
            raise UcmeslError(f"cannot lock {sidecar}: {exc.strerror or exc}") from None
        try:
            same = os.fstat(fd).st_ino == os.stat(sidecar).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)


def _record_pid(fd: int, sidecar: Path) -> None:
    try:
        os.ftruncate(fd, 0)
        view = memoryview(f"{os.getpid()}\n".encode())
        while view:  # a write that reaches a size limit is short; the next one fails
            view = view[os.write(fd, view):]
    except OSError as exc:  # a full disk: the lock holds all the same, but say so early
        os.close(fd)
        sidecar.unlink(missing_ok=True)
        raise UcmeslError(f"cannot write to the output folder {sidecar.parent}: "
                          f"{exc.strerror or exc}") from None


def remove_stale_temporaries(target: str | os.PathLike) -> list[Path]:
    """Remove the temporary files of ``target`` that writers which died left behind.

    Call only with the lock of ``target`` held: then no live writer owns any of them.

    Returns:
        The files removed.
    """
    t = Path(target)
    folder = t.parent if str(t.parent) else Path(".")
    pattern = re.compile(rf"\.{re.escape(t.name)}\.[A-Za-z0-9_]{{8}}{re.escape(TEMP_SUFFIX)}")
    removed = []
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    for name in names:
        if pattern.fullmatch(name):
            try:
                (folder / name).unlink()
            except OSError:
                continue
            removed.append(folder / name)
    return removed


@contextmanager
def output_lock(target: str | os.PathLike) -> Iterator[Path]:
    """Hold the exclusive lock of the output ``target`` for the ``with`` block.

    Taking it also checks that the output's folder exists and is writable, so a command
    fails before any work rather than at its first checkpoint, and removes the temporary
    files a killed writer of the same output left behind. Re-entrant within a process.

    Raises:
        OutputLockedError: another process holds it (one line, with its pid).
        UcmeslError: the folder is missing or not writable.
    """
    key = _key(target)
    with _guard:
        if _held.get(key, 0) > 0:
            _held[key] += 1
            fd = None
        else:
            fd = _open_locked(Path(target))
            _record_pid(fd, lock_path(target))
            _held[key] = 1
    if fd is not None:
        remove_stale_temporaries(target)
    try:
        yield Path(target)
    finally:
        with _guard:
            _held[key] -= 1
            last = _held[key] == 0
            if last:
                del _held[key]
        if fd is not None:
            # Unlink while still holding the lock, so a waiting opener sees a new inode.
            try:
                lock_path(target).unlink(missing_ok=True)
            except OSError:
                pass
            os.close(fd)


__all__ = ["OutputLockedError", "holds_lock", "lock_path", "output_lock",
           "remove_stale_temporaries"]
