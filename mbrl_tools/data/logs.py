"""HDF5 trajectory logs (h5py): one file per collection run, one group per episode.

Layout (documented for users in datasets/README.md):

    /                      attrs: schema="mbrl-tools/log", schema_version, metadata (JSON)
    /episodes/000007/      attrs: index, seed, length, return, terminated, complete, info (JSON)
        observations/<group>   [T+1, *shape] float32
        actions                [T, nu] float32
        rewards, discounts, log_probs  [T] float32
        physics_states         [T+1, nstate] float64 (mjSTATE_FULLPHYSICS)
        task_states            [T+1, ntask] float64

Each episode is written whole and the file closed (hence flushed) before the next one,
so a crash or a kill loses at most the episode in flight; a group without
`complete=True` is ignored by the reader and replaced on `--resume`.

`load_episodes` is the one way stages read the episodes of several logs: it checks each
log against the spec the episodes are for and keeps each episode's file position.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from dataclasses import dataclass
from typing import Any, Iterator, Literal, Sequence

import h5py
import numpy as np

from mbrl_tools.data.episode import STATE_FIELDS, STEP_FIELDS, Episode
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.core.errors import MbrlError

SCHEMA = "mbrl-tools/log"
SCHEMA_VERSION = 1
_EPISODES = "episodes"


LOCK_WAIT_S = 10.0  # how long to wait for another process's HDF5 file lock


def _open(path: Path, mode: str) -> h5py.File:
    """Open a log; waits up to LOCK_WAIT_S while another process holds the file's lock.

    HDF5 locks a file while it is open: a reader (`mbrl data info`, a test polling a log)
    holds a shared lock that makes a writer's open fail, and a writer's lock makes readers
    fail. Both sides open the file only briefly, so waiting is enough and a collection is
    never stopped by someone reading its log.
    """
    if mode != "r" and path.exists() and not h5py.is_hdf5(path):  # h5py's r+ would format a 0-byte file
        raise MbrlError(f"{path}: not an HDF5 file ({path.stat().st_size} bytes); refusing to write into it")
    deadline = time.monotonic() + LOCK_WAIT_S
    while True:
        try:
            return h5py.File(path, mode)
        except FileNotFoundError:
            raise MbrlError(f"{path}: no such file") from None
        except OSError as exc:
            if "unable to lock file" not in str(exc).lower():
                reason = str(exc).split("(")[0].strip().rstrip(",") or type(exc).__name__
                raise MbrlError(f"{path}: not a readable HDF5 file, or damaged/truncated ({reason})") from None
            if time.monotonic() > deadline:
                raise MbrlError(f"{path}: another process has held it open for {LOCK_WAIT_S:.0f} s; "
                                "try again when it is done") from None
            time.sleep(0.05)


def _check_schema(path: Path, f: h5py.File) -> dict[str, Any]:
    schema = f.attrs.get("schema")
    if schema is None:
        raise MbrlError(f"{path}: HDF5 file is not an mbrl-tools log (no 'schema' attribute; "
                        f"top-level keys: {sorted(f.keys())[:5]})")
    if schema != SCHEMA:
        raise MbrlError(f"{path}: schema {schema!r} is not {SCHEMA!r}")
    version = int(f.attrs.get("schema_version", -1))
    if version != SCHEMA_VERSION:
        raise MbrlError(f"{path}: log schema version {version}, this code reads version {SCHEMA_VERSION}")
    try:
        metadata = json.loads(f.attrs["metadata"])
        TaskSpec.from_json(metadata["task_spec"])
    except (KeyError, TypeError, ValueError) as exc:
        raise MbrlError(f"{path}: log metadata is missing or malformed ({exc})") from None
    if _EPISODES not in f:
        raise MbrlError(f"{path}: log has no '{_EPISODES}' group")
    return metadata


def _check_finite(episode: Episode) -> None:
    """Raise ValueError naming the first dataset that holds NaN or inf (one pass per dataset)."""
    arrays = {f"observations/{k}": v for k, v in episode.observations.items()}
    arrays.update({key: getattr(episode, key) for key in STEP_FIELDS + STATE_FIELDS})
    for key, value in arrays.items():
        finite = np.isfinite(value)
        if not finite.all():
            bad = np.argwhere(~finite)[0]
            raise ValueError(f"{key} holds {int((~finite).sum())} non-finite value(s), the first at step {int(bad[0])}")


_DTYPES = {**{k: np.float32 for k in STEP_FIELDS}, **{k: np.float64 for k in STATE_FIELDS}}


def _check_spec(episode: Episode, spec: TaskSpec, groups: Sequence[str]) -> None:
    """Raise ValueError naming the first array of `episode` whose per-step shape or dtype is not
    what the log's own spec says (what its writer wrote): a reader would otherwise fail later,
    far from the cause, or train on columns of another meaning."""
    t = episode.length
    shapes = {g.name: tuple(g.shape) for g in spec.observation_groups}
    want: dict[str, tuple[str, tuple[int, ...], Any]] = {
        name: (f"observation group {name}", (t + 1, *shapes[name]), np.float32) for name in groups if name in shapes}
    want.update({"actions": ("actions", (t, *spec.action_shape), _DTYPES["actions"]),
                 "physics_states": ("physics_states", (t + 1, spec.physics_state_size), _DTYPES["physics_states"]),
                 "task_states": ("task_states", (t + 1, spec.task_state_size), _DTYPES["task_states"])})
    want.update({k: (k, (t,), _DTYPES[k]) for k in ("rewards", "discounts", "log_probs")})
    for key, (label, shape, dtype) in want.items():
        value = episode.observations.get(key) if label.startswith("observation") else getattr(episode, key)
        if value is None:
            raise ValueError(f"it has no {label}")
        if tuple(value.shape) != shape:
            raise ValueError(f"{label} has shape {list(value.shape)}, the log's spec says {list(shape)}")
        if value.dtype != dtype:
            raise ValueError(f"{label} is {value.dtype}, the log's spec says {np.dtype(dtype)}")


class LogWriter:
    """Appends finished episodes to a log file, creating it or resuming it."""

    def __init__(self, path: str | os.PathLike, metadata: dict[str, Any], resume: bool = False):
        self.path = Path(path)
        if self.path.exists() and not resume:
            raise MbrlError(f"{self.path} exists; pass --resume to continue it or choose another --out")
        if self.path.exists():
            with _open(self.path, "r+") as f:  # r+: never re-create a file that is not a log
                existing = _check_schema(self.path, f)
                for key in ("task", "task_config"):
                    if existing.get(key) != metadata.get(key):
                        raise MbrlError(f"{self.path}: cannot resume, its {key} is {existing.get(key)!r}, "
                                        f"this run's is {metadata.get(key)!r}")
                for name in list(f[_EPISODES]):
                    if not f[_EPISODES][name].attrs.get("complete", False):
                        del f[_EPISODES][name]  # the episode that was in flight
                self.metadata = existing
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with h5py.File(self.path, "w") as f:
                f.attrs["schema"] = SCHEMA
                f.attrs["schema_version"] = SCHEMA_VERSION
                f.attrs["metadata"] = json.dumps(metadata)
                f.create_group(_EPISODES)
            self.metadata = metadata

    def completed_indices(self) -> set[int]:
        with _open(self.path, "r") as f:
            return {int(g.attrs["index"]) for g in f[_EPISODES].values() if g.attrs.get("complete", False)}

    def remove(self, indices: set[int] | list[int]) -> None:
        """Delete episodes by index (a resumed agent run drops those written after its checkpoint)."""
        if not indices:
            return
        with _open(self.path, "a") as f:
            for index in indices:
                name = f"{int(index):06d}"
                if name in f[_EPISODES]:
                    del f[_EPISODES][name]

    def write(self, episode: Episode) -> None:
        episode.validate()
        try:
            self._write(episode)
        except (OSError, RuntimeError) as exc:  # e.g. ENOSPC: the disk is full
            kept = len(self.completed_indices_or_empty())
            raise MbrlError(f"{self.path}: could not write episode {episode.index} ({' '.join(str(exc).split())[:120]}); "
                            f"the {kept} finished episodes are kept: free space and rerun with --resume") from None

    def completed_indices_or_empty(self) -> set[int]:
        try:
            return self.completed_indices()
        except (MbrlError, OSError, RuntimeError):
            return set()

    def _write(self, episode: Episode) -> None:
        with _open(self.path, "a") as f:
            name = f"{episode.index:06d}"
            if name in f[_EPISODES]:
                del f[_EPISODES][name]
            group = f[_EPISODES].create_group(name)
            obs = group.create_group("observations")
            for key, value in episode.observations.items():
                obs.create_dataset(key, data=np.asarray(value, dtype=np.float32))
            for key in STEP_FIELDS:
                group.create_dataset(key, data=np.asarray(getattr(episode, key), dtype=np.float32))
            for key in STATE_FIELDS:
                group.create_dataset(key, data=np.asarray(getattr(episode, key), dtype=np.float64))
            group.attrs.update({
                "index": episode.index, "seed": episode.seed, "length": episode.length,
                "return": episode.episode_return, "terminated": episode.terminated,
                "info": json.dumps(episode.info),
            })
            group.attrs["complete"] = True  # last: marks the group as whole


class LogFile:
    """Read-only view of a log: validated metadata, spec and episodes."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        with _open(self.path, "r") as f:
            self.metadata = _check_schema(self.path, f)
            self._names = sorted(n for n, g in f[_EPISODES].items() if g.attrs.get("complete", False))
            self._attrs = [dict(f[_EPISODES][n].attrs) for n in self._names]
        self.spec = TaskSpec.from_json(self.metadata["task_spec"])

    @property
    def task(self) -> str:
        return self.metadata["task"]

    def __len__(self) -> int:
        return len(self._names)

    def episode(self, position: int, groups: Sequence[str] | None = None) -> Episode:
        """One complete episode; `groups`: the observation groups to read (default: all of the spec's)."""
        name = self._names[position]
        names = [g.name for g in self.spec.observation_groups] if groups is None else list(groups)
        with _open(self.path, "r") as f:
            group = f[_EPISODES][name]
            try:
                observations = {g: group["observations"][g][()] for g in names}
                arrays = {key: group[key][()] for key in STEP_FIELDS + STATE_FIELDS}
            except KeyError as exc:
                raise MbrlError(f"{self.path}: episode {name} is missing a field ({exc})") from None
            attrs = group.attrs
            attrs_length = attrs.get("length", -1)
            episode = Episode(index=int(attrs["index"]), seed=int(attrs["seed"]), observations=observations,
                              info=json.loads(attrs.get("info", "{}")), **arrays)
        try:
            episode.validate()
            _check_spec(episode, self.spec, names)
            if int(attrs_length) != episode.length:
                raise ValueError(f"it has {episode.length} steps, its header says {int(attrs_length)}")
            _check_finite(episode)
        except ValueError as exc:
            raise MbrlError(f"{self.path}: episode {name} is damaged: {exc}") from None
        return episode

    def integrity(self) -> list[dict[str, Any]]:
        """Every problem of every complete episode (missing dataset, lengths, non-finite values)."""
        problems = []
        for position, name in enumerate(self._names):
            try:
                self.episode(position)
            except MbrlError as exc:
                problems.append({"episode": name, "problem": str(exc).split(f"episode {name} ", 1)[-1]})
        return problems

    def episodes(self, groups: Sequence[str] | None = None) -> Iterator[Episode]:
        for position in range(len(self)):
            yield self.episode(position, groups)

    def summary(self) -> dict[str, Any]:
        """Episode count, steps, return statistics, spec: what `mbrl data info` prints."""
        returns = np.array([a["return"] for a in self._attrs], dtype=np.float64)
        lengths = np.array([a["length"] for a in self._attrs], dtype=np.int64)
        infos = [json.loads(a.get("info", "{}")) for a in self._attrs]
        # per-episode numbers: counts read as totals, rates (planner_share, plan_ms) as means;
        # NaN (e.g. plan_ms of an episode without a planner step) is left out of both
        info_values: dict[str, list[float]] = {}
        for info in infos:
            for key, value in info.items():
                if isinstance(value, (int, float)) and not isinstance(value, bool):
                    info_values.setdefault(key, []).append(value)
        info_totals = {key: float(np.nansum(v)) if any(map(math.isfinite, v)) else float("nan")
                       for key, v in info_values.items()}
        info_means = {key: float(np.nanmean(v)) if any(map(math.isfinite, v)) else float("nan")
                      for key, v in info_values.items()}
        with _open(self.path, "r") as f:
            fields = sorted(f[_EPISODES][self._names[0]].keys()) if self._names else []
            state_size = f[_EPISODES][self._names[0]]["physics_states"].shape[1] if self._names else 0
        n = len(returns)
        return {
            "path": str(self.path),
            "task": self.task,
            "episodes": n,
            "steps": int(lengths.sum()),
            "episode_lengths": {"min": int(lengths.min()) if n else 0, "max": int(lengths.max()) if n else 0},
            "terminated_episodes": int(sum(bool(a["terminated"]) for a in self._attrs)),
            "return": {
                "mean": float(returns.mean()) if n else None,
                "std": float(returns.std()) if n else None,
                "stderr": float(returns.std(ddof=1) / np.sqrt(n)) if n > 1 else None,
                "min": float(returns.min()) if n else None,
                "max": float(returns.max()) if n else None,
            },
            "info_totals": info_totals,
            "info_means": info_means,
            "fields": fields,
            "physics_state_size": int(state_size),
            "has_log_probs": "log_probs" in fields,
            "spec": self.metadata["task_spec"],
            "policy": self.metadata.get("policy"),
            "seed": self.metadata.get("seeds"),
            "parents": self.metadata.get("parents", []),
            "transfer": self.metadata.get("transfer"),  # a `mbrl transfer` run's log: its sources
            "schema_version": SCHEMA_VERSION,
        }


@dataclass
class LoadedLogs:
    """The complete episodes of several logs, in file order, with the file each came from."""

    spec: TaskSpec  # the spec the episodes were checked against (the first log's when none was given)
    paths: list[Path]
    episodes: list[Episode]
    files: list[int]  # files[i]: position in `paths` of the log that episodes[i] came from

    def ids(self, episodes: Sequence[Episode] | None = None) -> list[list[int]]:
        """[file position, episode index] of `episodes` (default: all), how checkpoints name episodes."""
        file_of = {id(e): f for e, f in zip(self.episodes, self.files)}
        return [[file_of[id(e)], int(e.index)] for e in (self.episodes if episodes is None else episodes)]


def load_episodes(paths: Sequence[str | os.PathLike], spec: TaskSpec | None = None,
                  groups: Literal["all", "proprioceptive"] = "all", purpose: str | None = None) -> LoadedLogs:
    """Every complete episode of `paths`, in order, after checking each log fits `spec`.

    `groups="proprioceptive"` checks (and reads) only the proprioceptive groups and the
    actions, so logs of any task of one embodiment fit. Without `spec` every log must fit
    the first. `purpose` names what the episodes are for in errors (default: the task).
    Refused, in one line naming the file: no paths, the same file twice, a log that does
    not fit, no complete episode at all.
    """
    if not paths:
        raise MbrlError("no log files given")
    proprio_only = groups == "proprioceptive"
    if groups not in ("all", "proprioceptive"):
        raise MbrlError(f"groups must be 'all' or 'proprioceptive', got {groups!r}")
    seen: dict[Any, str] = {}
    for path in paths:
        try:  # one file by any name: the same path, a symlink or a hard link
            st = os.stat(path)
            key: Any = (st.st_dev, st.st_ino)
        except OSError:
            key = Path(path).resolve()
        if key in seen:
            raise MbrlError(f"{path}: given twice (as {seen[key]} too); each log may be read once")
        seen[key] = str(path)
    logs = [LogFile(path) for path in paths]
    spec = logs[0].spec if spec is None else spec
    target = purpose or f"task {spec.name!r}"
    read = [g.name for g in spec.proprio_groups] if proprio_only else None  # None: all of the log's
    episodes: list[Episode] = []
    files: list[int] = []
    for i, log in enumerate(logs):
        errors = spec.compatibility_errors(log.spec, proprio_only=proprio_only)
        if errors:
            raise MbrlError(f"{log.path}: log of task {log.task!r} does not fit {target}: {'; '.join(errors)}")
        for episode in log.episodes(read):
            episodes.append(episode)
            files.append(i)
    if not episodes:
        raise MbrlError(f"no complete episodes in {', '.join(map(str, paths))}")
    return LoadedLogs(spec, [Path(p) for p in paths], episodes, files)
