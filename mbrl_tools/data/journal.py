"""Appends to an HDF5 log that are all-or-nothing: an undo journal beside the file.

HDF5 appends a new episode's data at the end of the file but rewrites its metadata (the
superblock, the episodes group's index, object headers) in place. When a write is cut
half-way (a full disk, a quota, a file-size limit, a kill), the file is left with new
metadata pointing at data that never reached the disk, or old metadata half overwritten:
h5py then fails on every later open ("addr overflow", "len not positive after adjustment
for EOA") and the episodes that were already there are lost with it. Measured on a 200 KB
tmpfs: a log of 3 episodes filled during the 4th became unreadable, `--resume` included.

`JournaledFile` is the file object h5py writes through (its `fileobj` driver). Before any
byte below the file's starting size is overwritten, the old contents of that page are
appended to `.F.undo` (flushed to the operating system first, so a kill -9 keeps it);
bytes past the starting size need no copy, truncating to that size removes them. When
the write completes, the journal is deleted: that deletion is the commit. A journal left
behind means the last write was cut; `undo(F)` puts back every saved page and truncates
the file to its old size, bit for bit the file as it was before the write.

A cut write also leaves HDF5 itself in a bad state: its close retries the failed writes,
and the library's handles of a file it could not flush have crashed the interpreter at
exit (a segmentation fault with dozens of lines of h5py traceback). After the first
failed write a `JournaledFile` therefore accepts and discards every later one, so that
h5py closes cleanly, and keeps the first error (`error`) for the caller to report.

The journal format: b"MBRLUNDO" + the file's starting size (8 bytes, little-endian), then
records of offset (8) + length (8) + the old bytes. A record cut short (a full disk while
writing the journal itself) is ignored on undo: the page it was saving had not been
touched yet, as a page is overwritten only after its record is written whole.
"""

from __future__ import annotations

import fcntl
import os
import struct
from pathlib import Path
from typing import Any

MAGIC = b"MBRLUNDO"
PAGE = 4096
_HEADER = struct.Struct("<8sQ")
_RECORD = struct.Struct("<QQ")
_pwrite = os.pwrite  # the data writes of an append (the fault tests make them fail)


def journal_path(path: str | os.PathLike) -> Path:
    """Where the undo journal of `path` lives: `.F.undo` beside it."""
    path = Path(path)
    return path.with_name(f".{path.name}.undo")


class JournaledFile:
    """A binary file opened for update, whose writes can be undone (see the module docstring).

    Holds an exclusive `flock` on the file while open, the lock HDF5 itself takes for a
    writer, so that readers opening the log with h5py wait as they would for h5py's own
    writer. `journal=False`: a new file nobody has seen yet (no journal needed: on failure
    the caller deletes it), with the same discard-after-failure behaviour.
    """

    def __init__(self, path: str | os.PathLike, *, journal: bool = True, create: bool = False):
        self.path = Path(path)
        self.error: BaseException | None = None
        self._file = open(self.path, "w+b" if create else "r+b", buffering=0)
        try:
            fcntl.flock(self._file.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._file.close()
            raise
        self._size = os.fstat(self._file.fileno()).st_size
        self._saved: set[int] = set()
        self._pos = 0
        self._journal: Any = None
        if journal and self._size:
            try:
                self._journal = open(journal_path(self.path), "wb", buffering=0)
                _write_all(self._journal, _HEADER.pack(MAGIC, self._size))
            except BaseException:
                self._drop_journal()
                self._file.close()
                raise

    # -- the file-object interface h5py's fileobj driver uses ---------------------------

    def seek(self, offset: int, whence: int = 0) -> int:
        if whence == 0:
            self._pos = offset
        elif whence == 1:
            self._pos += offset
        else:
            self._pos = os.fstat(self._file.fileno()).st_size + offset
        return self._pos

    def tell(self) -> int:
        return self._pos

    def readinto(self, buffer: Any) -> int:
        n = os.preadv(self._file.fileno(), [buffer], self._pos)
        self._pos += n
        return n

    def read(self, size: int = -1) -> bytes:
        if size < 0:
            size = max(0, os.fstat(self._file.fileno()).st_size - self._pos)
        data = os.pread(self._file.fileno(), size, self._pos)
        self._pos += len(data)
        return data

    def write(self, data: Any) -> int:
        view = memoryview(data).cast("B")
        n = len(view)
        if self.error is None:
            try:
                self._save(self._pos, self._pos + n)
                done = 0
                while done < n:
                    done += _pwrite(self._file.fileno(), view[done:], self._pos + done)
            except BaseException as exc:  # ENOSPC, EDQUOT, EFBIG, or a signal's KeyboardInterrupt
                self.error = exc
        self._pos += n
        return n

    def truncate(self, size: int | None = None) -> int:
        size = self._pos if size is None else size
        if self.error is None:
            try:
                self._save(size, self._size)
                os.ftruncate(self._file.fileno(), size)
            except BaseException as exc:
                self.error = exc
        return size

    def flush(self) -> None:
        """Writes go straight to the operating system (unbuffered): nothing to flush."""

    # -- the journal --------------------------------------------------------------------

    def _save(self, start: int, end: int) -> None:
        """Append the old contents of every page of [start, end) below the starting size
        that no record holds yet (before the caller overwrites them)."""
        if self._journal is None:
            return
        end = min(end, self._size)
        for page in range(start // PAGE, (end + PAGE - 1) // PAGE):
            if page in self._saved or start >= end:
                continue
            offset = page * PAGE
            old = os.pread(self._file.fileno(), min(PAGE, self._size - offset), offset)
            _write_all(self._journal, _RECORD.pack(offset, len(old)) + old)
            self._saved.add(page)  # only now may the page be overwritten

    def _drop_journal(self) -> None:
        if self._journal is not None:
            self._journal.close()
            self._journal = None
        journal_path(self.path).unlink(missing_ok=True)

    def commit(self) -> None:
        """The write is whole (h5py closed the file without error): drop the journal."""
        if self.error is not None:
            raise RuntimeError("a JournaledFile whose write failed cannot be committed")
        self._drop_journal()

    def close(self) -> None:
        """Close the file (and the journal, kept on disk unless committed) and release the lock."""
        if self._journal is not None:
            self._journal.close()
            self._journal = None
        self._file.close()


def _write_all(file: Any, data: bytes) -> None:
    """Write all of `data` to an unbuffered file: a raw write may write part of it and
    return the count (a disk filling up); the rest is retried, and raises OSError if
    nothing more fits."""
    view = memoryview(data)
    while view:
        view = view[file.write(view) :]


def undo(path: str | os.PathLike) -> bool:
    """Put `path` back as it was before a cut write, if its journal says one was cut.

    Returns whether there was anything to undo. Call it only where no other process
    writes the file (under the log's output lock). Rewrites saved pages in place, where
    the file already has its blocks, then truncates: it needs no free space.
    """
    path = Path(path)
    journal = journal_path(path)
    if not journal.exists():
        return False
    data = journal.read_bytes()
    if len(data) < _HEADER.size or not path.exists():  # cut before its header: nothing was touched
        journal.unlink()
        return True
    magic, size = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise ValueError(f"{journal}: not an mbrl-tools undo journal")
    fd = os.open(path, os.O_RDWR)
    try:
        position = _HEADER.size
        while position + _RECORD.size <= len(data):
            offset, length = _RECORD.unpack_from(data, position)
            position += _RECORD.size
            if position + length > len(data):
                break  # a record cut short: its page was never overwritten
            os.pwrite(fd, data[position : position + length], offset)
            position += length
        os.ftruncate(fd, size)
        os.fsync(fd)
    finally:
        os.close(fd)
    journal.unlink()
    return True


class UndoneView:
    """A read-only file object showing `path` as `undo(path)` would leave it, without
    changing it: for readers of a log whose last write was cut (the writer is gone but
    nobody has resumed it yet), which must not write a file that is not theirs."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        # The writer of a live append holds an exclusive lock: BlockingIOError until it is
        # done (the journal is then gone: FileNotFoundError), or the lock and a final journal.
        self._file = open(self.path, "rb")
        try:
            fcntl.flock(self._file.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
            data = journal_path(self.path).read_bytes()
        except BaseException:
            self._file.close()
            raise
        magic, self._size = (
            _HEADER.unpack_from(data) if len(data) >= _HEADER.size else (MAGIC, None)
        )
        if magic != MAGIC:
            raise ValueError(f"{journal_path(self.path)}: not an mbrl-tools undo journal")
        self._pages: dict[int, bytes] = {}
        position = _HEADER.size
        while position + _RECORD.size <= len(data):
            offset, length = _RECORD.unpack_from(data, position)
            position += _RECORD.size
            if position + length > len(data):
                break
            self._pages[offset] = data[position : position + length]
            position += length
        if self._size is None:
            self._size = os.fstat(self._file.fileno()).st_size
        self._pos = 0

    def seek(self, offset: int, whence: int = 0) -> int:
        self._pos = (
            offset if whence == 0 else self._pos + offset if whence == 1 else self._size + offset
        )
        return self._pos

    def tell(self) -> int:
        return self._pos

    def read(self, size: int = -1) -> bytes:
        end = self._size if size < 0 else min(self._size, self._pos + size)
        out = bytearray(os.pread(self._file.fileno(), max(0, end - self._pos), self._pos))
        out.extend(bytes(max(0, end - self._pos - len(out))))  # a file truncated below its old size
        for page in range(self._pos // PAGE, (end + PAGE - 1) // PAGE):
            old = self._pages.get(page * PAGE)
            if old is None:
                continue
            lo, hi = max(page * PAGE, self._pos), min(page * PAGE + len(old), end)
            out[lo - self._pos : hi - self._pos] = old[lo - page * PAGE : hi - page * PAGE]
        self._pos += len(out)
        return bytes(out)

    def readinto(self, buffer: Any) -> int:
        view = memoryview(buffer).cast("B")
        data = self.read(len(view))
        view[: len(data)] = data
        return len(data)

    def write(self, data: Any) -> int:
        raise OSError("a log whose last write was cut is read-only until --resume repairs it")

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self._file.close()
