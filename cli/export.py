"""`mbrl export`: a policy or proposal checkpoint as TorchScript or ONNX, verified on export."""

from __future__ import annotations

from pathlib import Path

import typer

from mbrl_tools.stages.export import export_policy
from mbrl_tools.core.outputs import check_out


def export(
    policy: Path = typer.Option(
        ...,
        "--policy",
        help="Proposal checkpoint (train-proposal), a run's policy.pt, "
        "or a finetune/transfer run directory (its policy.pt).",
    ),
    fmt: str = typer.Option(..., "--format", help="torchscript or onnx."),
    out: Path = typer.Option(
        ...,
        "--out",
        help="File to write (e.g. policy.onnx, policy.ts.pt); the layout, "
        "action bounds and verification go to F.json beside it.",
    ),
    sample: bool = typer.Option(
        False,
        "--sample",
        help="Also take a standard-normal `noise` input and return `sample` = mean + std * noise.",
    ),
    checks: int = typer.Option(
        100, "--checks", help="Random observations on which the export is compared with torch."
    ),
    seed: int = typer.Option(0, "--seed", help="Seed of those observations."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing --out."),
) -> None:
    """Export the amortized policy or a task-agnostic proposal as a self-contained TorchScript
    module or ONNX graph (input: the flat observation; outputs: mean, std[, sample]), checked
    against torch on export (max abs difference reported). ONNX needs the \\[export] extra."""
    check_out(out, force)
    meta = export_policy(policy, fmt.lower(), out, sample=sample, checks=checks, seed=seed)
    v = meta["verification"]
    diffs = ", ".join(f"{k} {d:.2g}" for k, d in v["max_abs_diff"].items())
    groups = " + ".join(f"{g['name']} {g['size']}" for g in meta["layout"]["groups"])
    typer.echo(f"saved {out} ({fmt}); observation {meta['layout']['observation_size']} = {groups}")
    typer.echo(
        f"verified with {v['runtime']} on {v['observations']} random observations: max abs difference {diffs}"
    )


def register(app: typer.Typer) -> None:
    app.command(
        "export",
        short_help="Export a policy/proposal to TorchScript or ONNX (verified against torch).",
    )(export)
