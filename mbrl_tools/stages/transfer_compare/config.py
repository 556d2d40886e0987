"""`CompareConfig`, one comparison's options, and `validate`: its one-line refusals before any run.

The refusals that need no source (seeds, steps, jobs, rows, this sitting's part, the finetune
options after `--`) come first; then the sources are resolved and checked against the
target task with `mbrl transfer`'s own checks and one-line errors (embodiment,
proprioceptive groups, actions), so no row starts with a source that one of them refuses.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.runners.episode import cached_task
from mbrl_tools.stages.runs_table import FINAL_EPISODES
from mbrl_tools.stages.transfer import Sources, check_sources, resolve_sources
from mbrl_tools.stages.transfer_compare.rows import ROW_NAMES, ROWS, Row


DEFAULT_SEEDS = (0, 1)


# options the comparison sets itself, refused after `--`
OWNED = (
    "--task",
    "--seed",
    "--steps",
    "--out",
    "--variant",
    "--from",
    "--model",
    "--proposal",
    "--frozen",
    "--finetune",
    "--no-proposal",
    "--anneal-steps",
    "--resume",
    "--force",
    "--p-plan",
    "--proposal-weight",
    "--freeze-model",
    "--train-proposal",
    "--config-file",  # could set any of the above, and change between sittings unseen
)


@dataclass(frozen=True)
class CompareConfig:
    """One comparison. `seeds` / `rows` None: the study recorded in `out` (else 0,1 and all rows);
    `only_seeds` / `only_rows`: the part of the study this sitting launches (None: all of it)."""

    task: str
    seeds: tuple[int, ...] | None
    steps: int
    out: str
    source_run: str | None = None
    model: str | None = None
    proposal: str | None = None
    anneal_steps: int | None = None
    rows: tuple[str, ...] | None = None
    extra: tuple[str, ...] = ()  # finetune options for every row
    # the target's --config items among `extra`
    task_config: dict[str, Any] = field(default_factory=dict)
    jobs: int = 1
    final_episodes: int = FINAL_EPISODES
    only_rows: tuple[str, ...] | None = None
    only_seeds: tuple[int, ...] | None = None
    reuse_from: str | None = None  # another comparison whose finished scratch runs are copied in


def _option_name(arg: str) -> str:
    return arg.split("=", 1)[0]


def _validate_options(config: CompareConfig) -> tuple[Row, ...]:
    """The refusals that need no source: seeds, steps, jobs, rows, this sitting's part, `--` options."""
    seeds, names = config.seeds or (), config.rows or ()
    if not seeds:
        raise MbrlError("--seeds needs at least one seed, e.g. --seeds 0,1")
    if len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise MbrlError(f"--seeds must be distinct non-negative integers, got {list(seeds)}")
    if config.steps < 1:
        raise MbrlError(f"--steps must be at least 1, got {config.steps}")
    if config.jobs < 1:
        raise MbrlError(f"--jobs must be at least 1, got {config.jobs}")
    if config.final_episodes < 1:
        raise MbrlError(f"--final-episodes must be at least 1, got {config.final_episodes}")
    if config.anneal_steps is not None and config.anneal_steps < 1:
        raise MbrlError(f"--anneal-steps must be at least 1, got {config.anneal_steps}")
    unknown = [r for r in names if r not in ROW_NAMES]
    if unknown or not names or len(set(names)) != len(names):
        raise MbrlError(
            f"--rows: unknown or repeated rows {unknown or list(names)}; choose from "
            f"{', '.join(ROW_NAMES)}"
        )
    if config.only_rows is not None:
        outside = [r for r in config.only_rows if r not in names]
        if not config.only_rows or outside:
            raise MbrlError(
                f"--only-rows: {', '.join(outside) or 'none given'} not among the comparison's rows "
                f"({', '.join(names)}); add rows to the study with --rows"
            )
    if config.only_seeds is not None:
        outside = [s for s in config.only_seeds if s not in seeds]
        if not config.only_seeds or outside:
            raise MbrlError(
                f"--only-seeds: {', '.join(map(str, outside)) or 'none given'} not among the "
                f"comparison's seeds ({','.join(map(str, seeds))}); add seeds with --seeds"
            )
    for arg in config.extra:
        if _option_name(arg) in OWNED:
            raise MbrlError(
                f"{_option_name(arg)} after --: transfer-compare sets it itself (options after -- are "
                f"finetune options for every row)"
            )
    return tuple(r for r in ROWS if r.name in names)


def validate(config: CompareConfig) -> tuple[Row, ...]:
    """One-line refusals before any work (`config` with its study filled in); returns the study's rows."""
    rows = _validate_options(config)
    if config.source_run is not None and config.model is not None:
        raise MbrlError("give --source RUN_DIR or --model CKPT, not both")
    model_rows = [r.name for r in rows if r.model]
    proposal_rows = [r.name for r in rows if r.proposal]
    has_model = config.model is not None
    has_proposal = config.proposal is not None
    if config.source_run is not None:
        sources = resolve_sources(
            config.source_run, None, None, want_model=bool(model_rows), run_proposal=False
        )
        has_model = has_model or sources.model is not None
        has_proposal = has_proposal or (Path(config.source_run) / "proposal.pt").exists()
    for path, option in ((config.model, "--model"), (config.proposal, "--proposal")):
        if path is not None and not Path(path).is_file():
            raise MbrlError(f"{option} {path}: no such file")
    if model_rows and not has_model:
        raise MbrlError(
            f"rows {', '.join(model_rows)} transfer a model: give --source (an mpc-* run) or --model, "
            f"or leave them out with --rows"
        )
    if proposal_rows and not has_proposal:
        where = (
            f"{config.source_run} has no proposal.pt (run it with --train-proposal)"
            if config.source_run
            else "no --proposal given"
        )
        raise MbrlError(
            f"rows {', '.join(proposal_rows)} transfer a proposal but {where}; give --proposal or "
            f"leave them out with --rows"
        )
    if config.anneal_steps is not None and not proposal_rows:
        raise MbrlError("--anneal-steps needs a proposal row")
    # an unknown task / bad --config: refused here
    target = cached_task(config.task, dict(config.task_config)).spec
    model = None
    if model_rows:  # the file the model rows' `mbrl transfer` loads: --source's agent.pt or --model
        model = resolve_sources(
            config.source_run,
            config.model if config.source_run is None else None,
            None,
            want_model=True,
            run_proposal=False,
        )
    # the same checks (and one-line errors) as `mbrl transfer`, before any row starts
    check_sources(
        Sources(
            model.model if model else None,
            model.model_kind if model else None,
            _proposal_file(config) if proposal_rows else None,
            None,
            None,
        ),
        target,
    )
    return rows


def _proposal_file(config: CompareConfig) -> str:
    return (
        str(config.proposal)
        if config.proposal is not None
        else str(Path(str(config.source_run)) / "proposal.pt")
    )
