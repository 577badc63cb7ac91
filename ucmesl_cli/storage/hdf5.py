"""Helpers shared by every ucmesl HDF5 file: atomic writes, the header, checked opening.

Every file ucmesl writes is an HDF5 file whose root carries

* ``format``: the format name, e.g. ``"ucmesl-archive"``;
* ``format_version``: an integer, bumped on any incompatible layout change;
* ``ucmesl_version``, ``created`` (ISO 8601, UTC), ``config`` (the producing config as
  JSON), ``python`` and ``platform``.

Files are built in memory, written to a temporary file beside the target and renamed into
place only once complete and synced, so a crash, an exception or a full disk never leaves a
half-written file and never damages the previous one; one process at a time writes a given
file (``storage/lock.py``). Readers go through :func:`open_checked`, which turns every way a
file can be unusable into an :class:`ArchiveError` with a one-line message.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import tempfile
import uuid
from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ucmesl_cli._version import __version__
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.machine import machine_info


class ArchiveError(UcmeslError, ValueError):
    """A ucmesl file that is missing, damaged, foreign or too new; the message is one line."""


class WriteError(UcmeslError):
    """An output could not be written (a full disk, a quota, a read-only filesystem, an I/O
    error); the previous file is intact and the temporary file removed. One line."""


def atomic_write(path: str | os.PathLike, writer_fn: Callable[[h5py.File], None]) -> Path:
    """Write an HDF5 file so that ``path`` is either the old file or the complete new one.

    ``writer_fn`` fills an open, empty, writable ``h5py.File``. The file is built in memory
    (HDF5's core driver) and only its finished image is written, with plain ``os.write``
    calls, to a temporary file in the target's directory, which is fsynced and renamed over
    ``path`` with ``os.replace``. HDF5 itself never meets a failing write: after one (a full
    disk, ``EFBIG`` under a file-size limit) the library is left unable to close the file and
    the process could crash at exit. A failing write raises :class:`WriteError` (one line)
    instead; if ``writer_fn`` raises, that exception propagates. Either way the temporary
    file is removed and ``path`` left untouched. Peak memory is about twice the file's size.

    The write holds the output's lock (:func:`~ucmesl_cli.storage.lock.output_lock`), which
    a command usually holds already for its whole run; if another process holds it, the
    write is refused with :class:`~ucmesl_cli.storage.lock.OutputLockedError`.

    Args:
        path: the target file.
        writer_fn: fills the file.

    Returns:
        The target path.
    """
    from ucmesl_cli.storage.lock import output_lock

    target = Path(path)
    with output_lock(target):
        image = _build_image(writer_fn)
        _write_image(target, image)
    return target


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` as :func:`atomic_write` writes an HDF5 image: under the
    output's lock, to a temporary file beside it, synced and renamed into place. For the
    files that are not HDF5 (a Stable-Baselines3 zip).

    Raises:
        WriteError: the write failed (one line); ``path`` is as it was, no temporary file left.
    """
    from ucmesl_cli.storage.lock import output_lock

    target = Path(path)
    with output_lock(target):
        _write_image(target, data)
    return target


def _build_image(writer_fn: Callable[[h5py.File], None]) -> bytes:
    # v1.10 object headers carry checksums, so damaged metadata is detected on open.
    # The name is never created on disk (no backing store).
    with h5py.File(f"ucmesl-image-{uuid.uuid4().hex}.h5", "w", driver="core", backing_store=False,
                   libver=("v110", "latest")) as h5:
        writer_fn(h5)
        h5.flush()
        return h5.id.get_file_image()


def _write_image(target: Path, image: bytes) -> None:
    directory = target.parent if str(target.parent) else Path(".")
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=directory)
    except OSError as exc:
        raise WriteError(f"cannot write {target}: {exc.strerror or exc}") from None
    tmp = Path(tmp_name)
    try:
        try:
            view = memoryview(image)
            while view:
                view = view[os.write(fd, view):]
            os.fsync(fd)
        finally:
            os.close(fd)
        # mkstemp creates 0600; give the file the permissions a normal open() would.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, target)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        kept = "the previous file is unchanged" if target.exists() else "nothing written"
        raise WriteError(f"cannot write {target}: {exc.strerror or exc} ({kept})") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(directory)


def _fsync_dir(directory: Path) -> None:
    """Make the rename durable; not every platform can open a directory, which is fine."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def create_dataset(group: h5py.Group, name: str, data: Any) -> None:
    """A gzip-compressed dataset with a Fletcher-32 checksum (damaged bytes fail on read)."""
    arr = np.asarray(data)
    if arr.ndim == 0:
        group.create_dataset(name, data=arr)
    else:
        group.create_dataset(name, data=arr, fletcher32=True, compression="gzip",
                             compression_opts=4, shuffle=True)


def write_header(h5file: h5py.File, format_name: str, format_version: int, cfg_json: str,
                 extra_attrs: dict[str, Any] | None = None) -> None:
    """Write the root attributes every ucmesl file carries.

    Args:
        h5file: the open, writable file.
        format_name: e.g. ``"ucmesl-archive"``.
        format_version: integer layout version.
        cfg_json: the producing config as JSON (``Config.to_json()``).
        extra_attrs: further root attributes; dicts and lists are stored as JSON strings.
    """
    json.loads(cfg_json)  # refuse to write a config nobody can read back
    attrs = h5file.attrs
    attrs["format"] = format_name
    attrs["format_version"] = np.int64(format_version)
    attrs["ucmesl_version"] = __version__
    attrs["created"] = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    attrs["config"] = cfg_json
    attrs["python"] = sys.version.split()[0]
    attrs["platform"] = platform.platform()
    attrs["machine"] = json.dumps(machine_info(), sort_keys=True)
    for key, value in (extra_attrs or {}).items():
        attrs[key] = json.dumps(value, sort_keys=True) if isinstance(value, dict | list) else value


def read_header(h5file: h5py.File) -> dict[str, Any]:
    """The header attributes of an open file as plain Python values (missing ones omitted)."""
    out: dict[str, Any] = {}
    for key in ("format", "format_version", "ucmesl_version", "created", "config", "python",
                "platform", "machine"):
        if key in h5file.attrs:
            out[key] = attr_value(h5file.attrs[key])
    return out


def attr_value(value: Any) -> Any:
    """An HDF5 attribute as a plain Python value (str, int, float, list)."""
    if isinstance(value, bytes):
        return value.decode("utf-8")
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def open_checked(path: str | os.PathLike, format_name: str, max_version: int,
                 required: Sequence[str] = ()) -> h5py.File:
    """Open a ucmesl file for reading after checking that it is what the caller expects.

    Args:
        path: the file.
        format_name: the expected ``format`` attribute.
        max_version: the newest ``format_version`` this code reads.
        required: groups or datasets that must exist (e.g. ``"/elites"``).

    Returns:
        The open read-only file; the caller closes it.

    Raises:
        ArchiveError: missing file, not HDF5, truncated or damaged, foreign ``format``, a
            ``format_version`` newer than ``max_version``, or a missing required object.
    """
    p = Path(path)
    if not p.exists():
        raise ArchiveError(f"{p}: no such file")
    if p.is_dir():
        raise ArchiveError(f"{p}: is a directory, not a {format_name} file")
    try:
        is_hdf5 = h5py.is_hdf5(p)
    except OSError as exc:
        raise ArchiveError(f"{p}: cannot read file ({_first_line(exc)})") from None
    if not is_hdf5:
        raise ArchiveError(f"{p}: not an HDF5 file (expected a {format_name} file)")
    try:
        h5 = h5py.File(p, "r")
    except OSError as exc:
        raise ArchiveError(f"{p}: damaged or truncated HDF5 file ({_first_line(exc)})") from None
    try:
        _check_open(h5, p, format_name, max_version, required)
    except BaseException:
        h5.close()
        raise
    return h5


def _check_open(h5: h5py.File, p: Path, format_name: str, max_version: int,
                required: Sequence[str]) -> None:
    try:
        attrs = dict(h5.attrs)
    except (OSError, RuntimeError, KeyError) as exc:
        raise ArchiveError(f"{p}: damaged HDF5 file, cannot read attributes "
                           f"({_first_line(exc)})") from None
    if "format" not in attrs:
        raise ArchiveError(f"{p}: not a ucmesl file (no 'format' attribute; expected "
                           f"{format_name!r})")
    found = attr_value(attrs["format"])
    if found != format_name:
        raise ArchiveError(f"{p}: is a {found!r} file, expected {format_name!r}")
    version = attr_value(attrs.get("format_version"))
    if isinstance(version, bool) or not isinstance(version, int):
        raise ArchiveError(f"{p}: missing or non-integer 'format_version' attribute")
    if version > max_version:
        raise ArchiveError(f"{p}: {format_name} format_version {version} is newer than this "
                           f"ucmesl ({__version__}) reads (<= {max_version}); "
                           "upgrade ucmesl")
    if version < 1:
        raise ArchiveError(f"{p}: invalid format_version {version}")
    for name in required:
        try:
            ok = name in h5
        except (OSError, RuntimeError, KeyError):
            ok = False
        if not ok:
            raise ArchiveError(f"{p}: missing required {name!r}")


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__
