"""`--tensorboard DIR`: the metrics of a finetune / transfer run (metrics.jsonl) or of a
train-model run (its evaluations) also as TensorBoard scalars, written while the run goes.

Scalars are tagged `KIND/KEY` (`eval/return_mean`, `learner/critic_loss`, `episode/return`;
train-model: `train/train_loss`, `train/validation_loss`) at step env_steps (train-model: its
gradient step); every number of a record is one scalar (lists, strings, nulls and wall_time
are not). A run's sink follows its metrics.jsonl line by line rather than the stage's records,
so TensorBoard shows what the file holds and nothing else. The writer is torch's own
(`torch.utils.tensorboard`), which needs the `tensorboard` package (the `tensorboard` extra):
whoever looks at the events has it anyway.

Outputs follow the artifact rule: a DIR already holding event files is refused unless
--resume (the events continue: a resumed writer purges the steps after the checkpoint, which
the resumed run writes again) or --force (its event files are replaced). Both the refusal and a
missing `tensorboard` package are said before any work; a --force removes the old event files
only once the stage has started (its --out checks passed and its lock taken: its first record),
so a refused command leaves DIR as it was and writes nothing. An error while writing (a full
disk, a malformed metrics line) is warned about once on stderr and ends the events, not the run.

The option is added to the commands of main.TENSORBOARD_COMMANDS when cli/main.py builds them;
its eager callback only remembers DIR and the click context, and the command opens the sink
(`run_sink()` around finetune's and transfer's progress, `training_sink()` around train-model's),
which reads --out, --resume and --force from that context.
"""

from __future__ import annotations

import json
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator, Optional

import typer
import typer.main

from mbrl_tools.core.errors import MbrlError

TENSORBOARD_HELP = (
    "Also write the metrics as TensorBoard scalars to this directory (needs pip install -e "
    "'.[tensorboard]'); view them with `tensorboard --logdir DIR`."
)
EVENTS = "events.out.tfevents.*"
SKIPPED = ("kind", "env_steps", "step", "wall_time")

_REQUEST: dict[str, Any] = {}  # the current command's context, while its --tensorboard is given

Callback = Callable[[str, dict], None]


def scalars(record: dict[str, Any], kind: Optional[str] = None) -> dict[str, float]:
    """{tag: value} of a record: each finite-or-not number (bools and nulls are not numbers)."""
    kind = kind or str(record.get("kind", "metrics"))
    return {
        f"{kind}/{key}": float(value)
        for key, value in record.items()
        if key not in SKIPPED and isinstance(value, (int, float)) and not isinstance(value, bool)
    }


def _summary_writer() -> Any:
    """torch's SummaryWriter class; refused in one line when the tensorboard package is missing."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        raise MbrlError(
            "--tensorboard needs the tensorboard package: pip install -e '.[tensorboard]'"
        ) from None
    return SummaryWriter


def _writer(logdir: Path, purge_step: Optional[int] = None) -> Any:
    return _summary_writer()(str(logdir), purge_step=purge_step, flush_secs=30)


def check_logdir(logdir: Path, *, resume: bool, force: bool) -> None:
    """Refuse, before any work, a --tensorboard DIR that is a file or holds events of another run
    (unless --resume / --force), and the option itself when the tensorboard package is missing.
    Removes nothing: a --force's old events go at the stage's start (`purge_events`)."""
    if logdir.exists() and not logdir.is_dir():
        raise MbrlError(f"--tensorboard {logdir} is a file, not a directory")
    _summary_writer()
    if _event_files(logdir) and not (resume or force):
        raise MbrlError(
            f"--tensorboard {logdir} holds event files of an earlier run; pass --resume to continue "
            "them, --force to replace them, or give another directory"
        )


def _event_files(logdir: Path) -> list[Path]:
    return sorted(logdir.glob(EVENTS)) if logdir.is_dir() else []


def purge_events(logdir: Path, *, resume: bool, force: bool) -> None:
    """A --force (not --resume) run's start: the event files of the run it replaces go."""
    if force and not resume:
        for path in _event_files(logdir):
            path.unlink()


class WriteGuard:
    """Runs the sink's writes; the first error is warned about once on stderr and ends the writes
    (a sink must not stop a long run over a full disk or a malformed line)."""

    def __init__(self, option: str):
        self.option, self.failed = option, False

    def __call__(self, write: Callable[[], None]) -> None:
        if self.failed:
            return
        try:
            write()
        except Exception as error:  # whatever the writer raises: the run goes on without it
            self._warn(error)

    def close(self, close: Callable[[], None]) -> None:
        """Close the writer even after a failed write (warning only if none was said yet)."""
        try:
            close()
        except Exception as error:
            if not self.failed:
                self._warn(error)

    def _warn(self, error: Exception) -> None:
        self.failed = True
        print(
            f"warning: {self.option} stopped writing ({type(error).__name__}: {error}); "
            "the run goes on",
            file=sys.stderr,
            flush=True,
        )


class MetricsFollower:
    """Writes the lines a run appends to its metrics.jsonl as scalars; after a --resume, only those
    past the checkpoint's env steps (read from run.json's last resume), the writer purging the rest.
    Polls do nothing until `start()` (the stage's first record: its checks passed, its lock taken);
    a --force's old event files are removed then."""

    option = "--tensorboard"

    def __init__(self, metrics: Path, logdir: Path, resume: bool, force: bool = False):
        self.metrics, self.logdir, self.resume, self.force = metrics, logdir, resume, force
        self.offset = 0
        self.after: Optional[int] = None
        self.writer: Any = None
        self.started = False
        self.guard = WriteGuard(self.option)

    def start(self) -> None:
        """The stage has started: from now on polls write."""
        if not self.started:
            self.started = True
            self.guard(self._on_start)

    def _on_start(self) -> None:
        purge_events(self.logdir, resume=self.resume, force=self.force)

    def _open(self) -> None:
        if self.resume:
            try:
                run = json.loads((self.metrics.parent / "run.json").read_text())
                self.after = int(run["resumes"][-1]["env_steps"])
            except (OSError, ValueError, KeyError, IndexError, TypeError):
                self.after = None
        self.writer = self._writer()

    def _writer(self) -> Any:
        """The writer of the scalars (cli/wandb_sink.py's follower opens a W&B run instead)."""
        return _writer(self.logdir, purge_step=None if self.after is None else self.after + 1)

    def write(self, values: dict[str, float], step: int) -> None:
        """One record's scalars at its env step."""
        for tag, value in values.items():
            self.writer.add_scalar(tag, value, step)
        self.writer.flush()

    def poll(self) -> None:
        """Write the complete lines appended since the last poll (once started)."""
        if self.started:
            self.guard(self._poll)

    def _poll(self) -> None:
        if not self.metrics.is_file():
            return
        if self.writer is None:
            self._open()
        with open(self.metrics, "rb") as f:
            f.seek(self.offset)
            chunk = f.read()
        end = chunk.rfind(b"\n") + 1
        for line in chunk[:end].splitlines():
            if not line.strip():
                continue
            record = json.loads(line)
            if record.get("kind") == "finished":  # the run's end marker, not a metric
                continue
            step = record.get("env_steps")
            if not isinstance(step, int) or (self.after is not None and step <= self.after):
                continue
            self.write(scalars(record), step)
        self.offset += end

    def close(self) -> None:
        if self.writer is not None:
            self.guard.close(self.writer.close)


def request_context(ctx: typer.Context, param: typer.CallbackParam, value: Optional[Path]) -> None:
    """The eager --tensorboard callback: remember DIR and the context (its --out, --resume and
    --force are read when the sink opens, after every option has been read)."""
    _REQUEST.clear()
    if value is not None and not ctx.resilient_parsing:
        _REQUEST.update(ctx=ctx, logdir=Path(value))


def _checked_request() -> tuple[Optional[Path], dict[str, Any]]:
    """The command's --tensorboard DIR (None without the option) and parameters, the directory
    checked against --resume / --force before any work (the request dropped if refused)."""
    logdir, params = _requested()
    if logdir is not None:
        try:
            check_logdir(logdir, resume=bool(params.get("resume")), force=bool(params.get("force")))
        except MbrlError:
            _REQUEST.clear()
            raise
    return logdir, params


def _requested() -> tuple[Optional[Path], dict[str, Any]]:
    if "ctx" not in _REQUEST:
        return None, {}
    return _REQUEST["logdir"], _REQUEST["ctx"].params


def run_out(params: dict[str, Any]) -> Path:
    """The run directory of a finetune / transfer command's options (finetune's default too)."""
    out = params.get("out")
    if out is None:
        from types import SimpleNamespace

        from mbrl_tools.stages.finetune import default_out

        out = default_out(
            SimpleNamespace(
                task=params.get("task"), variant=params.get("variant"), seed=params.get("seed")
            )
        )
    return Path(out)


@contextmanager
def run_sink() -> Iterator[Callable[[Callback], Callback]]:
    """For a finetune / transfer run: a function wrapping the stage's callback so each record
    also polls the run's metrics.jsonl into the --tensorboard DIR (no-op without the option);
    the last lines are written and the file closed on leaving, however the run ends."""
    logdir, params = _checked_request()
    if logdir is None:
        yield lambda callback: callback
        return
    resume, force = bool(params.get("resume")), bool(params.get("force"))
    follower = MetricsFollower(run_out(params) / "metrics.jsonl", logdir, resume, force)
    with following(follower, _REQUEST.clear) as tee:
        yield tee


@contextmanager
def following(
    follower: MetricsFollower, done: Callable[[], None]
) -> Iterator[Callable[[Callback], Callback]]:
    """A function wrapping a stage's callback so that each record, from the first one that is
    not a warning (a warning may come before the stage's checks and lock), starts and polls
    `follower`; on leaving, however the run ends, the last lines are polled, the follower
    closed and `done` called. The --tensorboard and --wandb run sinks share it."""

    def tee(callback: Callback) -> Callback:
        def both(kind: str, record: dict) -> None:
            callback(kind, record)
            if kind != "warning":
                follower.start()
                follower.poll()

        return both

    try:
        yield tee
    finally:
        try:
            follower.poll()
        finally:
            follower.close()
            done()


@contextmanager
def training_sink() -> Iterator[Callable[[Callback], Callback]]:
    """For train-model: its evaluation records (those of the checkpoint's training history) as
    `train/KEY` scalars at their step; after a --resume the steps past the first new one are purged."""
    logdir, params = _checked_request()
    if logdir is None:
        yield lambda callback: callback
        return
    resume, force = bool(params.get("resume")), bool(params.get("force"))
    state: dict[str, Any] = {}
    guard = WriteGuard("--tensorboard")

    def write(record: dict) -> None:
        if "writer" not in state:
            state["writer"] = _writer(logdir, purge_step=int(record["step"]) if resume else None)
        for tag, value in scalars(record, "train").items():
            state["writer"].add_scalar(tag, value, int(record["step"]))
        state["writer"].flush()

    def tee(callback: Callback) -> Callback:
        def both(kind: str, record: dict) -> None:
            callback(kind, record)
            if "started" not in state:  # train-model's records come under its lock, past its checks
                state["started"] = True
                guard(lambda: purge_events(logdir, resume=resume, force=force))
            if kind == "eval":
                guard(lambda: write(record))

        return both

    try:
        yield tee
    finally:
        if "writer" in state:
            guard.close(state["writer"].close)
        _REQUEST.clear()


def _option() -> Any:
    holder = typer.Typer(add_completion=False)

    @holder.command()
    def _stand_in(
        tensorboard: Optional[Path] = typer.Option(
            None,
            "--tensorboard",
            help=TENSORBOARD_HELP,
            is_eager=True,
            expose_value=False,
            callback=request_context,
            file_okay=False,
            show_default=False,
        ),
    ) -> None:
        """Only here to give Typer a signature to build the option from."""

    return next(p for p in typer.main.get_command(holder).params if p.name == "tensorboard")


def add_tensorboard_option(command: Any) -> Any:
    """`command` with --tensorboard DIR as its last option (once)."""
    if not any(p.name == "tensorboard" for p in command.params):
        command.params.append(_option())
    return command
