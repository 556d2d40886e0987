"""`RunDirectory`: the files of one run directory, and the rules for starting, resuming and deleting it.

A run directory holds `files` (what every run writes: run.json, the resume checkpoint,
the episode log, metrics.jsonl, ...) and maybe `extras` (what some runs write; a
`snapshots/` folder). The rules, the same for every stage that writes one:
  - one writer: `lock()` is the directory's `OutputLock`, held from the first look at it
    to the end of the run, so a second run on it is refused in one line;
  - a fresh run is refused on an existing directory unless --force, and --force deletes
    only a run's own files (anything else there is refused, and nothing is deleted until
    every check has passed: `start` does it);
  - `--resume` checks run.json (same task, variant and config, except the keys that may
    change; a key naming a file matches when it names the same file, see `same_file`) and
    returns the checkpoint; a run killed before its first checkpoint (no
    episode logged yet) starts again in place; a missing or unreadable checkpoint beside
    logged episodes is refused (the data is never deleted unasked);
  - run.json is written atomically, and every resume appends a record to its "resumes".
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import shutil
from pathlib import Path
from typing import Any, Iterable

from mbrl_tools.core.artifacts import file_sha256, load_checkpoint, machine_info, recorded_command
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.outputs import OutputLock, atomic_write_text, dumps_json
from mbrl_tools.data.logs import LogFile
from mbrl_tools.envs import task_files
from mbrl_tools.runs.metrics import FILE as METRICS_FILE
from mbrl_tools.runs.metrics import MetricsLog, read_metrics


def write_json_atomic(path: Path, data: Any) -> None:
    """`data` as JSON (non-finite numbers as null) written atomically (`core.outputs`)."""
    atomic_write_text(path, dumps_json(data) + "\n")


def same_file(recorded: Any, given: Any, recorded_sha256: str | None = None) -> bool:
    """Whether a file option `given` now names the file `recorded` (run.json's value) named.

    With `recorded_sha256` (what the run recorded when it read the file): equal content, the
    given file's sha256 against it, whatever the paths (a run moved to another checkout, or
    resumed with a copy, still matches after the recorded path is gone; a file rewritten at
    the recorded path does not). Without one: equal values, or equal resolved paths (a
    relative and an absolute path to one file), or else the given file's content against the
    file at the recorded path as it is now. Anything unreadable does not match."""
    if recorded_sha256 is not None and isinstance(given, str):
        try:
            return file_sha256(given) == recorded_sha256
        except (OSError, RuntimeError):  # missing, unreadable, a directory, a symlink loop
            return False
    if recorded == given:
        return True
    if not isinstance(recorded, str) or not isinstance(given, str):
        return False  # one of them names no file
    try:
        if Path(recorded).resolve() == Path(given).resolve():
            return True
        if recorded_sha256 is None:
            recorded_sha256 = file_sha256(recorded)
        return file_sha256(given) == recorded_sha256
    except (OSError, RuntimeError):  # missing, unreadable, a symlink loop
        return False


def _with_hashes(options: dict[str, Any], run: dict[str, Any]) -> dict[str, Any]:
    """Task options as given, with the content hashes of their files that the run's
    task_config (the task's own record of them, `envs.task_files.record`) holds."""
    recorded = run.get("task_config") if isinstance(run.get("task_config"), dict) else {}
    hashes = {
        key + task_files.HASH_SUFFIX: recorded[key + task_files.HASH_SUFFIX]
        for key in task_files.FILE_OPTIONS
        if key in options and isinstance(recorded.get(key + task_files.HASH_SUFFIX), str)
    }
    return {**options, **hashes}


class RunDirectory:
    """One run directory: its paths and the checks of the module docstring.

    `files`: what every run writes (their names must include run.json, `checkpoint`,
    `log` and metrics.jsonl); `extras`: what some runs write (also deleted by --force);
    `prepared`: files a calling stage already wrote into a fresh directory (transfer's
    adapted model), not a reason to refuse it and never deleted."""

    def __init__(
        self,
        path: str | os.PathLike,
        files: Iterable[str],
        extras: Iterable[str] = (),
        prepared: Iterable[str] = (),
        checkpoint: str = "agent.pt",
        log: str = "episodes.h5",
        checkpoint_kind: str = "agent",
    ):
        self.path = Path(path)
        self.files, self.extras, self.prepared = tuple(files), tuple(extras), tuple(prepared)
        self.checkpoint, self.log, self.checkpoint_kind = checkpoint, log, checkpoint_kind
        self.paths = {name: self.path / name for name in self.files + self.extras}

    def __truediv__(self, name: str) -> Path:
        return self.path / name

    def lock(self) -> OutputLock:
        """The one-writer lock of this directory (`core.outputs.OutputLock`)."""
        return OutputLock(self.path)

    # ------------------------------------------------------------------ reading

    def run_json(self) -> dict[str, Any]:
        path = self.path / "run.json"
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise MbrlError(f"{path}: unreadable ({exc})") from None

    def recorded_option(self, key: str) -> Any:
        """The value `key` has in run.json's config, or None (no run yet, unreadable, or a run
        from before the option existed; `check` reports a broken run.json)."""
        try:
            return json.loads((self.path / "run.json").read_text())["config"].get(key)
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            return None

    def metrics(self, kind: str | None = None) -> list[dict[str, Any]]:
        """The records of metrics.jsonl (`runs.metrics.read_metrics`)."""
        return list(read_metrics(self.path / METRICS_FILE, kind))

    def logged_episodes(self) -> str:
        """How many complete episodes the log holds, in words ("0 episodes" also when absent)."""
        path = self.path / self.log
        if not os.path.lexists(path):
            return "0 episodes"
        try:
            return f"{len(LogFile(path))} episodes"
        except Exception:  # noqa: BLE001 - a log cut short or damaged: still not ours to delete
            return f"an unreadable log ({path.stat().st_size if path.exists() else 0} bytes)"

    def contents(self) -> str:
        return (
            ", ".join(sorted(p.name for p in self.path.iterdir()))
            if self.path.is_dir()
            else "nothing"
        )

    # ------------------------------------------------------------------ checks

    def check(
        self,
        resume: bool,
        force: bool,
        task: str,
        variant: str,
        config: dict[str, Any],
        resumable: Iterable[str],
        file_keys: Iterable[str] = (),
        task_config_key: str | None = None,
    ) -> dict[str, Any] | None:
        """The checkpoint to resume from (None: a fresh run; {}: a run killed before its first
        checkpoint, to start again in place), after checking it fits `task`, `variant` and
        `config` (run.json's config; keys in `resumable`, and keys run.json lacks, may differ;
        keys in `file_keys` name files and match by `same_file`, with the sha256 run.json's
        parents recorded for the path; `task_config_key` holds the task options given, whose
        files (a pose library) match by content as `envs.task_files.config_differences` says,
        with the hashes run.json's task_config recorded)."""
        if resume and force:
            raise MbrlError(
                "--resume and --force exclude each other: --resume continues the run in --out, "
                "--force deletes it and starts over"
            )
        if not resume:
            if self.path.exists() and not (
                self.path.is_dir()
                and self.prepared
                and {p.name for p in self.path.iterdir()} <= set(self.prepared)
            ):
                if not force:
                    raise MbrlError(
                        f"{self.path} exists; pass --resume to continue it, --force to delete it and "
                        "start over, or choose another --out"
                    )
                self._entries()  # refuses, now, a directory that is not only a run
            return None
        if not (self.path / "run.json").exists():
            raise MbrlError(f"{self.path}: nothing to resume (no run.json)")
        old = self.run_json()
        if old.get("task") != task:
            raise MbrlError(
                f"{self.path}: cannot resume, it is a run of task {old.get('task')!r}, not {task!r}"
            )
        if old.get("variant") != variant:
            raise MbrlError(
                f"{self.path}: cannot resume, it is a run of variant {old.get('variant')!r}, "
                f"not {variant!r}"
            )
        resumable, file_keys = set(resumable), set(file_keys)
        hashes = {
            p.get("path"): p.get("sha256") for p in old.get("parents") or [] if isinstance(p, dict)
        }
        for key, value in config.items():
            if key in resumable or key not in old["config"]:  # (runs from before a key existed)
                continue
            recorded = old["config"].get(key)
            if key in file_keys:
                if not same_file(recorded, value, hashes.get(recorded)):
                    raise MbrlError(
                        f"{self.path}: cannot resume with {key}={value!r}; the run used "
                        f"{recorded!r}, and that is not the same file"
                    )
            elif key == task_config_key and isinstance(recorded, dict):
                if task_files.config_differences(_with_hashes(recorded, old), value):
                    raise MbrlError(
                        f"{self.path}: cannot resume with {key}={value!r}; the run used {recorded!r}"
                    )
            elif recorded != value:
                raise MbrlError(
                    f"{self.path}: cannot resume with {key}={value!r}; the run used {recorded!r}"
                )
        agent = self.path / self.checkpoint
        if not os.path.lexists(agent):
            logged = self.logged_episodes()
            if logged == "0 episodes":
                return {}  # killed before its first checkpoint: start it again in place
            raise MbrlError(
                f"{self.path}: cannot resume, {self.checkpoint} is missing but {self.log} holds "
                f"{logged} (also there: {self.contents()}); starting over would delete them: restore "
                f"{self.checkpoint}, or pass --force instead of --resume to delete the run and start "
                "over"
            )
        try:
            return load_checkpoint(agent, self.checkpoint_kind)
        except MbrlError as exc:  # unreadable, damaged, a broken link: the run's state is not there
            reason = (
                str(exc) if agent.exists() else f"{agent}: a broken symlink (or a symlink loop)"
            )
            raise MbrlError(
                f"{reason}; {self.path} cannot be resumed without it (also there: {self.contents()}): "
                f"restore {self.checkpoint}, or pass --force instead of --resume to delete the run and "
                "start over"
            ) from None

    def _entries(self) -> list[Path]:
        """What --force deletes (files, extras, temporaries); refuses a directory that holds
        anything else (it is not only a run)."""
        if not self.path.is_dir():
            raise MbrlError(
                f"--out {self.path} is a file, not a run directory; --force deletes only runs"
            )
        known = set(self.files) | set(self.extras) | set(self.prepared)
        entries = list(self.path.iterdir())
        foreign = sorted(
            p.name for p in entries if p.name not in known and not p.name.endswith(".tmp")
        )
        if foreign:
            raise MbrlError(
                f"{self.path}: holds {', '.join(foreign[:5])}, which no run writes; --force deletes "
                "only a run's own files: remove the directory yourself or choose another --out"
            )
        return [p for p in entries if p.name not in self.prepared]

    # ------------------------------------------------------------------ writing

    def start(
        self, run_metadata: dict[str, Any], force: bool, stale: Iterable[str] = ()
    ) -> MetricsLog:
        """A fresh run: delete the old one (`force`, after every check), make the directory,
        remove `stale` files (a run restarted before its first checkpoint), write run.json;
        returns the emptied metrics log."""
        if force and self.path.is_dir():
            for p in self._entries():
                if p.is_dir() and not p.is_symlink():
                    shutil.rmtree(p)
                else:
                    p.unlink()
        self.path.mkdir(parents=True, exist_ok=True)
        for name in stale:
            (self.path / name).unlink(missing_ok=True)
        write_json_atomic(self.path / "run.json", {**run_metadata, "resumes": []})
        return MetricsLog(self.path / METRICS_FILE)

    def resumed(self, metrics_lines: int, record: dict[str, Any]) -> MetricsLog:
        """A resume: metrics.jsonl cut back to the checkpoint's `metrics_lines`, and a record
        (`record` plus the command, time and machine) appended to run.json's "resumes"."""
        metrics = MetricsLog(self.path / METRICS_FILE, keep_lines=metrics_lines)
        run = json.loads((self.path / "run.json").read_text())
        run.setdefault("resumes", []).append(
            {
                **{k: record[k] for k in ("env_steps", "learner_steps") if k in record},
                "command": recorded_command(),
                "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                "machine": machine_info(),
                **{k: v for k, v in record.items() if k not in ("env_steps", "learner_steps")},
            }
        )
        write_json_atomic(self.path / "run.json", run)
        return metrics
