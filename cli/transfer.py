"""`mbrl transfer`: a finetune run on a target task from another run's model and/or proposal."""

from __future__ import annotations

import inspect
from pathlib import Path
from typing import Optional

import typer

from .finetune import config_from_options, finetune_command, report, run_with_progress
from mbrl_tools.stages.transfer import DEFAULT_ANNEAL_STEPS, OWNED, transfer

_OWN = set(OWNED) | {
    "variant",
    "force",
}  # (a transfer run is started over by removing its directory)


def transfer_command(
    task: str = typer.Option(..., "--task", help="Target task (see `mbrl tasks`)."),
    source_run: Optional[Path] = typer.Option(
        None,
        "--from",
        help="Source run directory (an mpc-* finetune "
        "run): its model (agent.pt) and, when present, its proposal.pt.",
        show_default=False,
    ),
    model: Optional[Path] = typer.Option(
        None,
        "--model",
        help="Source dynamics-model checkpoint (instead of --from).",
        show_default=False,
    ),
    proposal: Optional[Path] = typer.Option(
        None,
        "--proposal",
        help="Source task-agnostic proposal checkpoint (default with --from: its proposal.pt).",
        show_default=False,
    ),
    no_proposal: bool = typer.Option(
        False,
        "--no-proposal",
        help="With --from: transfer the run's model only, not its proposal.pt.",
    ),
    frozen: bool = typer.Option(
        False, "--frozen", help="Model transfer: never update the source model."
    ),
    finetune_model: bool = typer.Option(
        False,
        "--finetune",
        help="Model transfer: finetune the source model (Adam, --model-lr 1e-4).",
    ),
    anneal_steps: Optional[int] = typer.Option(
        None,
        "--anneal-steps",
        help="Proposal transfer: the mixture "
        "weight goes linearly 1 -> 0 over M learner steps (default "
        f"{DEFAULT_ANNEAL_STEPS}).",
        show_default=False,
    ),
    variant: str = typer.Option(
        "mpc-mpo-bc",
        "--variant",
        help="mpc-mpo-bc (model and/or proposal transfer) "
        "or mpo-bc (proposal transfer only; no planning).",
    ),
    **options,
) -> None:
    """Run `finetune` on a target task from a source run's model and/or proposal (paper
    section 5.3): --frozen or --finetune the model, and/or anneal the proposal mixture
    weight 1 -> 0 over --anneal-steps learner steps. Checks embodiment, proprioception and
    actions first; run.json's `transfer` key names the sources (sha256), the source task,
    the mode and M. Other options: those of `mbrl finetune`."""
    cfg = config_from_options(
        {
            "variant": variant,
            "model": None,
            "freeze_model": False,
            "proposal": None,
            "proposal_weight": None,
            "p_plan": None,
            "task": task,
            **options,
        }
    )
    report(
        run_with_progress(
            f"transfer {task}",
            cfg.steps,
            lambda callback: transfer(
                cfg,
                options["out"],
                source_run=None if source_run is None else str(source_run),
                model=None if model is None else str(model),
                proposal=None if proposal is None else str(proposal),
                anneal_steps=anneal_steps,
                resume=options["resume"],
                callback=callback,
                frozen=frozen,
                finetune_model=finetune_model,
                no_proposal=no_proposal,
            ),
        )
    )


def _signature() -> None:
    """transfer_command's options: its own, then finetune's (less those transfer sets)."""
    own = [
        p
        for p in inspect.signature(transfer_command).parameters.values()
        if p.kind != p.VAR_KEYWORD
    ]
    names = {p.name for p in own}
    rest = [
        p
        for name, p in inspect.signature(finetune_command).parameters.items()
        if name not in _OWN and name not in names
    ]
    for i, p in enumerate(rest):
        if p.name == "out":  # required here (a transfer run has no natural default name)
            rest[i] = p.replace(
                default=typer.Option(
                    ...,
                    "--out",
                    help="Target run directory (refused if it exists, unless --resume).",
                )
            )
    transfer_command.__signature__ = inspect.Signature(own + rest)  # type: ignore[attr-defined]
    hints = dict(finetune_command.__annotations__)
    hints.update(transfer_command.__annotations__)
    transfer_command.__annotations__ = {
        k: v for k, v in hints.items() if k in names | {p.name for p in rest}
    }


_signature()


def register(app: typer.Typer) -> None:
    app.command(
        "transfer", short_help="Finetune on a target task from a source model and/or proposal."
    )(transfer_command)
