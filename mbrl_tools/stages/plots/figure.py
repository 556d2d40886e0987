"""The figures of `mbrl plot`: panels on a grid, the legend's place, and the files with their metadata.

Matplotlib is the optional `[plot]` extra (asked for by name when missing). The figure
background is a light grey and each panel white, so panels stand apart for the eye (and
for tests counting them). A figure is written as PNG and/or SVG, each whole or not at all,
the PNG carrying the panel count and the metadata as text chunks; every output has a
sidecar `F.json` with its parents (`core/outputs.py`).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Sequence

from mbrl_tools.core.artifacts import make_metadata
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.outputs import atomic_output, require, write_sidecar

FIGURE_BACKGROUND = "#ececec"
PANEL_WIDTH, PANEL_HEIGHT = 5.0, 3.6
MAX_COLUMNS = 3


def _pyplot():
    matplotlib = require("matplotlib", "plot", "mbrl plot")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _panels(n: int, width: float = PANEL_WIDTH, height: float = PANEL_HEIGHT):
    plt = _pyplot()
    cols = min(n, MAX_COLUMNS)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(
        rows,
        cols,
        figsize=(width * cols, height * rows + 0.6),
        squeeze=False,
        facecolor=FIGURE_BACKGROUND,
    )
    flat = list(axes.ravel())
    for ax in flat[n:]:
        fig.delaxes(ax)
    for ax in flat[:n]:
        ax.set_facecolor("white")
        ax.grid(True, alpha=0.3)
    return fig, flat[:n]


def output_paths(out: str | Path) -> list[Path]:
    """F.png or F.svg as given; a path without one of these suffixes gets both."""
    out = Path(out)
    if out.suffix.lower() in (".png", ".svg"):
        return [out]
    if out.suffix:
        raise MbrlError(
            f"--out {out}: plots are written as .png or .svg (or give no suffix for both)"
        )
    return [out.with_suffix(".png"), out.with_suffix(".svg")]


def save_figure(
    fig: Any, paths: Sequence[Path], panels: int, metadata: dict[str, Any], bottom: float = 0.0
) -> list[Path]:
    """Write the figure to each path (PNG 120 dpi / SVG) with its sidecar; returns the paths.
    `bottom`: the figure fraction kept free below the panels (a legend under them)."""
    plt = _pyplot()
    fig.tight_layout(rect=(0.0, bottom, 1.0, 1.0))
    text = json.dumps(metadata, allow_nan=False)
    for path in paths:
        with atomic_output(path) as tmp:  # whole or not at all; a full disk: one line
            if path.suffix.lower() == ".png":
                info = {
                    "Title": metadata.get("title", ""),
                    "Software": "mbrl-tools",
                    "mbrl:panels": str(panels),
                    "mbrl:metadata": text,
                }
                fig.savefig(
                    tmp, format="png", dpi=120, metadata=info, facecolor=fig.get_facecolor()
                )
            else:
                fig.savefig(
                    tmp,
                    format="svg",
                    metadata={"Title": metadata.get("title", ""), "Description": text},
                    facecolor=fig.get_facecolor(),
                )
        write_sidecar(path, dict(metadata, file=str(path)))
    plt.close(fig)
    return list(paths)


def _metadata(
    plot: str,
    tasks: Sequence[str],
    parents: list[dict[str, Any]],
    panels: int,
    title: str,
    **extra: Any,
) -> dict[str, Any]:
    return make_metadata(
        "plot",
        ",".join(sorted(set(tasks))),
        {},
        parents=parents,
        plot=plot,
        panels=panels,
        title=title,
        **extra,
    )


# More variants than this: the legend goes under the panels, in columns, instead of
# covering the curves of the first panel (transfer-compare's 8 rows).
LEGEND_INSIDE_MAX_VARIANTS = 2
LEGEND_COLUMN_WIDTH = 4.0  # inches per legend column under the panels
LEGEND_ROW_HEIGHT = 0.2  # inches per legend line at font size 8


def _legend(fig: Any, ax: Any, handles: list[Any], inside: bool, max_columns: int = 4) -> float:
    """The legend in panel `ax` (`inside`), or under the panels in as many columns as the
    figure is wide for; returns the figure fraction it needs at the bottom."""
    if inside:
        ax.legend(handles=handles, fontsize=8, loc="best", framealpha=0.85)
        return 0.0
    width, height = fig.get_size_inches()
    columns = max(2, min(max_columns, len(handles), int(width // LEGEND_COLUMN_WIDTH)))
    lines = math.ceil(len(handles) / columns)
    needed = LEGEND_ROW_HEIGHT * lines + 0.25
    fig.set_size_inches(width, height + needed)
    fig.legend(
        handles=handles,
        fontsize=8,
        loc="lower center",
        ncol=columns,
        frameon=False,
        bbox_to_anchor=(0.5, 0.0),
    )
    return needed / (height + needed)
