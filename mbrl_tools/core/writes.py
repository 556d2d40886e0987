"""Writing an artifact whole or not at all, and a full disk said in one line.

Every write of an artifact goes through `writing` (or `atomic_output`, which uses it): a
full disk, a quota or a file-size limit met anywhere inside becomes `DiskFullError`, one
line (`no space left on device writing F`) naming the file, and what was half written is
removed. h5py, torch and matplotlib each report a full disk their own way (an OSError with
its errno, an OSError or RuntimeError whose text carries "errno = 28", torch's "[enforce
fail at inline_container.cc]" RuntimeError with the OSError only as its context), so
`disk_full_reason` looks through the exception, its text and its causes; the CLI's last
line of defence asks the same function about a write that no stage wrapped.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Iterator, Sequence

from mbrl_tools.core.errors import MbrlError


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write `text` to a uniquely named temporary file beside `path`, then rename it over
    (a full disk: `DiskFullError`, and `path` as it was)."""
    with atomic_output(path) as tmp:
        tmp.write_text(text)


_FULL = {
    "ENOSPC": "no space left on device",
    "EDQUOT": "no space left on device (disk quota exceeded)",
    "EFBIG": "no space left on device (file size limit exceeded)",
}


def _full_errnos() -> dict[int, str]:
    import errno

    return {getattr(errno, name): words for name, words in _FULL.items() if hasattr(errno, name)}


def disk_full_reason(exc: BaseException | None) -> str | None:
    """The words for `exc` when it (or an exception it was raised from or during) is a
    full disk (ENOSPC), an exceeded quota (EDQUOT) or file-size limit (EFBIG); else None."""
    import os

    codes = _full_errnos()
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, OSError) and exc.errno in codes:
            return codes[exc.errno]
        if isinstance(exc, (OSError, RuntimeError)):
            text = str(exc)
            for code, words in codes.items():
                if (
                    f"errno = {code}," in text
                    or f"[Errno {code}]" in text
                    or os.strerror(code) in text
                ):
                    return words
        exc = exc.__cause__ or exc.__context__
    return None


class DiskFullError(MbrlError):
    """A write that met a full disk: `no space left on device writing F` (and what was kept)."""

    def __init__(
        self, path: str | Path, reason: str = "no space left on device", note: str | None = None
    ):
        self.path, self.reason, self.note = Path(path), reason, note
        super().__init__(f"{reason} writing {path}" + (f"; {note}" if note else ""))


def disk_full_line(exc: BaseException) -> str | None:
    """`no space left on device writing F` for a full disk that reached the CLI unwrapped
    (F from the error when it names one), or None when `exc` is no full disk."""
    reason = disk_full_reason(exc)
    if reason is None:
        return None
    cause: BaseException | None = exc
    seen: set[int] = set()
    while cause is not None and not getattr(cause, "filename", None) and id(cause) not in seen:
        seen.add(id(cause))
        cause = cause.__cause__ or cause.__context__
    if cause is not None and not getattr(cause, "filename", None):
        cause = None
    return f"{reason} writing {cause.filename if cause is not None else 'an output file'}"


@contextlib.contextmanager
def writing(path: str | Path, *, remove: Sequence[str | Path] = ()) -> Iterator[None]:
    """Run a write of `path`; a full disk met inside becomes `DiskFullError(path)`, after the
    files in `remove` (what was half written) are deleted. Other errors pass unchanged."""
    import os

    try:
        yield
    except DiskFullError:
        raise
    except BaseException as exc:
        reason = disk_full_reason(exc)
        if reason is None:
            raise
        for p in remove:
            try:
                os.unlink(p)
            except OSError:
                pass
        raise DiskFullError(path, reason) from exc


def unique_temp(path: str | Path, suffix: str) -> Path:
    """Create an empty, uniquely named hidden file beside `path` (`.F.<random><suffix>`) and
    return its path. Unlike tempfile.mkstemp's 0600 it gets the mode a plain open would
    (0666 less the umask), which the artifact keeps after the rename."""
    import os
    import secrets

    path = Path(path)
    while True:
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}{suffix}")
        try:
            os.close(os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666))
            return tmp
        except FileExistsError:
            continue


@contextlib.contextmanager
def atomic_output(path: str | Path) -> Iterator[Path]:
    """A temporary path beside `path` to write the whole artifact into; renamed over `path`
    when the block ends without error, deleted otherwise (a full disk: `DiskFullError`). A
    reader never sees a half-written `path`, and a failed write leaves nothing that blocks a
    rerun. The temporary name ends in `.tmp`: writers that pick a format by suffix (savefig)
    need it given."""
    import os

    path = Path(path)
    tmp: str | None = None
    try:
        with writing(path):
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = str(unique_temp(path, ".tmp"))
            yield Path(tmp)
            os.replace(tmp, path)
    finally:
        if tmp is not None and os.path.lexists(tmp):
            try:
                os.unlink(tmp)
            except OSError:
                pass
