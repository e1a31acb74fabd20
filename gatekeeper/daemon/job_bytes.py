"""A job owns its bytes: a private copy made at claim time, its SHA-256, and the check before they go out.

A file in incoming/ may still be reachable by whoever dropped it: through a hard link kept
outside the queue, through the uploader's still-open descriptor, or by writing it in place.
So the queue never keeps the dropped inode. At claim time `copy_in` copies the bytes into a
new file of the job's own (a new inode, one link, read-only) and hashes what it wrote; the
worker checks that hash before and after it judges (`verify`), and the printer thread sends
only a private snapshot that hashes the same (`snapshot`). Every open is ``O_NOFOLLOW`` and
``O_NONBLOCK`` and checks ``fstat`` is a regular file, so a link is never followed and a FIFO
never blocks (docs/security.md, "The judged bytes are the sent bytes").
"""

from __future__ import annotations

import errno
import hashlib
import os
import stat
import tempfile
from pathlib import Path
from typing import BinaryIO

from gatekeeper.errors import GatekeeperError

__all__ = ["NotRegularFile", "BytesChanged", "open_regular", "copy_in", "hash_file", "verify", "snapshot"]

_CHUNK = 1 << 20  # bytes per read: constant memory for any file size
_OPEN_FLAGS = os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC


class NotRegularFile(GatekeeperError):
    """The path is a symbolic link, a FIFO, a socket, a device or a folder: it is not opened for reading."""


class BytesChanged(GatekeeperError):
    """A job's file no longer holds the bytes that were claimed and judged."""


def open_regular(path: str | os.PathLike) -> BinaryIO:
    """Open a regular file for reading without following a link or blocking on a FIFO.

    Returns
    -------
    BinaryIO
        The open file (blocking reads again: O_NONBLOCK only guards the open itself).

    Raises
    ------
    NotRegularFile
        For a symbolic link (ELOOP under O_NOFOLLOW) or anything ``fstat`` says is not a regular file.
    OSError
        Any other failure to open (missing, permission denied).
    """
    try:
        fd = os.open(path, _OPEN_FLAGS)
    except OSError as exc:
        if exc.errno == errno.ELOOP:  # O_NOFOLLOW: the last component is a symbolic link
            raise NotRegularFile("a symbolic link: never followed", str(path)) from None
        raise
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise NotRegularFile(f"not a regular file ({_kind(mode)}): not read", str(path))
        os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"), (stat.S_ISDIR, "a folder"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device")):
        if test(mode):
            return name
    return "not a regular file"


def _copy(source: BinaryIO, target: BinaryIO) -> tuple[str, int]:
    digest, size = hashlib.sha256(), 0
    while block := source.read(_CHUNK):
        digest.update(block)
        target.write(block)
        size += len(block)
    return digest.hexdigest(), size


def copy_in(source: str | os.PathLike, target: str | os.PathLike) -> tuple[str, int]:
    """Copy `source` into the new file `target` (created exclusively, mode 0400) and hash the copy.

    Returns
    -------
    (sha256 hex, size in bytes)
        Of the bytes written to `target`, whatever the source does meanwhile.

    Raises
    ------
    NotRegularFile, OSError
        As `open_regular`; FileExistsError when `target` exists.
    """
    with open_regular(source) as src:
        fd = os.open(target, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o400)
        with os.fdopen(fd, "wb") as dst:
            result = _copy(src, dst)
            dst.flush()
            os.fsync(dst.fileno())
    return result


def hash_file(path: str | os.PathLike) -> str:
    """SHA-256 of a regular file, read in 1 MiB chunks, never following a link."""
    digest = hashlib.sha256()
    with open_regular(path) as fh:
        while block := fh.read(_CHUNK):
            digest.update(block)
    return digest.hexdigest()


def _changed(path, expected: str | None, when: str) -> BytesChanged:
    if expected is None:
        return BytesChanged("the job holds no claimed copy of this file (it was never read, e.g. a link or a "
                            "pipe), so it is never opened: drop the file itself into incoming/", str(path))
    return BytesChanged(f"the file changed {when}: its SHA-256 is no longer the one recorded when the job "
                        f"claimed it ({expected[:12]}...); nothing of it is sent. Drop it again to judge the new "
                        "content", str(path))


def verify(path: str | os.PathLike, expected: str | None, *, when: str = "after it was claimed") -> None:
    """Raise BytesChanged unless the file at `path` hashes to `expected` (None: never claimed)."""
    if expected is None or hash_file(path) != expected:
        raise _changed(path, expected, when)


def snapshot(path: str | os.PathLike, expected: str | None) -> BinaryIO:
    """A private, unlinked copy of `path` that hashes to `expected`, open at its start.

    The copy has no name (``O_TMPFILE`` where the system has it), so nothing can write to it
    after the check: what is read from it is what was judged.

    Raises
    ------
    BytesChanged
        When the bytes differ from `expected` (or `expected` is None); nothing was sent.
    NotRegularFile, OSError
        As `open_regular`.
    """
    with open_regular(path) as src:  # first, so a link or a FIFO is named as such (never followed, never waited on)
        if expected is None:
            raise _changed(path, expected, "")
        copy = tempfile.TemporaryFile(dir=Path(path).parent)
        try:
            digest, _size = _copy(src, copy)
            if digest != expected:
                raise _changed(path, expected, "after it was judged")
        except BaseException:
            copy.close()
            raise
    copy.seek(0)
    return copy
