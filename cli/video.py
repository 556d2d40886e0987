"""`mbrl video`: render episodes of a behaviour policy (tracking camera, GTTP ghost, overlay)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Optional

import typer

# This command renders: mujoco and dm_control pick their GL backend when first imported (next lines),
# so the headless default is set here, in `mbrl video`'s own process, unless the user chose one.
os.environ.setdefault("MUJOCO_GL", "egl")

from .common import CONFIG_HELP, EPISODE_STEPS_HELP, console, progress, task_config
from mbrl_tools.core.outputs import check_not_inputs, check_out, sidecar_path, spec_parents
from mbrl_tools.stages.video import VideoJob, make_video


def video(
    task: str = typer.Option(..., "--task", help="Task name (see `mbrl tasks`)."),
    policy: str = typer.Option(
        ...,
        "--policy",
        help="Behaviour policy spec: gaussian:STD, uniform, checkpoint:PATH "
        "(samples a proposal), run:DIR|POLICY.pt (the amortized policy's mean), "
        "planner:NAME,model=...,proposal=...,samples=S,horizon=H (NAME and the keys: `mbrl collect "
        "--help`).",
    ),
    out: Path = typer.Option(
        ...,
        "--out",
        help="MP4 file to write (H.264); a sidecar F.mp4.json records "
        "the episodes, the policy's checkpoints (sha256) and the command.",
    ),
    episodes: int = typer.Option(1, "--episodes", help="Episodes to render, one after another."),
    seed: int = typer.Option(
        0, "--seed", help="Base seed: episode i starts as episode i of `mbrl collect --seed S`."
    ),
    episode_steps: Optional[int] = typer.Option(None, "--episode-steps", help=EPISODE_STEPS_HELP),
    config: Optional[list[str]] = typer.Option(None, "--config", help=CONFIG_HELP),
    width: int = typer.Option(480, "--width", help="Frame width in pixels (even)."),
    height: int = typer.Option(360, "--height", help="Frame height in pixels (even)."),
    ghost: bool = typer.Option(
        True, "--ghost/--no-ghost", help="GTTP: show the target pose as a translucent ghost."
    ),
    overlay: bool = typer.Option(
        True, "--overlay/--no-overlay", help="Write episode, step, reward and return on each frame."
    ),
    distance: Optional[float] = typer.Option(
        None,
        "--camera-distance",
        help="Camera distance to the torso in metres (default: the task's, set by the robot's "
        "size in the task registry: 3.5 for the Ant, 1.4 for the OP3).",
    ),
    azimuth: float = typer.Option(135.0, "--camera-azimuth", help="Camera azimuth in degrees."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing --out."),
) -> None:
    """Render episodes of any behaviour policy to an MP4, with a camera that tracks the robot,
    the GTTP target as a ghost and an overlay of step, reward and return. Sets up headless
    OpenGL itself (EGL, else OSMesa). Needs the \\[video] extra (av, pillow)."""
    check_out(out, force)
    check_not_inputs(
        {"--out": [out, sidecar_path(out)]}, {"--policy": [p["path"] for p in spec_parents(policy)]}
    )
    job = VideoJob(
        task,
        policy,
        str(out),
        episodes,
        seed,
        tuple(sorted(task_config(episode_steps, config).items())),
        width,
        height,
        ghost,
        overlay,
        distance,
        azimuth,
    )
    with progress() as bar:
        handle = bar.add_task(f"video {task}", total=None, status="")
        last = [0]

        def on_frame(done: int, total: int, status: str) -> None:
            bar.update(handle, completed=done, total=total, status=status)
            if (
                not console.is_terminal
                and done > last[0]
                and (done == total or done - last[0] >= max(1, total // 10))
            ):
                last[0] = done
                console.print(f"frame {done}/{total}: {status}", highlight=False)

        meta = make_video(job, on_frame)
    returns = ", ".join(f"{e['return']:.1f}" for e in meta["episodes"])
    typer.echo(
        f"saved {out}: {meta['frames']} frames at {meta['fps']:.1f} fps, {width}x{height}, "
        f"GL {meta['gl_backend']}; returns {returns}"
    )


def register(app: typer.Typer) -> None:
    app.command(
        "video",
        short_help="Render episodes of a policy to MP4 (tracking camera, GTTP ghost, overlay).",
    )(video)
