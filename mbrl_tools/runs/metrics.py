"""metrics.jsonl: one JSON object per line, appended by a run and read by plots, tables and comparisons.

`MetricsLog` writes it: one line per record, flushed as written, counted (the count goes
into a run's checkpoint, so a --resume keeps exactly the checkpoint's lines and drops
what came after, a half line included). `read_metrics` is the one reader: every line
must be a JSON object, except the last when it lacks its newline (a run still writing,
or killed mid-line, leaves half a line there: it is not yet a record and is skipped);
any other bad line is refused in one line naming the file and line number, since a
record silently dropped from the middle would change a curve without a word.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Iterator

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.outputs import atomic_output, dumps_json, writing

FILE = "metrics.jsonl"


class MetricsLog:
    """Appends JSON lines, flushed one by one, and counts them (the count goes into checkpoints)."""

    def __init__(self, path: Path, keep_lines: int | None = None):
        self.path = path
        if keep_lines is None:
            with writing(self.path):
                self.path.write_text("")
            self.lines = 0
        else:  # resume: drop what was written after the checkpoint (possibly half a line)
            with open(self.path, "rb") as f:
                kept = f.read().split(b"\n")[:keep_lines]
            if len(kept) < keep_lines:
                raise MbrlError(
                    f"{path}: has {len(kept)} lines, the checkpoint counted {keep_lines}"
                )
            with atomic_output(path) as tmp:
                tmp.write_bytes(b"".join(line + b"\n" for line in kept))
            self.lines = keep_lines
        self._file = open(self.path, "a")

    def write(self, record: dict[str, Any]) -> None:
        with writing(self.path):  # a full disk: one line (a half line is dropped on --resume)
            self._file.write(dumps_json(record, indent=None) + "\n")
            self._file.flush()
        self.lines += 1

    def close(self) -> None:
        self._file.close()


def read_metrics(path: str | os.PathLike, kind: str | None = None) -> Iterator[dict[str, Any]]:
    """The records of a metrics.jsonl (of `kind` only, when given); see the module docstring
    for the cut last line (skipped) and any other bad line (refused)."""
    path = Path(path)
    text = path.read_text(errors="replace")
    lines = text.split("\n")
    last = (
        len(lines) - 1
    )  # the text after the last newline: "" for a complete file, else a cut line
    for number, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except ValueError:
            if number == last:
                return  # half a line, still being written or cut by a kill
            raise MbrlError(f"{path}:{number + 1}: not a JSON object") from None
        if not isinstance(record, dict):
            if number == last:
                return
            raise MbrlError(f"{path}:{number + 1}: not a JSON object") from None
        if kind is None or record.get("kind") == kind:
            yield record
