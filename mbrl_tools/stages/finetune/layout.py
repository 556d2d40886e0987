"""The files of a finetune run directory and the kinds of its artifacts (the package docstring lists them)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Iterable

from mbrl_tools.runs.directory import RunDirectory

RUN_KIND = "run"
AGENT_KIND = "agent"
# Eval records carry these of the last learner step (the online policy on its batch), so
# that the std's course is read beside the returns it explains.
SPREAD_KEYS = ("policy_std_mean", "policy_std_min", "policy_entropy")
POLICY_KIND = "proposal"  # what load_proposal (plan-eval --proposal, collect checkpoint:) accepts
FILES = ("run.json", "agent.pt", "episodes.h5", "metrics.jsonl", "policy.pt")
# What a run directory may hold besides FILES: what --force deletes (anything else there is
# not the run's, and --force refuses to delete it)
RUN_EXTRAS = ("proposal.pt", "model.pt", "snapshots")


def default_out(config: Any) -> Path:
    """The run directory when --out is not given: runs/TASK-VARIANT-seedSEED."""
    return Path("runs") / f"{config.task}-{config.variant}-seed{config.seed}"


def run_directory(out: str | os.PathLike, prepared: Iterable[str] = ()) -> RunDirectory:
    """A finetune run's directory: FILES, RUN_EXTRAS, agent.pt its checkpoint, episodes.h5 its log."""
    return RunDirectory(
        out,
        FILES,
        RUN_EXTRAS,
        prepared,
        checkpoint="agent.pt",
        log="episodes.h5",
        checkpoint_kind=AGENT_KIND,
    )
