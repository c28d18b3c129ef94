"""Atomic file writes: a temp file in the same folder, then a rename (nothing half-written).

A write that fails (a full disk, a folder without write permission, a file size limit) raises
:class:`WriteFailed` naming the file meant, not the temp file; the file itself is left as it
was (its old content, or absent).
"""

from __future__ import annotations

import errno
import json
import os
import tempfile
from pathlib import Path


class WriteFailed(OSError):
    """A file could not be written: ``path`` (the file meant) and the system's reason. The
    command line prints it as one line and exits with :data:`EXIT_WRITE_FAILED`."""

    def __init__(self, path: str | os.PathLike, exc: OSError):
        super().__init__(exc.errno, exc.strerror or str(exc), str(path))
        self.path = Path(path)

    def __str__(self) -> str:
        return f"cannot write {self.path}: {self.strerror}"


EXIT_WRITE_FAILED = 5  # a file of the output could not be written (what was saved is kept)


def output_folder(path: str | os.PathLike, field: str = "out") -> Path:
    """``path`` as a folder to write into, checked before any work: an :class:`InputError`
    naming ``field`` if it is a file, or cannot be made (its nearest existing ancestor is not a
    folder this process can write), so that a long run does not end in a traceback."""
    from etverify.errors import InputError

    if not str(path).strip():  # Path("") is the current folder: never meant
        raise InputError(field, "a folder path (not empty)", str(path))
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError(field, "a folder (or a path where one can be made)", str(p))
    base = p if p.exists() else p.absolute().parent
    while not base.exists():
        base = base.parent
    try:  # the one test that holds for every user and file system: make a folder there
        if not base.is_dir():
            raise NotADirectoryError(errno.ENOTDIR, "not a folder", str(base))
        os.rmdir(tempfile.mkdtemp(dir=base, prefix=".etverify-probe-"))
    except OSError as exc:
        raise InputError(field, f"a folder that can be made ({base} is not a folder this "
                         f"process can write into: {exc.strerror or exc})", str(p)) from None
    return p


def _default_mode() -> int:
    """``0o666`` less the process umask: what a plain ``open(path, "w")`` would give."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def _atomic_write(path: str | os.PathLike, write) -> Path:
    """``write(handle)`` into a temp file beside ``path`` (binary), then rename it there."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as exc:
        raise WriteFailed(path, exc) from None
    try:
        with os.fdopen(fd, "wb") as handle:
            write(handle)
        os.chmod(tmp, _default_mode())  # mkstemp creates 0600
        os.replace(tmp, path)
    except BaseException as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(exc, OSError) and not isinstance(exc, WriteFailed):
            raise WriteFailed(path, exc) from None
        raise
    return path


def remove_file(path: str | os.PathLike) -> None:
    """Delete ``path`` if it is there (:class:`WriteFailed` naming it when it cannot be)."""
    try:
        Path(path).unlink(missing_ok=True)
    except OSError as exc:
        raise WriteFailed(path, exc) from None


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    return _atomic_write(path, lambda handle: handle.write(data))


def atomic_write_lines(path: str | os.PathLike, lines) -> Path:
    """Text lines (an iterable of str, each with its newline), streamed: no whole-file string."""
    return _atomic_write(path, lambda handle: handle.writelines(
        line.encode("utf-8") for line in lines))


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False) + "\n")
