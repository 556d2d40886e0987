"""`mbrl poses build|info`: target-pose libraries of the go-to-target-pose tasks."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from cli.common import print_json
from mbrl_tools.envs import poses as pose_lib
from mbrl_tools.stages.poses import make_pose_library

poses_app = typer.Typer(help="Build and inspect GTTP pose libraries.", no_args_is_help=True)


@poses_app.command("build")
def build(
    embodiment: str = typer.Option(..., "--embodiment", help="ant or op3."),
    count: int = typer.Option(..., "--count", help="Number of poses."),
    out: Path = typer.Option(..., "--out", help="HDF5 file to write."),
    from_log: Optional[Path] = typer.Option(None, "--from-log", help="Harvest poses from this log instead."),
    seed: int = typer.Option(0, "--seed", help="Random seed."),
) -> None:
    """Make a library of physically plausible target poses (or harvest them from a log)."""
    library = make_pose_library(embodiment, count, out, from_log, seed)
    typer.echo(f"wrote {len(library)} {embodiment} poses to {out} "
               f"({library.metadata.get('trials', library.metadata.get('states'))} candidates)")


@poses_app.command("info")
def info(
    file: Path = typer.Argument(..., help="A pose library."),
    embodiment: Optional[str] = typer.Option(None, "--embodiment", help="Validate for this embodiment."),
) -> None:
    """Validate a pose file and print its summary as JSON."""
    import h5py

    if embodiment is None:
        try:
            with h5py.File(file, "r") as f:
                embodiment = str(f.attrs.get("embodiment", "op3"))
        except OSError:
            embodiment = "op3"
    print_json(pose_lib.load_pose_library(file, embodiment).summary())


def register(app: typer.Typer) -> None:
    app.add_typer(poses_app, name="poses")
