"""Artifact metadata and checkpoint files shared by every stage.

Every artifact (log, checkpoint, results) carries: its kind, the task name, config and
spec, seeds, the code and package versions, the machine (CPU model, vector ISA, cores:
timings and bf16 speed depend on it), the command that made it, and its parents.
Checkpoints are `torch.save` dicts {"metadata": <JSON-able dict>, "state": ...}, written
to a temporary file and renamed, so a kill never leaves a half-written checkpoint.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import importlib.metadata
import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any

from mbrl_tools import __version__
from mbrl_tools.core.builtin import resolve as resolve_builtin
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.machine import cpu_model as _cpu_model
from mbrl_tools.core.writes import atomic_output

_PACKAGES = ("numpy", "torch", "mujoco", "dm-control", "h5py", "mbrl-tools")


def package_versions() -> dict[str, str]:
    out = {"python": sys.version.split()[0]}
    for name in _PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            pass
    return out


def machine_info() -> dict[str, Any]:
    """The CPU that made an artifact: model name, torch's vector ISA (when torch is loaded), cores
    (and those this process may run on), and (when torch is loaded) the one-thread fp32/bf16
    matmul rates `auto` precision was decided by on this machine and its pick
    (`precision.auto_decision`: cached per machine, measured at first use)."""
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    info: dict[str, Any] = {"cpu": _cpu_model(), "cores": os.cpu_count(), "usable_cores": usable}
    if "torch" in sys.modules:
        from mbrl_tools.core.precision import auto_decision, cpu_isa

        info["isa"] = cpu_isa()
        auto = auto_decision()
        info["matmul_gflops"] = {"fp32": auto.fp32_gflops, "bf16": auto.bf16_gflops}
        info["auto_precision"] = auto.precision
    return info


def code_version() -> str:
    """Package version plus the git commit of the source tree when there is one."""
    root = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
        ).stdout.strip()
        return f"{__version__}+g{commit}{'.dirty' if dirty else ''}"
    except Exception:
        return __version__


def file_sha256(path: str | os.PathLike, limit_bytes: int | None = None) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        read = 0
        while chunk := f.read(1 << 20):
            digest.update(chunk)
            read += len(chunk)
            if limit_bytes is not None and read >= limit_bytes:
                break
    return digest.hexdigest()


def relative_to_cwd(arg: str, cwd: str | os.PathLike | None = None) -> str:
    """`arg` with every absolute path under the working directory written relative to it.

    A path may be the whole argument (`/w/runs/a` -> `runs/a`; the directory itself -> `.`)
    or a value inside it (`--out=/w/m.pt`, `planner:smc,model=/w/m.pt`, `checkpoint:/w/p.pt`).
    Paths outside the working directory stay absolute: they mean nothing relative to it.
    """
    base = os.path.abspath(os.fspath(cwd) if cwd is not None else os.getcwd()).rstrip("/")
    if not base:  # the working directory is /: every path is under it; keep them absolute
        return arg
    pattern = r"(^|[=:,])" + re.escape(base) + r"(/[^,]*|(?=[,:]|$))"

    def relative(match: re.Match[str]) -> str:
        rest = match.group(2).lstrip("/")
        return match.group(1) + (rest or ".")

    return re.sub(pattern, relative, arg)


# The command being run, as the CLI was given it (cli/main.py: `mbrl` and its arguments, so an
# in-process call records its own arguments, not the host program's), the --config-file it read
# (cli/config_file.py) and, for `mbrl rerun`, the run.json it re-makes. Empty outside a CLI
# command: artifacts then record sys.argv.
_INVOCATION: dict[str, Any] = {}


def set_invocation(
    argv: list[str] | None = None,
    config_file: dict[str, Any] | None = None,
    rerun_of: dict[str, Any] | None = None,
) -> None:
    """Record the command being run (`argv`: program name first), the config file it read, the
    record it re-runs; `set_invocation()` with none of them clears all (the command is over)."""
    given = {
        "argv": None if argv is None else list(argv),
        "config_file": config_file,
        "rerun_of": rerun_of,
    }
    if all(v is None for v in given.values()):
        _INVOCATION.clear()
    _INVOCATION.update({k: v for k, v in given.items() if v is not None})


def recorded_command(argv: list[str] | None = None, cwd: str | os.PathLike | None = None) -> str:
    """The command line an artifact records: the program's name and its arguments, with paths
    under the working directory relative to it (`relative_to_cwd`), so that a record reads
    the same on another machine and its command reruns from the same directory there.
    Arguments with spaces or shell characters are quoted (`shlex.split` reads it back)."""
    argv = _INVOCATION.get("argv", sys.argv) if argv is None else argv
    return shlex.join([Path(argv[0]).name] + [relative_to_cwd(a, cwd) for a in argv[1:]])


def recorded_config_file() -> dict[str, Any] | None:
    """The --config-file of the command being run ({path, format, text, options}), or None."""
    return _INVOCATION.get("config_file")


def _invocation_records() -> dict[str, Any]:
    """The metadata keys of the invocation beyond its command: config_file, rerun_of (when set)."""
    return {k: _INVOCATION[k] for k in ("config_file", "rerun_of") if k in _INVOCATION}


def make_metadata(
    kind: str,
    task_name: str,
    task_spec: dict[str, Any],
    *,
    seeds: Any = None,
    parents: list[dict[str, Any]] | None = None,
    **extra: Any,
) -> dict[str, Any]:
    """The metadata block every artifact carries (JSON-serialisable)."""
    return {
        "kind": kind,
        "task": task_name,
        "task_spec": task_spec,
        "task_config": task_spec.get("config", {}),
        "seeds": seeds,
        "parents": parents or [],
        "code_version": code_version(),
        "packages": package_versions(),
        "machine": machine_info(),
        "command": recorded_command(),
        **_invocation_records(),
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        **extra,
    }


def parent_record(path: str | os.PathLike, kind: str) -> dict[str, Any]:
    """How an artifact names one of its inputs: path, kind and content hash."""
    return {"path": str(path), "kind": kind, "sha256": file_sha256(path)}


def save_checkpoint(
    path: str | os.PathLike, metadata: dict[str, Any], state: dict[str, Any]
) -> None:
    """Atomically write a checkpoint (temp file + rename; `core.writes.atomic_output`).

    torch.save is given a file object, not a path: torch's own file writer reports a full
    disk as "[enforce fail at inline_container.cc:672] ... unexpected pos" without errno,
    while Python's write raises OSError(ENOSPC); `_Writes` keeps that error so that a full
    disk is `DiskFullError` (one line naming `path`) on every torch version.
    """
    import torch

    json.dumps(metadata)  # fail early on non-serialisable metadata
    with atomic_output(path) as tmp, open(tmp, "wb") as f:
        writes = _Writes(f)
        try:
            torch.save(
                {
                    "format": "mbrl-tools/checkpoint",
                    "format_version": 1,
                    "metadata": metadata,
                    "state": state,
                },
                writes,
            )
        except RuntimeError:
            if writes.error is not None:
                raise writes.error from None
            raise


class _Writes:
    """A binary file for torch.save that keeps the first OSError its writes raised."""

    def __init__(self, file: Any):
        self._file = file
        self.error: OSError | None = None

    def write(self, data: Any) -> int:
        try:
            return self._file.write(data)
        except OSError as exc:
            self.error = self.error or exc
            raise

    def flush(self) -> None:
        try:
            self._file.flush()
        except OSError as exc:
            self.error = self.error or exc
            raise


def load_checkpoint(path: str | os.PathLike, kind: str | None = None) -> dict[str, Any]:
    """Read a checkpoint written by `save_checkpoint`; refuse other files with a reason."""
    import torch

    path = Path(resolve_builtin(path))  # builtin:NAME, a shipped checkpoint (core/builtin.py)
    if not path.exists():
        raise MbrlError(f"{path}: no such checkpoint")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # noqa: BLE001 - any unreadable file gets one line
        raise MbrlError(
            f"{path}: not a readable mbrl-tools checkpoint ({type(exc).__name__})"
        ) from None
    if not isinstance(blob, dict) or blob.get("format") != "mbrl-tools/checkpoint":
        raise MbrlError(f"{path}: not an mbrl-tools checkpoint")
    if not isinstance(blob.get("metadata"), dict) or not isinstance(blob.get("state"), dict):
        raise MbrlError(f"{path}: damaged mbrl-tools checkpoint (no metadata or state)")
    found = blob["metadata"].get("kind")
    if kind is not None and found != kind:
        raise MbrlError(f"{path}: is a {found!r} checkpoint, expected {kind!r}")
    bad = _nonfinite_tensor(blob["state"])
    if bad is not None:
        raise MbrlError(f"{path}: damaged checkpoint, non-finite values in {bad}")
    return blob


def _nonfinite_tensor(state: Any, prefix: str = "state") -> str | None:
    """The key path of the first floating tensor in `state` holding NaN or inf (None if all finite)."""
    import torch

    if isinstance(state, torch.Tensor):
        if state.is_floating_point() and not bool(torch.isfinite(state).all()):
            return prefix
        return None
    if isinstance(state, dict):
        items = state.items()
    elif isinstance(state, (list, tuple)):
        items = enumerate(state)
    else:
        return None
    for key, value in items:
        found = _nonfinite_tensor(value, f"{prefix}/{key}")
        if found is not None:
            return found
    return None


def state_mismatch(expected: Any, found: Any, prefix: str = "state") -> str | None:
    """The first way `found` (a loaded state) does not fit `expected` (the same structure
    built fresh), as "missing key K", "unexpected key K" or "K has shape [..], expected [..]"
    with K's full key path; None when every key and tensor shape fits.

    For a one-line refusal that names the key instead of torch's cut-off "Error(s) in
    loading state_dict". An empty dict in `expected` (a fresh optimiser's state) fits
    anything; only dict keys and tensor shapes and dtypes are compared, not values."""
    import torch

    if isinstance(expected, torch.Tensor) or isinstance(found, torch.Tensor):
        if not (isinstance(expected, torch.Tensor) and isinstance(found, torch.Tensor)):
            return f"{prefix} is {type(found).__name__}, expected {type(expected).__name__}"
        if tuple(expected.shape) != tuple(found.shape):
            return f"{prefix} has shape {list(found.shape)}, expected {list(expected.shape)}"
        if expected.dtype != found.dtype:
            return f"{prefix} is {found.dtype}, expected {expected.dtype}"
        return None
    if isinstance(expected, dict) and expected:
        if not isinstance(found, dict):
            return f"{prefix} is {type(found).__name__}, expected a dict"
        missing = [k for k in expected if k not in found]
        if missing:
            return f"missing key {prefix}/{missing[0]}" + (
                f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
            )
        extra = [k for k in found if k not in expected]
        if extra:
            return f"unexpected key {prefix}/{extra[0]}" + (
                f" (and {len(extra) - 1} more)" if len(extra) > 1 else ""
            )
        for key, value in expected.items():
            problem = state_mismatch(value, found[key], f"{prefix}/{key}")
            if problem is not None:
                return problem
    return None
