"""One run of the study on disk: how far it got, whether it is finished, and its state.

A run is finished when its run.json is this row's and its metrics.jsonl (read with the one
reader `runs.metrics.read_metrics`) has an evaluation at or past both the comparison's
--steps and the --steps the run was last started for (a run of several actors: and its
metrics end with the loop's "finished" record). Its state (`run_state`) decides what
a sitting does with it; `--force` deletes only a run's own files (`RUN_ENTRIES`), under the
run's lock, and refuses a directory that holds anything else.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.outputs import OutputLock
from mbrl_tools.runs.metrics import read_metrics
from mbrl_tools.stages.transfer_compare.rows import Row


# what a finetune / transfer run directory holds: all that --force deletes (anything else there is refused)
RUN_ENTRIES = (
    "run.json",
    "agent.pt",
    "episodes.h5",
    "metrics.jsonl",
    "policy.pt",
    "proposal.pt",
    "model.pt",
    "snapshots",
    "transfer-model.pt",
)


MANIFEST = "compare.json"  # a comparison's record in its --out (`manifest`)


def _read_json(path: Path) -> dict[str, Any]:
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise MbrlError(f"{path}: unreadable ({exc})") from None
    if not isinstance(doc, dict):
        raise MbrlError(f"{path}: not a JSON object")
    return doc


def _last_config(meta: dict[str, Any]) -> dict[str, Any]:
    """The config a run was last started or resumed with (run.json's last `resumes` entry, else its own)."""
    resumes = meta.get("resumes") or []
    config = (
        resumes[-1].get("config") if resumes and isinstance(resumes[-1], dict) else None
    ) or meta.get("config")
    return config if isinstance(config, dict) else {}


def run_progress(out: Path) -> tuple[int | None, int | None]:
    """(env steps of the last evaluation record in `out`'s metrics.jsonl, the --steps the run was
    last started or resumed for, from run.json); None where there is none."""
    config = _last_config(_read_json(out / "run.json"))
    target = config.get("steps")
    reached = None
    metrics = out / "metrics.jsonl"
    if metrics.is_file():
        # (a killed writer's half last line is skipped)
        for record in read_metrics(metrics, kind="eval"):
            if record.get("env_steps") is not None:
                reached = max(reached or 0, int(record["env_steps"]))
    return reached, (int(target) if target is not None else None)


def finished(out: Path, steps: int) -> bool:
    """Whether the run in `out` is finished for a comparison of `steps` env steps (see the package
    docstring). A run of several actors can evaluate past its --steps with episodes still out, so
    its metrics must also end with the loop's "finished" record; a one-actor run evaluates past
    --steps only after its last episode (runs from before that record are read by this rule)."""
    if not (out / "run.json").is_file():
        return False
    reached, target = run_progress(out)
    if reached is None or reached < steps or (target is not None and reached < target):
        return False
    config = _last_config(_read_json(out / "run.json"))
    if int(config.get("actors") or 1) == 1 and config.get("ray") is None:
        return True
    ends = [r.get("env_steps") for r in read_metrics(out / "metrics.jsonl", kind="finished")]
    return any(isinstance(e, int) and e >= reached for e in ends)


def _check_identity(
    out: Path, task: str, row: Row, seed: int, sources: dict[str, Any] | None = None
) -> None:
    """Refuse a run directory that holds another row's, seed's or task's run (it would be counted
    as this one), or one made from another source model or proposal than the comparison's
    (`sources`: compare.json's source_sha256; a run copied in from another study)."""
    meta = _read_json(out / "run.json")
    transfer = meta.get("transfer") if isinstance(meta.get("transfer"), dict) else None
    have = (
        (transfer.get("variant"), transfer.get("mode"), bool(transfer.get("proposal")))
        if transfer
        else (meta.get("variant"), None, False)
    )
    want = (row.variant, row.model, row.proposal)
    problems = [f"task {meta.get('task')!r}, not {task!r}"] if meta.get("task") != task else []
    problems += [f"seed {meta.get('seed')!r}, not {seed}"] if meta.get("seed") != seed else []
    if have != want:
        problems.append(
            f"variant {have[0]!r} transfer mode {have[1]!r} proposal {have[2]}, not row {row.name}'s "
            f"{want[0]!r} {want[1]!r} {want[2]}"
        )
    for name, used in (("model", row.model is not None), ("proposal", row.proposal)):
        want_sha = (sources or {}).get(name)
        have_sha = ((transfer or {}).get(name) or {}).get("sha256") if used else None
        if isinstance(want_sha, str) and isinstance(have_sha, str) and have_sha != want_sha:
            problems.append(
                f"source {name} sha256 {have_sha[:12]}..., not the comparison's {want_sha[:12]}..."
            )
    if problems:
        raise MbrlError(
            f"{out}: its run.json is of {'; '.join(problems)}; move it out of the comparison"
        )


def run_state(
    out: Path,
    steps: int,
    *,
    task: str | None = None,
    row: Row | None = None,
    seed: int | None = None,
    sources: dict[str, Any] | None = None,
) -> str:
    """'done', 'resume', 'fresh' or 'stale' (see the package docstring) of the run in `out`; with
    `task`, `row` and `seed`, a run.json of another run there is refused."""
    if out.exists() and not out.is_dir():
        raise MbrlError(f"{out}: is a file where a run directory belongs")
    if (out / "run.json").is_file():
        if task is not None and row is not None and seed is not None:
            _check_identity(out, task, row, seed, sources)
        if finished(out, steps):
            return "done"
        return "resume" if (out / "agent.pt").exists() else "stale"
    leftovers = sorted(p.name for p in out.iterdir()) if out.is_dir() else []
    if [p for p in leftovers if p != "transfer-model.pt" and not p.startswith(".")]:
        raise MbrlError(
            f"{out}: exists but is not a run (no run.json: {', '.join(leftovers[:3])}); remove it"
        )
    return "fresh"


def _run_entries(out: Path) -> list[Path]:
    """What --force deletes in a run directory; refuses one that holds anything no run writes."""
    entries = list(out.iterdir())
    foreign = sorted(
        p.name
        for p in entries
        if p.name not in RUN_ENTRIES and not p.name.startswith(".") and not p.name.endswith(".tmp")
    )
    if foreign:
        raise MbrlError(
            f"{out}: holds {', '.join(foreign[:5])}, which no run writes; --force deletes only a run's "
            f"own files: move them away or delete the directory yourself"
        )
    return entries


def _clear_leftovers(out: Path) -> None:
    """A fresh run's directory: drop temporary files of a killed writer, and the directory if then empty."""
    if not out.is_dir():
        return
    for p in out.iterdir():
        if p.name.startswith(".") and p.is_file():
            p.unlink()
    if not any(out.iterdir()):
        out.rmdir()


def _start_over(out: Path) -> None:
    """--force on a stale run: delete its own files (under its lock: no live writer) and the directory."""
    with OutputLock(out):
        for p in _run_entries(out):
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
        out.rmdir()
