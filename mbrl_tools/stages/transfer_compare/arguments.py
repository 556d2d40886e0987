"""The `mbrl` command line of each run of the comparison: its row's command, sources and options.

Every run gets `--task TARGET --seed S --steps N --out OUT/runs/ROW/seedS`, its row's
sources (`--from RUN`, `--model`, `--proposal`, `--finetune` / `--frozen`), `--anneal-steps`
on the proposal rows, and the finetune options given after `--`, less the MPC-only ones
on the plain `finetune --variant mpo-bc` row (which refuses them).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from mbrl_tools.stages.transfer_compare.config import CompareConfig, _option_name, _proposal_file
from mbrl_tools.stages.transfer_compare.rows import Row


# MPC-only options that plain `finetune --variant mpo-bc` refuses: left out of that row (value count)
MPC_ONLY = {
    "--planner": 1,
    "--planner-temperature": 1,
    "--model-eval-data": 1,
    "--value-bootstrap": 0,
    "--no-value-bootstrap": 0,
}


def _without(args: Sequence[str], drop: dict[str, int]) -> list[str]:
    """`args` without the options in `drop` (each with its number of values; --opt=value too)."""
    out, i = [], 0
    while i < len(args):
        name = _option_name(args[i])
        if name in drop:
            i += 1 if "=" in args[i] else 1 + drop[name]
            continue
        out.append(args[i])
        i += 1
    return out


def _arguments(config: CompareConfig, row: Row, seed: int, out: Path) -> list[str]:
    """The `mbrl` arguments of one run (without --resume)."""
    args = [
        row.command,
        "--task",
        config.task,
        "--variant",
        row.variant,
        "--seed",
        str(seed),
        "--steps",
        str(config.steps),
        "--out",
        str(out),
    ]
    if row.model is not None and config.source_run is not None:
        # its learner's model (and, by default, its proposal.pt)
        args += ["--from", str(config.source_run)]
        if not row.proposal:
            args.append("--no-proposal")
        elif config.proposal is not None:
            args += ["--proposal", str(config.proposal)]
    elif row.model is not None:
        args += ["--model", str(config.model)]
        if row.proposal:
            args += ["--proposal", _proposal_file(config)]
    elif row.proposal:
        args += ["--proposal", _proposal_file(config)]
    if row.model is not None:
        args.append(f"--{row.model}")
    if row.proposal and config.anneal_steps is not None:
        args += ["--anneal-steps", str(config.anneal_steps)]
    extra = list(config.extra)
    if row.command == "finetune" and row.variant == "mpo-bc":
        extra = _without(extra, MPC_ONLY)
    return args + extra
