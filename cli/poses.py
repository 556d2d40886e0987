"""`mbrl poses build|info`: target-pose libraries of the go-to-target-pose tasks."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from .common import at_least, input_files, output_file, print_json
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.outputs import check_not_inputs
from mbrl_tools.envs import poses as pose_lib
from mbrl_tools.envs.embodiments import EMBODIMENTS
from mbrl_tools.stages.poses import make_pose_library

MAX_POSES = 1_000_000  # the shipped libraries hold 3,000 (ant) and 2,000 (op3) poses

poses_app = typer.Typer(help="Build and inspect GTTP pose libraries.", no_args_is_help=True)


@poses_app.command("build")
def build(
    embodiment: str = typer.Option(..., "--embodiment", help=f"{' or '.join(EMBODIMENTS)}."),
    count: int = typer.Option(..., "--count", help="Number of poses."),
    out: Path = typer.Option(..., "--out", help="HDF5 file to write."),
    from_log: Optional[Path] = typer.Option(
        None, "--from-log", help="Harvest poses from this log instead."
    ),
    seed: int = typer.Option(0, "--seed", help="Random seed."),
    force: bool = typer.Option(False, "--force", help="Replace an existing --out pose library."),
) -> None:
    """Make a library of physically plausible target poses (or harvest them from a log)."""
    at_least("--count", count, 1)
    if count > MAX_POSES:
        raise MbrlError(
            f"--count {count} is more than {MAX_POSES:,} poses, the most one library is built with "
            "(every candidate is held in memory; the shipped libraries hold 2,000-3,000)"
        )
    at_least("--seed", seed, 0)
    output_file(out, force=force)
    if from_log is not None:
        input_files("--from-log", [from_log])
        check_not_inputs({"--out": out}, {"--from-log": from_log})
    _check_existing_kind(out)
    library = make_pose_library(embodiment, count, out, from_log, seed)
    typer.echo(
        f"wrote {len(library)} {embodiment} poses to {out} "
        f"({library.metadata.get('trials', library.metadata.get('states'))} candidates)"
    )


def _check_existing_kind(out: Path) -> None:
    """--force replaces a pose library, never another kind of artifact (a log, a checkpoint)."""
    import h5py

    if not out.exists():
        return
    try:
        with h5py.File(out, "r") as f:
            kind = f.attrs.get("format", f.attrs.get("schema"))
        if kind != pose_lib.FORMAT:
            raise MbrlError(
                f"{out} is a {kind or 'foreign HDF5'} file, not a pose library; refusing to replace it"
            )
    except OSError:
        raise MbrlError(f"{out} exists and is not a pose library; refusing to replace it") from None


@poses_app.command("info")
def info(
    file: Path = typer.Argument(..., help="A pose library."),
    embodiment: Optional[str] = typer.Option(
        None, "--embodiment", help="Validate for this embodiment."
    ),
) -> None:
    """Validate a pose file and print its summary as JSON."""
    if embodiment is None:
        embodiment = pose_lib.library_embodiment(file)
    print_json(pose_lib.load_pose_library(file, embodiment).summary())


def register(app: typer.Typer) -> None:
    app.add_typer(poses_app, name="poses")
