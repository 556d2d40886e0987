"""The near-optimal row of `--table`: the agent run whose data trained the table's model and proposal.

The paper's Table 1 puts the agent's own policy beside the planners: here its last
evaluation (the policy mean) from the run's metrics.jsonl, read with the one reader
`runs.metrics.read_metrics` (a half-written last line is skipped, any other bad line
refused), and the policy that made it (`snapshots/policy-ENVSTEPS.pt`, else the run's
`policy.pt`), which `evaluate` runs again on the table's own episodes: the agent's
evaluations use its own episode length and seeds, so only that second number is on the
table's scale. The run is found through the lineage the checkpoints and logs record:
their parents, and their parents' parents, up to a few links.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence

from mbrl_tools.core.artifacts import load_checkpoint
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.data.logs import LogFile
from mbrl_tools.runs.metrics import read_metrics

NO_AGENT = "n/a (no agent run in lineage)"


def near_optimal(
    checkpoints: Sequence[str], depth: int = 3, task: str | None = None
) -> dict[str, Any]:
    """The agents whose data trained `checkpoints`: each finetune run (a directory with
    metrics.jsonl) found through the checkpoints' parents (and their logs' parents, up to
    `depth` links), with its last evaluation of the policy mean and the policy that made it
    (`policy`, None when the run kept neither a snapshot at that step nor a policy.pt);
    none found -> `NO_AGENT`.
    `task`: only runs of that task (a model trained on both walking directions names the
    agents of both; a table of one task compares with its own)."""
    runs: list[Path] = []
    for path in checkpoints:
        for run in _lineage_runs(Path(path), depth):
            if run.resolve() not in [r.resolve() for r in runs]:
                runs.append(run)
    agents = []
    for run in runs:
        evals = [
            r
            for r in read_metrics(run / "metrics.jsonl", kind="eval")
            if isinstance(r.get("return_mean"), (int, float))
        ]
        if not evals:
            continue
        last = evals[-1]
        try:
            record = json.loads((run / "run.json").read_text())
        except (OSError, ValueError):
            record = {}
        record = record if isinstance(record, dict) else {}
        spec = record.get("task_spec") if isinstance(record.get("task_spec"), dict) else {}
        if task is not None and record.get("task", spec.get("name", task)) != task:
            continue
        episode_steps = spec.get("episode_steps")
        agents.append(
            {
                "run": str(run),
                "env_steps": last.get("env_steps"),
                "episode_steps": episode_steps,
                "episodes": len(last.get("returns") or []),
                "return": {"mean": float(last["return_mean"]), "stderr": last.get("return_stderr")},
                **_policy_at(run, last.get("env_steps")),
            }
        )
    return {"agents": agents, "text": None if agents else NO_AGENT}


def _policy_at(run: Path, env_steps: Any) -> dict[str, Any]:
    """The run's policy at its last evaluation: the snapshot of that env step, else the run's
    policy.pt with the env step its metadata records (which may be later than the evaluation)."""
    if isinstance(env_steps, int):
        snapshot = run / "snapshots" / f"policy-{env_steps:08d}.pt"
        if snapshot.is_file():
            return {"policy": str(snapshot), "policy_env_steps": env_steps}
    final = run / "policy.pt"
    if not final.is_file():
        return {"policy": None}
    try:
        finetune = load_checkpoint(final)["metadata"].get("finetune") or {}
    except MbrlError:
        return {"policy": None}
    return {"policy": str(final), "policy_env_steps": finetune.get("env_steps")}


def _lineage_runs(path: Path, depth: int) -> list[Path]:
    if not path.exists():
        return []
    if path.is_dir():
        return [path] if (path / "metrics.jsonl").is_file() else []
    if (path.parent / "metrics.jsonl").is_file() and (path.parent / "run.json").is_file():
        return [path.parent]  # agent.pt, policy.pt, proposal.pt, episodes.h5 or run.json of a run
    if depth <= 0:
        return []
    try:
        if path.suffix in (".h5", ".hdf5"):
            meta = LogFile(path).metadata
        else:
            meta = load_checkpoint(path)["metadata"]
    except MbrlError:
        return []
    parents = [p.get("path") for p in meta.get("parents") or [] if isinstance(p, dict)]
    parents += [meta["finetune_run"]] if isinstance(meta.get("finetune_run"), str) else []
    return [run for p in parents if isinstance(p, str) for run in _lineage_runs(Path(p), depth - 1)]
