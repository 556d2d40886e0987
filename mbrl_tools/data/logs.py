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
from contextlib import contextmanager
from pathlib import Path
from dataclasses import dataclass
from typing import Any, Iterator, Literal, Sequence

import h5py
import numpy as np

from mbrl_tools.data.episode import STATE_FIELDS, STEP_FIELDS, Episode
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.writes import DiskFullError, unique_temp, writing
from mbrl_tools.data.journal import JournaledFile, UndoneView, journal_path, undo
from mbrl_tools.envs.task_files import config_differences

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
    if (
        mode != "r" and path.exists() and not h5py.is_hdf5(path)
    ):  # h5py's r+ would format a 0-byte file
        raise MbrlError(
            f"{path}: not an HDF5 file ({path.stat().st_size} bytes); refusing to write into it"
        )
    deadline = time.monotonic() + LOCK_WAIT_S
    while True:
        try:
            if mode == "r" and journal_path(path).exists():
                cut = _open_cut(path)
                if cut is not None:
                    return cut
            return h5py.File(path, mode)
        except BlockingIOError:  # the writer of a journaled append holds the file
            if time.monotonic() > deadline:
                raise MbrlError(
                    f"{path}: another process has held it open for {LOCK_WAIT_S:.0f} s; "
                    "try again when it is done"
                ) from None
            time.sleep(0.05)
        except FileNotFoundError:
            raise MbrlError(f"{path}: no such file") from None
        except OSError as exc:
            if "unable to lock file" not in str(exc).lower():
                reason = str(exc).split("(")[0].strip().rstrip(",") or type(exc).__name__
                raise MbrlError(
                    f"{path}: not a readable HDF5 file, or damaged/truncated ({reason})"
                ) from None
            if time.monotonic() > deadline:
                raise MbrlError(
                    f"{path}: another process has held it open for {LOCK_WAIT_S:.0f} s; "
                    "try again when it is done"
                ) from None
            time.sleep(0.05)


def _open_cut(path: Path) -> h5py.File | None:
    """A log with an undo journal beside it, read as it was before its last append, or None
    when that append finished meanwhile. While the append is live its writer holds the
    file's lock (BlockingIOError: the caller waits); once the lock is free a journal still
    there means the writer was cut off, and only a resuming writer may repair the file."""
    try:
        view = UndoneView(path)
    except FileNotFoundError:  # the journal went with the append it guarded
        return None
    try:
        f = h5py.File(view, "r")
    except BaseException:
        view.close()
        raise
    f._mbrl_view = view  # type: ignore[attr-defined]  # the file object lives as long as the h5py file
    return f


def _check_schema(path: Path, f: h5py.File) -> dict[str, Any]:
    schema = f.attrs.get("schema")
    if schema is None:
        raise MbrlError(
            f"{path}: HDF5 file is not an mbrl-tools log (no 'schema' attribute; "
            f"top-level keys: {sorted(f.keys())[:5]})"
        )
    if schema != SCHEMA:
        raise MbrlError(f"{path}: schema {schema!r} is not {SCHEMA!r}")
    version = int(f.attrs.get("schema_version", -1))
    if version != SCHEMA_VERSION:
        raise MbrlError(
            f"{path}: log schema version {version}, this code reads version {SCHEMA_VERSION}"
        )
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
            raise ValueError(
                f"{key} holds {int((~finite).sum())} non-finite value(s), the first at step {int(bad[0])}"
            )


_DTYPES = {**{k: np.float32 for k in STEP_FIELDS}, **{k: np.float64 for k in STATE_FIELDS}}


def _check_spec(episode: Episode, spec: TaskSpec, groups: Sequence[str]) -> None:
    """Raise ValueError naming the first array of `episode` whose per-step shape or dtype is not
    what the log's own spec says (what its writer wrote): a reader would otherwise fail later,
    far from the cause, or train on columns of another meaning."""
    t = episode.length
    shapes = {g.name: tuple(g.shape) for g in spec.observation_groups}
    want: dict[str, tuple[str, tuple[int, ...], Any]] = {
        name: (f"observation group {name}", (t + 1, *shapes[name]), np.float32)
        for name in groups
        if name in shapes
    }
    want.update(
        {
            "actions": ("actions", (t, *spec.action_shape), _DTYPES["actions"]),
            "physics_states": (
                "physics_states",
                (t + 1, spec.physics_state_size),
                _DTYPES["physics_states"],
            ),
            "task_states": ("task_states", (t + 1, spec.task_state_size), _DTYPES["task_states"]),
        }
    )
    want.update({k: (k, (t,), _DTYPES[k]) for k in ("rewards", "discounts", "log_probs")})
    for key, (label, shape, dtype) in want.items():
        value = (
            episode.observations.get(key)
            if label.startswith("observation")
            else getattr(episode, key)
        )
        if value is None:
            raise ValueError(f"it has no {label}")
        if tuple(value.shape) != shape:
            raise ValueError(
                f"{label} has shape {list(value.shape)}, the log's spec says {list(shape)}"
            )
        if value.dtype != dtype:
            raise ValueError(f"{label} is {value.dtype}, the log's spec says {np.dtype(dtype)}")


class LogWriter:
    """Appends finished episodes to a log file, creating it or resuming it.

    Safe against a write cut half-way (a full disk, a quota, a kill): the file is created
    only with its first complete episode (header and episode written to a hidden
    `.F.*.partial` beside it, then renamed), so a run that ends before one leaves no stub
    that a rerun would refuse; every later change goes through an undo journal
    (`data.journal`), so a cut append leaves the log as it was before it, and `resume`
    puts back a log whose last append was cut. A full disk is reported as one line
    (`core.outputs.DiskFullError`) naming the file and what was kept.

    Callers hold the log's `OutputLock` (collect, finetune): then no other process writes
    it, and hidden `.partial` files beside it are leftovers of a killed writer.
    """

    def __init__(self, path: str | os.PathLike, metadata: dict[str, Any], resume: bool = False):
        self.path = Path(path)
        for stale in self.path.parent.glob(
            f".{self.path.name}.*.partial"
        ):  # a writer killed mid-creation
            stale.unlink(missing_ok=True)
        if self.path.exists() and not resume:
            cut = (
                " (its last write was cut; --resume repairs it)"
                if journal_path(self.path).exists()
                else ""
            )
            raise MbrlError(
                f"{self.path} exists{cut}; pass --resume to continue it or choose another --out"
            )
        if not self.path.exists():
            if resume and journal_path(self.path).exists():
                journal_path(self.path).unlink()
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.metadata = metadata  # the file is made with the first episode
            return
        if not h5py.is_hdf5(self.path):  # h5py's r+ would format a 0-byte file
            raise MbrlError(
                f"{self.path}: not an HDF5 file ({self.path.stat().st_size} bytes); "
                "refusing to write into it"
            )
        with writing(self.path):
            try:
                undo(self.path)  # a cut append: back to the log as it was before it
            except ValueError as exc:
                raise MbrlError(str(exc)) from None
        with self._update() as f:
            existing = _check_schema(self.path, f)
            if existing.get("task") != metadata.get("task"):
                raise MbrlError(
                    f"{self.path}: cannot resume, its task is {existing.get('task')!r}, "
                    f"this run's is {metadata.get('task')!r}"
                )
            differ = config_differences(existing.get("task_config"), metadata.get("task_config"))
            if (
                differ
            ):  # pose files compare by content, wherever the checkout that wrote the log was
                raise MbrlError(
                    f"{self.path}: cannot resume, its task_config differs in {', '.join(differ)}: "
                    f"it is {existing.get('task_config')!r}, this run's is "
                    f"{metadata.get('task_config')!r}"
                )
            for name in list(f[_EPISODES]):
                if not f[_EPISODES][name].attrs.get("complete", False):
                    del f[_EPISODES][name]  # the episode that was in flight
            self.metadata = existing

    def completed_indices(self) -> set[int]:
        """Indices of the complete episodes (none before the first is written)."""
        if not self.path.exists():
            return set()
        with _open(self.path, "r") as f:
            return {
                int(g.attrs["index"])
                for g in f[_EPISODES].values()
                if g.attrs.get("complete", False)
            }

    def remove(self, indices: set[int] | list[int]) -> None:
        """Delete episodes by index (a resumed agent run drops those written after its checkpoint)."""
        if not indices or not self.path.exists():
            return
        with self._update() as f:
            for index in indices:
                name = f"{int(index):06d}"
                if name in f[_EPISODES]:
                    del f[_EPISODES][name]

    def write(self, episode: Episode) -> None:
        """Append one finished episode, whole or not at all."""
        episode.validate()
        try:
            if self.path.exists():
                with self._update() as f:
                    self._write(f, episode)
            else:
                self._create(episode)
        except DiskFullError as exc:
            kept = len(self.completed_indices_or_empty())
            raise DiskFullError(
                exc.path,
                exc.reason,
                f"{kept} finished episode{'s' if kept != 1 else ''} kept: free space and rerun "
                + ("with --resume" if kept else "the same command"),
            ) from exc.__cause__
        except (OSError, RuntimeError) as exc:
            kept = len(self.completed_indices_or_empty())
            raise MbrlError(
                f"{self.path}: could not write episode {episode.index} ({' '.join(str(exc).split())[:120]}); "
                f"the {kept} finished episodes are kept: rerun with --resume"
            ) from None

    def completed_indices_or_empty(self) -> set[int]:
        try:
            return self.completed_indices()
        except (MbrlError, OSError, RuntimeError):
            return set()

    def create(self) -> None:
        """Make the file now, with its header and no episode (for a caller that needs the log's
        metadata before any episode); whole or not at all, as every write."""
        if not self.path.exists():
            self._create(None)

    def _create(self, episode: Episode | None) -> None:
        """The log's header and first episode in a hidden file, renamed to the log once whole."""
        with writing(self.path):
            tmp = unique_temp(self.path, ".partial")
            try:
                target = JournaledFile(tmp, journal=False)
                try:
                    with h5py.File(target, "w") as f:
                        f.attrs["schema"] = SCHEMA
                        f.attrs["schema_version"] = SCHEMA_VERSION
                        f.attrs["metadata"] = json.dumps(self.metadata)
                        f.create_group(_EPISODES)
                        if episode is not None:
                            self._write(f, episode)
                finally:
                    target.close()
                if target.error is not None:
                    raise target.error
                os.replace(tmp, self.path)
            finally:
                if os.path.exists(tmp):
                    os.unlink(tmp)

    @contextmanager
    def _update(self) -> Iterator[h5py.File]:
        """The log open for update through its undo journal: whole, or put back as it was."""
        with writing(self.path):
            deadline = time.monotonic() + LOCK_WAIT_S
            while True:
                try:
                    target = JournaledFile(self.path)
                    break
                except BlockingIOError:  # a reader has it open (HDF5's shared lock): it is brief
                    if time.monotonic() > deadline:
                        raise MbrlError(
                            f"{self.path}: another process has held it open for {LOCK_WAIT_S:.0f} s; "
                            "try again when it is done"
                        ) from None
                    time.sleep(0.05)
            try:
                try:
                    with h5py.File(target, "r+") as f:
                        yield f
                except BaseException:
                    if target.error is not None:
                        raise target.error from None
                    raise
                if target.error is not None:
                    raise target.error
                target.commit()
            finally:
                target.close()
                if journal_path(self.path).exists():
                    undo(self.path)

    @staticmethod
    def _write(f: h5py.File, episode: Episode) -> None:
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
        group.attrs.update(
            {
                "index": episode.index,
                "seed": episode.seed,
                "length": episode.length,
                "return": episode.episode_return,
                "terminated": episode.terminated,
                "info": json.dumps(episode.info),
            }
        )
        group.attrs["complete"] = True  # last: marks the group as whole


class LogFile:
    """Read-only view of a log: validated metadata, spec and episodes."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        with _open(self.path, "r") as f:
            self.metadata = _check_schema(self.path, f)
            self._names = sorted(
                n for n, g in f[_EPISODES].items() if g.attrs.get("complete", False)
            )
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
            episode = Episode(
                index=int(attrs["index"]),
                seed=int(attrs["seed"]),
                observations=observations,
                info=json.loads(attrs.get("info", "{}")),
                **arrays,
            )
        try:
            episode.validate()
            _check_spec(episode, self.spec, names)
            if int(attrs_length) != episode.length:
                raise ValueError(
                    f"it has {episode.length} steps, its header says {int(attrs_length)}"
                )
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
                problems.append(
                    {"episode": name, "problem": str(exc).split(f"episode {name} ", 1)[-1]}
                )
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
        info_totals = {
            key: float(np.nansum(v)) if any(map(math.isfinite, v)) else float("nan")
            for key, v in info_values.items()
        }
        info_means = {
            key: float(np.nanmean(v)) if any(map(math.isfinite, v)) else float("nan")
            for key, v in info_values.items()
        }
        with _open(self.path, "r") as f:
            fields = sorted(f[_EPISODES][self._names[0]].keys()) if self._names else []
            state_size = (
                f[_EPISODES][self._names[0]]["physics_states"].shape[1] if self._names else 0
            )
        n = len(returns)
        return {
            "path": str(self.path),
            "task": self.task,
            "episodes": n,
            "steps": int(lengths.sum()),
            "episode_lengths": {
                "min": int(lengths.min()) if n else 0,
                "max": int(lengths.max()) if n else 0,
            },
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

    spec: (
        TaskSpec  # the spec the episodes were checked against (the first log's when none was given)
    )
    paths: list[Path]
    episodes: list[Episode]
    files: list[int]  # files[i]: position in `paths` of the log that episodes[i] came from

    def ids(self, episodes: Sequence[Episode] | None = None) -> list[list[int]]:
        """[file position, episode index] of `episodes` (default: all), how checkpoints name episodes."""
        file_of = {id(e): f for e, f in zip(self.episodes, self.files)}
        return [
            [file_of[id(e)], int(e.index)]
            for e in (self.episodes if episodes is None else episodes)
        ]


def load_episodes(
    paths: Sequence[str | os.PathLike],
    spec: TaskSpec | None = None,
    groups: Literal["all", "proprioceptive"] = "all",
    purpose: str | None = None,
) -> LoadedLogs:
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
            raise MbrlError(
                f"{log.path}: log of task {log.task!r} does not fit {target}: {'; '.join(errors)}"
            )
        for episode in log.episodes(read):
            episodes.append(episode)
            files.append(i)
    if not episodes:
        raise MbrlError(f"no complete episodes in {', '.join(map(str, paths))}")
    return LoadedLogs(spec, [Path(p) for p in paths], episodes, files)
