"""What the picture and deployment stages share: optional extras, --out checks, sidecars.

Plots, videos and exported policies are files that cannot hold a JSON header of their
own, so each gets a sidecar `F.json` beside `F` (e.g. `curves.png.json`) with the
artifact metadata of `mbrl_tools.core.artifacts.make_metadata`: the command that made it and
its parents with their sha256. `mbrl report` reads these sidecars for its lineage.

Every stage's outputs go through the same checks: `check_output_path` before any work
(a directory, an unwritable place or an existing file without --resume/--force is
refused), `OutputLock` while writing (one writer per artifact), `atomic_write_text`
(unique temporary name, then rename), and `dumps_json` (valid JSON: null for NaN/inf).
A full disk met while writing is one line, `no space left on device writing F`
(`DiskFullError`, from `writing` / `atomic_output`), with nothing half-written left.
"""

from __future__ import annotations

import importlib
import json
import re
from pathlib import Path
from types import ModuleType
from typing import Any

from mbrl_tools.core.artifacts import parent_record
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.writes import (  # noqa: F401 - the write helpers stages take from here
    DiskFullError,
    atomic_output,
    atomic_write_text,
    disk_full_reason,
    writing,
)

EXTRAS = {"plot": "matplotlib", "video": "av and pillow", "export": "onnx and onnxruntime"}


def require(module: str, extra: str, what: str) -> ModuleType:
    """Import `module`, or refuse in one line naming the extra that provides it."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise MbrlError(
            f"{what} needs {EXTRAS[extra]}: pip install 'mbrl-tools[{extra}]'"
        ) from None


def sidecar_path(path: str | Path) -> Path:
    path = Path(path)
    return path.with_name(path.name + ".json")


def check_out(path: str | Path, force: bool) -> Path:
    """Refuse to overwrite an existing output (or its sidecar) unless --force."""
    path = Path(path)
    for p in (path, sidecar_path(path)):
        check_output_path(p, force=force, hint="pass --force to overwrite it")
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def write_sidecar(path: str | Path, metadata: dict[str, Any]) -> Path:
    """`F.json` beside `F`, written atomically. A full disk: one line, and neither the sidecar
    nor `F` is left (the two are one artifact)."""
    side = sidecar_path(path)
    try:
        atomic_write_text(side, json.dumps(metadata, indent=2, allow_nan=False))
    except DiskFullError:
        Path(path).unlink(
            missing_ok=True
        )  # an artifact without its lineage: a rerun would refuse it as "exists"
        raise
    return side


def read_sidecar(path: str | Path) -> dict[str, Any] | None:
    side = sidecar_path(path)
    if not side.exists():
        return None
    try:
        return json.loads(side.read_text())
    except json.JSONDecodeError:
        raise MbrlError(f"{side}: not valid JSON") from None


def spec_parents(policy_spec: str) -> list[dict[str, Any]]:
    """Parent records of the files a policy spec names (checkpoints, run directories)."""
    parents = []
    for token in re.split(r"[:,=]", policy_spec):
        path = Path(token)
        if token and path.is_file():
            parents.append(parent_record(path, "checkpoint"))
        elif token and path.is_dir() and (path / "policy.pt").is_file():
            parents.append(parent_record(path / "policy.pt", "policy"))
    return parents


# -- JSON that is always JSON -------------------------------------------------------


def json_safe(value: Any) -> Any:
    """`value` with every non-finite float (NaN, ±inf) replaced by None, recursively."""
    import math

    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if hasattr(value, "item") and hasattr(value, "dtype"):  # numpy / torch scalars
        return json_safe(value.item())
    return value


def dumps_json(value: Any, indent: int | None = 2) -> str:
    """Valid JSON (RFC 8259): non-finite numbers become null, never bare NaN/Infinity."""
    return json.dumps(json_safe(value), indent=indent, allow_nan=False)


# -- output paths: checked before any work, never overwritten silently, one writer ----


def check_output_path(
    path: str | Path,
    *,
    force: bool = False,
    resume: bool = False,
    option: str = "--out",
    hint: str | None = None,
) -> Path:
    """Refuse, before any work, an output path that cannot or must not be written.

    Refused: a directory where a file is meant, a parent that is a file, an unwritable
    place, and an existing file unless `resume` (it is continued) or `force` (replaced).
    """
    import os

    path = Path(path)
    if path.is_dir():
        raise MbrlError(f"{option} {path} is a directory; give a file path")
    parent = path.parent
    for p in [parent, *parent.parents]:
        if p.exists():
            if not p.is_dir():
                raise MbrlError(f"{option} {path}: {p} is a file, not a directory")
            if not os.access(p, os.W_OK | os.X_OK):
                raise MbrlError(f"{option} {path}: {p} is not writable")
            break
    if path.exists() and not (resume or force):
        raise MbrlError(
            f"{path} exists; {hint or 'pass --force to replace it'} or choose another {option}"
        )
    return path


def same_file(a: str | Path, b: str | Path) -> bool:
    """Whether `a` and `b` are one file: the same path, a symlink to it or a hard link
    (os.stat's st_dev and st_ino, links followed). False if either does not exist."""
    import os

    try:
        sa, sb = os.stat(a), os.stat(b)
    except (OSError, ValueError):
        return False
    return (sa.st_dev, sa.st_ino) == (sb.st_dev, sb.st_ino)


def check_not_inputs(outputs: dict[str, Any], inputs: dict[str, Any]) -> None:
    """Refuse, before any work, an output that is one of the inputs (by path, symlink or
    hard link): writing it would replace what is being read. Both map an option name to a
    path or a list of paths (None entries skipped; names that are no file, such as
    `ground-truth` or `gaussian:1.0`, match nothing)."""

    def paths(value: Any) -> list[Path]:
        if value is None:
            return []
        if isinstance(value, (str, Path)):
            return [Path(value)]
        return [p for v in value for p in paths(v)]

    for out_option, out_value in outputs.items():
        for out in paths(out_value):
            for in_option, in_value in inputs.items():
                for given in paths(in_value):
                    if same_file(out, given):
                        raise MbrlError(
                            f"{out_option} {out} is the same file as {in_option} {given}; "
                            "the output would replace its input: choose another " + out_option
                        )


class OutputLock:
    """An exclusive lock (fcntl.flock on `F.lock`) held while one process writes `F`.

    A second writer of the same artifact is refused in one line instead of both running;
    the lock dies with its process (no stale locks after a kill). `F` may be a directory
    (a finetune run): the lock file is `.F.lock` beside it either way. Not re-entrant: a
    stage that calls another stage on the same output passes the lock on (see
    `finetune.finetune` / `transfer`), so that two writers in one process are refused too.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.lock_path = self.path.with_name(f".{self.path.name}.lock")
        self._fd: int | None = None

    def __enter__(self) -> "OutputLock":
        import fcntl
        import os

        for _ in range(100):
            try:
                self.lock_path.parent.mkdir(parents=True, exist_ok=True)
                fd = os.open(self.lock_path, os.O_CREAT | os.O_RDWR, 0o644)
            except OSError as exc:
                raise MbrlError(f"{self.path}: cannot write there ({exc.strerror})") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                raise MbrlError(
                    f"{self.path}: another mbrl process is writing it; wait for it to finish "
                    "or choose another --out"
                ) from None
            # The holder unlinks the lock file as it leaves: a file opened just before that
            # unlink is locked "successfully" but is no longer the one a third process would
            # lock. Only a lock on the file that is still at lock_path counts.
            try:
                current = os.stat(self.lock_path)
            except FileNotFoundError:
                current = None
            mine = os.fstat(fd)
            if current is not None and (current.st_dev, current.st_ino) == (
                mine.st_dev,
                mine.st_ino,
            ):
                self._fd = fd
                return self
            os.close(fd)
        raise MbrlError(
            f"{self.path}: its lock file {self.lock_path} keeps being replaced; "
            "is another mbrl process starting and stopping on it?"
        )

    def __exit__(self, *exc: Any) -> None:
        import os

        if self._fd is not None:
            try:
                os.unlink(self.lock_path)
            except OSError:
                pass
            os.close(self._fd)
            self._fd = None
