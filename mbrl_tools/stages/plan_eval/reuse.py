"""The rows of an earlier results file that `plan-eval --resume` keeps instead of running again.

A table that takes longer than one sitting is built over several: each run evaluates the
rows that are missing and keeps the finished ones. A row is kept only where everything that
decides its episodes is equal: the task spec (its config and episode length included), the
episodes per row, the base seed, and the row's planner configuration, with models and
proposals compared by content (sha256, as the results' `metadata.parents` record them), not
by path, so a checkpoint copied into `checkpoints/` still matches. A learned-model row at
`precision=auto` is kept only where its episodes ran at the precision `auto` resolves to on
this machine (it differs between CPUs), as their records say. A kept row takes its
descriptive fields (label, paths) from the current plan and its results from the file, with
`reused` naming the run that computed it. A resume with more `--episodes` than the file's
keeps each matching row's episodes and runs only the rest (episode i's seed derives from
(seed, i), so episodes 0..n-1 are those a longer run would have made).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

from mbrl_tools.core.artifacts import file_sha256
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.precision import resolve_precision
from mbrl_tools.stages.plan_eval.rows import Row

# the fields of a results row that describe it (`Row.describe`); every other field is a result
_DESCRIBED = ("label", "policy_spec")
_FILES = ("model", "proposal")


def _is_file_spec(text: str) -> bool:
    return text != "ground-truth" and not text.startswith("gaussian:")


def _row_key(described: dict[str, Any], identity: dict[str, str]) -> tuple:
    """What decides a row's episodes: its description, files replaced by their content hash."""
    fields = {k: v for k, v in described.items() if k not in _DESCRIBED}
    for name in _FILES:
        text = str(fields.get(name, ""))
        if _is_file_spec(text):
            if text not in identity:
                return ()  # a file the old results do not name: never matched
            fields[name] = identity[text]
    return tuple(sorted((k, repr(v)) for k, v in fields.items()))


def _precision_differs(old: dict[str, Any], row: Row) -> str | None:
    """Why `old`'s episodes do not stand for `row`'s on this machine (None where they do): a
    learned model at `precision=auto` ran at what `auto` resolved to where they were made."""
    spec = row.spec
    if spec.precision != "auto" or not spec.uses_model or not _is_file_spec(spec.model):
        return None
    here = resolve_precision("auto", spec.device)
    used = sorted({str(rec.get("precision")) for rec in old.get("per_episode") or [{}]})
    if used == [here]:
        return None
    return f"its episodes ran at precision {'/'.join(used)}, auto is {here} on this machine"


def _episodes_differ(old: dict[str, Any]) -> str | None:
    """Why `old`'s episode records cannot be kept and added to (None where they can): they
    must be episodes 0..n-1, as a run of n episodes makes them."""
    indices = [rec.get("episode") for rec in old.get("per_episode") or []]
    if indices and indices == list(range(len(indices))):
        return None
    return "its episode records are not episodes 0..n-1"


def kept_episodes(row: dict[str, Any]) -> int:
    """How many episodes a kept results row brings (those after them run now)."""
    return len(row.get("per_episode") or [])


def check_comparable(
    previous: dict[str, Any], path: Path, *, task_spec: dict[str, Any], episodes: int, seed: int
) -> None:
    """Refuse (one line) to resume from results of another evaluation, or with fewer episodes."""
    had = previous.get("episodes_per_row")
    if not isinstance(had, int) or episodes < had:
        raise MbrlError(
            f"--resume: {path} was made with --episodes {had}, this run has {episodes} (a resume "
            "keeps rows or adds episodes to them, never drops any); use another --out"
        )
    mismatches = [
        (name, old, new)
        for name, old, new in (
            ("--seed", previous.get("seed"), seed),
            ("--episode-steps", previous.get("episode_steps"), task_spec.get("episode_steps")),
        )
        if old != new
    ]
    if mismatches:
        name, old, new = mismatches[0]
        raise MbrlError(
            f"--resume: {path} was made with {name} {old}, this run has {new}; "
            "use --force to replace it, or another --out"
        )
    if previous.get("task") != task_spec.get("name") or previous.get("task_spec") != task_spec:
        raise MbrlError(
            f"--resume: {path} holds rows of another task or task config "
            f"({previous.get('task')}); use --force to replace it, or another --out"
        )


def reused_rows(
    previous: dict[str, Any], rows: Sequence[Row]
) -> tuple[dict[int, dict[str, Any]], list[str]]:
    """({index in `rows`: its finished results row from `previous`} for every row kept, the
    labels and specs of `previous`'s rows that no kept row repeats (each with the reason where
    a row of `rows` matches it but runs again): the rewritten files leave them out, and the
    caller says so before any work)."""
    old_identity = {
        str(p["path"]): str(p["sha256"])
        for p in previous.get("metadata", {}).get("parents", [])
        if "path" in p and "sha256" in p
    }
    # an old row lacking a field that rows have now (a newer planner parameter) never matches
    described_keys = set(rows[0].describe()) if rows else set()
    by_key: dict[tuple, dict[str, Any]] = {}
    for old in previous.get("rows", []):
        key = _row_key({k: old.get(k) for k in described_keys}, old_identity)
        if key:
            by_key.setdefault(key, old)
    metadata = previous.get("metadata", {})
    source = {
        "created": metadata.get("created"),
        "code_version": metadata.get("code_version"),
    }
    files = {text for row in rows for text in (row.spec.model, row.spec.proposal)}
    new_identity = {
        text: file_sha256(text) for text in files if _is_file_spec(text) and Path(text).is_file()
    }
    kept: dict[int, dict[str, Any]] = {}
    used: set[int] = set()
    why: dict[int, str] = {}
    for i, row in enumerate(rows):
        described = row.describe()
        old = by_key.get(_row_key(described, new_identity))
        if old is None:
            continue
        reason = _precision_differs(old, row) or _episodes_differ(old)
        if reason:
            why[id(old)] = f": run again, {reason}"
            continue
        used.add(id(old))
        results = {k: v for k, v in old.items() if k not in described and k != "best_of_label"}
        kept[i] = {**described, **results, "reused": old.get("reused", source)}
    dropped = [
        f"{old.get('label')} ({old.get('policy_spec')}){why.get(id(old), '')}"
        for old in previous.get("rows", [])
        if id(old) not in used
    ]
    return kept, dropped


def rows_to_keep(
    json_path: Path,
    task: str,
    task_config: dict[str, Any],
    rows: Sequence[Row],
    *,
    episodes: int,
    seed: int,
) -> tuple[dict[int, dict[str, Any]], list[str]]:
    """`--resume`: read the results at `json_path` and return the rows of `rows` they hold,
    and those of theirs that this run leaves out (`reused_rows`); refused in one line when
    there are none to read or they are of another evaluation."""
    import json

    from mbrl_tools.runners.episode import cached_task

    if not json_path.is_file():
        raise MbrlError(f"--resume: no results at {json_path} to resume; run without --resume")
    try:
        previous = json.loads(json_path.read_text())
    except (OSError, ValueError) as e:
        raise MbrlError(f"--resume: {json_path} is not a results file ({e})") from None
    if not isinstance(previous, dict) or not isinstance(previous.get("rows"), list):
        raise MbrlError(f"--resume: {json_path} is not a plan-eval results file")
    spec = cached_task(task, dict(task_config)).spec.to_json()
    check_comparable(previous, json_path, task_spec=spec, episodes=episodes, seed=seed)
    return reused_rows(previous, rows)
