"""`--wandb PROJECT`: the metrics of a finetune / transfer run (metrics.jsonl) or of a train-model
run (its evaluations) also logged to Weights & Biases, while the run goes.

The same scalars as `--tensorboard` (cli/tensorboard.py, whose metrics.jsonl follower this
reuses): each record is one W&B history row of `KIND/KEY` values plus its `env_steps`
(train-model: `step`), the x-axis of every chart (`define_metric`). The W&B run is named after
the run directory (or the checkpoint) and carries the command's options as its config. A
--resume starts a new W&B run in the same group with the lines after the checkpoint (W&B
cannot take back the steps the resumed run writes again). Where to log is W&B's own business:
`wandb login`, or WANDB_MODE=offline to write local files (`wandb sync` uploads them later).
Needs the `wandb` package (the `wandb` extra), checked before any work. Nothing is logged for a
command refused before its stage started (its first record), and an error while logging is
warned about once on stderr and ends the logging, not the run.
"""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator, Optional

import typer
import typer.main

from .tensorboard import Callback, MetricsFollower, WriteGuard, following, run_out, scalars
from mbrl_tools.core.errors import MbrlError

WANDB_HELP = (
    "Also log the metrics to this Weights & Biases project (needs pip install -e '.\\[wandb]'; "
    "`wandb login`, or WANDB_MODE=offline for local files to `wandb sync` later)."
)

_REQUEST: dict[str, Any] = {}  # the current command's context, while its --wandb is given


def _init(project: str, name: str, params: dict[str, Any], step: str) -> Any:
    """A W&B run whose charts use `step` as their x-axis."""
    import wandb

    config = {k: str(v) if isinstance(v, Path) else v for k, v in params.items()}
    run = wandb.init(project=project, name=name, group=name, config=config, reinit="create_new")
    run.define_metric(step)
    run.define_metric("*", step_metric=step)
    return run


class WandbFollower(MetricsFollower):
    """MetricsFollower logging each record of metrics.jsonl as one W&B row at its env_steps."""

    option = "--wandb"

    def __init__(self, metrics: Path, project: str, params: dict[str, Any]):
        super().__init__(metrics, metrics.parent, bool(params.get("resume")))
        self.project, self.params = project, params

    def _writer(self) -> Any:
        return _init(self.project, self.metrics.parent.name, self.params, "env_steps")

    def write(self, values: dict[str, float], step: int) -> None:
        self.writer.log({**values, "env_steps": step})

    def close(self) -> None:
        if self.writer is not None:
            self.guard.close(self.writer.finish)


def request_context(ctx: typer.Context, param: typer.CallbackParam, value: Optional[str]) -> None:
    """The eager --wandb callback: remember PROJECT and the context (read when the sink opens)."""
    _REQUEST.clear()
    if value is not None and not ctx.resilient_parsing:
        _REQUEST.update(ctx=ctx, project=value)


@contextmanager
def run_sink() -> Iterator[Callable[[Callback], Callback]]:
    """For a finetune / transfer run: wraps the stage's callback so each record also polls the
    run's metrics.jsonl into W&B (no-op without --wandb); the run finishes however it ends."""
    if "ctx" not in _REQUEST:
        yield lambda callback: callback
        return
    _check_installed()
    params = _REQUEST["ctx"].params
    follower = WandbFollower(run_out(params) / "metrics.jsonl", _REQUEST["project"], params)
    with following(follower, _REQUEST.clear) as tee:
        yield tee


@contextmanager
def training_sink() -> Iterator[Callable[[Callback], Callback]]:
    """For train-model: its evaluation records as `train/KEY` rows at their `step`."""
    if "ctx" not in _REQUEST:
        yield lambda callback: callback
        return
    _check_installed()
    project, params, state = _REQUEST["project"], _REQUEST["ctx"].params, {}
    name = Path(params["out"]).name
    guard = WriteGuard("--wandb")

    def log(record: dict) -> None:
        if "run" not in state:
            state["run"] = _init(project, name, params, "step")
        state["run"].log({**scalars(record, "train"), "step": int(record["step"])})

    def tee(callback: Callback) -> Callback:
        def both(kind: str, record: dict) -> None:
            callback(kind, record)
            if kind == "eval":
                guard(lambda: log(record))

        return both

    try:
        yield tee
    finally:
        if "run" in state:
            guard.close(state["run"].finish)
        _REQUEST.clear()


def _check_installed() -> None:
    """Refuse --wandb at once, before any work, when the package is missing."""
    try:
        import wandb  # noqa: F401
    except ImportError:
        _REQUEST.clear()
        raise MbrlError("--wandb needs the wandb package: pip install -e '.[wandb]'") from None


def add_wandb_option(command: Any) -> Any:
    """`command` with --wandb PROJECT as its last option (once)."""
    if any(p.name == "wandb" for p in command.params):
        return command
    holder = typer.Typer(add_completion=False)

    @holder.command()
    def _stand_in(
        wandb: Optional[str] = typer.Option(
            None,
            "--wandb",
            metavar="PROJECT",
            help=WANDB_HELP,
            is_eager=True,
            expose_value=False,
            callback=request_context,
            show_default=False,
        ),
    ) -> None:
        """Only here to give Typer a signature to build the option from."""

    command.params.append(
        next(p for p in typer.main.get_command(holder).params if p.name == "wandb")
    )
    return command
