"""`mbrl report`: one self-contained HTML page (plots, video, lineage, commands)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from mbrl_tools.core.outputs import check_not_inputs, check_out
from mbrl_tools.stages.report import make_report


def report(
    inputs: list[Path] = typer.Argument(
        ...,
        help="Run directories (finetune/transfer) or plan-eval results "
        "files/directories, all of one kind.",
    ),
    out: Path = typer.Option(
        ..., "--out", help="HTML file to write (self-contained: images and video inline)."
    ),
    video: Optional[Path] = typer.Option(
        None,
        "--video",
        help="An MP4 from `mbrl video` to embed (keep it short: it is inlined as base64).",
    ),
    title: Optional[str] = typer.Option(None, "--title", help="Page title."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing --out."),
) -> None:
    """One HTML page that opens from a file or an attachment: summary, learning curves or the
    results table and chart, an optional video, every artifact's metadata and lineage
    (parents with sha256), and the commands that made them. Needs the \\[plot] extra."""
    check_out(out, force)
    check_not_inputs({"--out": out}, {"input": list(inputs), "--video": video})
    meta = make_report(inputs, out, video=video, title=title)
    typer.echo(
        f"saved {out} ({meta['bytes'] / 1024:.0f} KiB; sections: {', '.join(meta['sections'])})"
    )


def register(app: typer.Typer) -> None:
    app.command(
        "report",
        short_help="Self-contained HTML report: plots, video, artifacts, lineage, commands.",
    )(report)
