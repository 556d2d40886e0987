"""`mbrl join-ensemble`: single dynamics models trained as separate runs, as one ensemble checkpoint."""

from __future__ import annotations

from pathlib import Path

import typer

from mbrl_tools.stages.join_ensemble import join_ensemble as join


def join_ensemble(
    members: list[Path] = typer.Argument(
        ...,
        help="Member checkpoints (train-model, one model each, e.g. --stochastic --seed k): "
        "the same task and architecture, at least 2.",
        show_default=False,
    ),
    out: Path = typer.Option(..., "--out", help="Ensemble checkpoint to write."),
    force: bool = typer.Option(False, "--force", help="Replace an existing --out."),
) -> None:
    """Join K dynamics models, each trained as its own run, into one K-member ensemble that the
    planners use with TS-infinity (each particle keeps its member for the whole rollout).

    The PETS ablation's ensemble without training it as one run: train each member with
    `mbrl train-model --stochastic --seed k` (its own initialisation, validation split and
    normaliser), then join them. Members keep their own weights and normalisers; GTTP models
    (which carry a kinematics model an ensemble shares) are refused.
    """
    meta = join(members, out, force=force)
    losses = ", ".join(
        "?" if m["best_validation_loss"] is None else f"{m['best_validation_loss']:.3f}"
        for m in meta["members"]
    )
    typer.echo(
        f"saved {out}: an ensemble of {len(members)} {meta['task']} models "
        f"(stochastic: {meta['architecture']['stochastic']}; members' best validation losses {losses})"
    )


def register(app: typer.Typer) -> None:
    app.command(
        "join-ensemble",
        short_help="Join single dynamics models, each trained apart, into one ensemble.",
    )(join_ensemble)
