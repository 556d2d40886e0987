"""The inputs of `mbrl plot`, told apart by their contents, and the run directories read as curves.

A run directory (`finetune` / `transfer`: run.json + metrics.jsonl) becomes a `Run`: the
actor's episode returns, the policy mean's evaluations, the policy's std and the GTTP
targets reached, each against env steps (records with a non-finite return left out and
counted); metrics.jsonl is read with the one reader `runs.metrics.read_metrics`. A
`plan-eval` results file and a `model-eval --json` report are JSON documents, recognised
by their keys. Tables (`runs_table`) and reports read runs through `load_run` too, so they
and the plots agree on what a run holds.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.envs.registry import default_value_bootstrap
from mbrl_tools.runs.metrics import read_metrics


@dataclass
class Run:
    """One finetune/transfer run directory: its run.json and its metrics.jsonl curves."""

    path: Path
    meta: dict[str, Any]
    actor: np.ndarray  # [n, 2] env_steps, episode return (behaviour episodes)
    policy: np.ndarray  # [m, 2] env_steps, evaluated return of the policy mean
    nonfinite: int = 0  # records whose return was null/NaN (left out, counted)
    # [k, 3] env_steps, std mean, std min
    spread: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    # [n, 2] env_steps, GTTP targets reached
    targets: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))

    @property
    def task(self) -> str:
        return str(self.meta.get("task", "?"))

    @property
    def variant(self) -> str:
        """The run's variant; a transfer run's also names its mode and proposal transfer (one colour each)."""
        variant = str(self.meta.get("variant", "?"))
        transfer = self.meta.get("transfer")
        if isinstance(transfer, dict):
            variant = str(transfer.get("variant") or variant)
        config = self.meta.get("config")
        if (
            isinstance(config, dict)
            and variant.startswith("mpc")
            and isinstance(config.get("value_bootstrap"), bool)
        ):
            if config["value_bootstrap"] != default_value_bootstrap(str(self.meta.get("task", ""))):
                # the planner's value bootstrap differs from the task's default (--[no-]value-bootstrap)
                variant += " +value" if config["value_bootstrap"] else " no-value"
        if isinstance(transfer, dict):
            if transfer.get("mode"):
                variant += f" +{transfer['mode']}"
            if transfer.get("proposal"):
                variant += " +proposal"
        return variant

    @property
    def seed(self) -> Any:
        return self.meta.get("seed")


def _number(value: Any) -> float:
    return float("nan") if value is None else float(value)


def load_run(path: str | Path, max_env_steps: int | None = None) -> Run:
    """Read a run directory; refuse one without run.json / metrics.jsonl, or a bad line.
    `max_env_steps`: keep only the records at or before that many env steps (to compare
    runs of different lengths at equal env steps)."""
    path = Path(path)
    run_json, metrics = path / "run.json", path / "metrics.jsonl"
    for p in (run_json, metrics):
        if not p.is_file():
            raise MbrlError(f"{path}: not a run directory (no {p.name})")
    try:
        meta = json.loads(run_json.read_text())
    except json.JSONDecodeError as exc:
        raise MbrlError(f"{run_json}: not valid JSON ({exc.msg})") from None
    actor, policy, spread, reached, nonfinite = [], [], [], [], 0
    for record in read_metrics(metrics):  # a run still writing may leave half a last line: skipped
        kind = record.get("kind")
        try:
            if kind == "episode":
                point = (_number(record["env_steps"]), _number(record["return"]))
                target = actor
                if record.get("targets_reached") is not None and (
                    max_env_steps is None or point[0] <= max_env_steps
                ):
                    reached.append((point[0], _number(record["targets_reached"])))
            elif kind == "eval":
                point = (_number(record["env_steps"]), _number(record["return_mean"]))
                target = policy
                if record.get("policy_std_mean") is not None and (
                    max_env_steps is None or point[0] <= max_env_steps
                ):
                    spread.append(
                        (
                            point[0],
                            _number(record["policy_std_mean"]),
                            _number(record.get("policy_std_min")),
                        )
                    )
            else:
                continue
        except (KeyError, TypeError, ValueError) as exc:
            raise MbrlError(
                f"{metrics}: {kind} record at env step {record.get('env_steps')} without a numeric "
                f"{exc}"
            ) from None
        if max_env_steps is not None and point[0] > max_env_steps:
            continue
        if all(math.isfinite(v) for v in point):
            target.append(point)
        else:
            nonfinite += 1
    as_array = lambda pts: np.asarray(sorted(pts), dtype=np.float64).reshape(-1, 2)  # noqa: E731
    spread_array = np.asarray(sorted(spread), dtype=np.float64).reshape(-1, 3)
    return Run(
        path, meta, as_array(actor), as_array(policy), nonfinite, spread_array, as_array(reached)
    )


def input_kind(path: str | Path) -> str:
    """'run', 'plan-eval' or 'model-eval' for one `mbrl plot` input."""
    path = Path(path)
    if path.is_dir():
        if (path / "metrics.jsonl").is_file():
            return "run"
        if (path / "results.json").is_file():
            return "plan-eval"
        raise MbrlError(
            f"{path}: neither a run directory (metrics.jsonl) nor a plan-eval directory (results.json)"
        )
    doc = _read_json(path)
    if isinstance(doc, dict) and "rows" in doc and "best_row" in doc:
        return "plan-eval"
    if isinstance(doc, dict) and "models" in doc and "horizon" in doc:
        return "model-eval"
    raise MbrlError(f"{path}: not a plan-eval results file nor a model-eval --json report")


def _read_json(path: str | Path) -> Any:
    path = Path(path)
    if path.is_dir() and (path / "results.json").is_file():
        path = path / "results.json"
    if not path.is_file():
        raise MbrlError(f"{path}: no such file")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise MbrlError(f"{path}: not a JSON file") from None


def _json_path(path: str | Path) -> Path:
    path = Path(path)
    return path / "results.json" if path.is_dir() else path


def model_records(path: Path) -> list[dict[str, Any]]:
    """The "model" records of a run's metrics.jsonl (a half-written last line is skipped)."""
    return list(read_metrics(path / "metrics.jsonl", kind="model"))
