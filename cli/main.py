"""Entry point of the `mbrl` command: the stage commands as one Typer app.

Each stage lives in its own module exposing `register(app)`, imported only when its command is
resolved (LazyGroup), so that `mbrl --help`, `--version` and `doctor` do not pay for torch,
mujoco and every stage at start-up; library errors
(`MbrlError`) become a one-line message and exit status 2, never a traceback.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import os
import re
import signal
import sys
from difflib import get_close_matches
from typing import Any

# Before any stage imports torch (its OpenMP runtime reads this once, at load): waiting
# threads spin for 1,000 iterations instead of libgomp's 300,000 before they sleep. With the
# default, two mbrl commands on the same 2 cores (a plan-eval beside a finetune) each ran
# 8-28x slower than alone; with 1,000, 1.8x. The price: a lone 2-thread process's small
# learned-model ops wait longer for sleeping threads (SMC S 250: 42 -> 54 ms/action).
# `benchmarks/workers.py --contention` measures both. A user's own GOMP_SPINCOUNT wins.
os.environ.setdefault("GOMP_SPINCOUNT", "1000")

import typer
import typer.main
from typer.core import TyperCommand, TyperGroup

from mbrl_tools.core.errors import MbrlError

try:  # typer >= 0.20 carries its own copy of click, with Exit and Abort in typer.exceptions
    from typer._click import exceptions as _ce

    _EXIT: tuple = (typer.Exit,)
    _ABORT: tuple = (typer.Abort,)
except ImportError:  # pragma: no cover - older typer on click
    from click import exceptions as _ce

    _EXIT = (_ce.Exit,)
    _ABORT = (_ce.Abort,)
_NO_ARGS = getattr(_ce, "NoArgsIsHelpError", ())
_USAGE = _ce.UsageError
_CLICK = _ce.ClickException

# Every command: name -> (its module under cli/, the line `mbrl --help` shows for it). A command's
# module (and with it torch, mujoco, dm_control: seconds) is imported only when that command runs or
# shows its own --help, so `mbrl --help`, `--version` and the light commands start in a fraction of
# a second. Each module's `register(app)` stays the source of its options; tests/cli/test_lazy_cli.py
# holds these lines equal to the ones the modules register. The order is the one `--help` lists.
COMMANDS: dict[str, tuple[str, str]] = {
    "tasks": ("tasks", "List the tasks and their observation/action specs."),
    "checkpoints": ("checkpoints", "List the built-in checkpoints (builtin:NAME)."),
    "collect": (
        "collect",
        "Log episodes of a behaviour policy (noise, proposal or planner) to HDF5.",
    ),
    "train-model": ("train_model", "Train a structured dynamics (+ kinematics) model from logs."),
    "join-ensemble": (
        "join_ensemble",
        "Join single dynamics models, each trained apart, into one ensemble.",
    ),
    "model-eval": (
        "model_eval",
        "Open-loop error of a dynamics model by horizon and group, vs baselines.",
    ),
    "train-proposal": ("train_proposal", "Train a task-agnostic proposal by behavioural cloning."),
    "plan-eval": (
        "plan_eval",
        "Planner results table: SMC/CEM/MPPI x simulator/learned model x proposal.",
    ),
    "finetune": ("finetune", "Learn a policy with MPO / MPO+BC from actor data (a run directory)."),
    "transfer": ("transfer", "Finetune on a target task from a source model and/or proposal."),
    "rerun": ("rerun", "Make a run again from its run.json (the recorded command, a new --out)."),
    "transfer-compare": (
        "transfer_compare",
        "The paper's transfer comparison: 8 rows x seeds, one table, one plot.",
    ),
    "plot": ("plot", "Plots: learning curves, plan-eval bars, model-eval error by horizon."),
    "runs-table": (
        "runs_table",
        "Final / AUC returns of runs, mean ± s.e. over seeds, and their curves.",
    ),
    "video": (
        "video",
        "Render episodes of a policy to MP4 (tracking camera, GTTP ghost, overlay).",
    ),
    "report": ("report", "Self-contained HTML report: plots, video, artifacts, lineage, commands."),
    "export": (
        "export",
        "Export a policy/proposal to TorchScript or ONNX (verified against torch).",
    ),
    "doctor": ("doctor", "This machine: CPU, bf16 speed, auto precision, threads, GL, extras."),
    "data": ("data", "Inspect HDF5 logs."),
    "poses": ("poses", "Build and inspect GTTP pose libraries."),
}
# The commands that take --config-file FILE (their options from YAML or JSON: cli/config_file.py).
CONFIG_FILE_COMMANDS = ("finetune", "transfer", "train-model", "plan-eval")
# The commands that take --tensorboard DIR (their metrics as TensorBoard scalars: cli/tensorboard.py).
TENSORBOARD_COMMANDS = ("finetune", "transfer", "train-model")
# The commands that take --wandb PROJECT (the same scalars logged to W&B: cli/wandb_sink.py).
WANDB_COMMANDS = TENSORBOARD_COMMANDS


def hide_flag_placeholders() -> None:
    """Help rows of flags without a value placeholder: `--force`, not `--force <bool>`.

    A flag (`--force`, `--value-bootstrap/--no-value-bootstrap`, a counted option) takes no
    value (`--force true` is refused), but typer's rich help (0.2x) prints its type in the
    placeholder column, where its plain help and click's print none. This makes typer's
    options report no display type for a flag; every other option keeps its own (`<int>`, a
    metavar). Idempotent; a typer without `TyperOption.display_type_rich` (older releases,
    whose rich help skips BOOLEAN itself) is left alone."""
    option = typer.core.TyperOption
    shown = getattr(option, "display_type_rich", None)
    if shown is None or getattr(shown, "hides_flags", False):
        return

    def display_type_rich(self: Any, ctx: Any) -> str | None:
        if getattr(self, "is_flag", False) or getattr(self, "count", False):
            return None
        return shown(self, ctx)

    display_type_rich.hides_flags = True  # type: ignore[attr-defined]
    option.display_type_rich = display_type_rich


hide_flag_placeholders()


def _available(module: str) -> bool:
    """Whether cli/<module>.py exists (a trimmed install may lack a stage), without importing it."""
    return importlib.util.find_spec(f"{__package__}.{module}") is not None


_LIST_ITEM = re.compile(r"^([-*] |\d+\. )")


def reflow_help(text: str | None) -> str | None:
    """A command's docstring with the line breaks inside each paragraph removed.

    Typer's help rewraps a command's first paragraph to the terminal but keeps the source
    line breaks of the others, which then show as ragged lines. A line that starts a list
    item (`- `, `* `, `1. `) keeps its own line; an indented paragraph (a command example)
    is kept as it is.
    """
    if not text:
        return text
    paragraphs = []
    for paragraph in inspect.cleandoc(text).split("\n\n"):
        if paragraph[:1].isspace():
            paragraphs.append(paragraph)
            continue
        lines: list[str] = []
        for line in paragraph.splitlines():
            if lines and not _LIST_ITEM.match(line):
                lines[-1] = f"{lines[-1]} {line.strip()}"
            else:
                lines.append(line.rstrip())
        paragraphs.append("\n".join(lines))
    return "\n\n".join(paragraphs)


def load_command(name: str) -> Any:
    """The click command of `name`, built from its module's `register(app)`: the module is imported now."""
    module = importlib.import_module(f"{__package__}.{COMMANDS[name][0]}")
    holder = typer.Typer(add_completion=False)
    module.register(holder)
    command = typer.main.get_group(holder).commands[name]
    command.help = reflow_help(command.help)
    if name in CONFIG_FILE_COMMANDS:  # --config-file FILE: cli/config_file.py
        from .config_file import add_config_file_option

        add_config_file_option(command)
    if name in TENSORBOARD_COMMANDS:
        from .tensorboard import add_tensorboard_option

        add_tensorboard_option(command)
    if name in WANDB_COMMANDS:
        from .wandb_sink import add_wandb_option

        add_wandb_option(command)
    return command


class LazyGroup(TyperGroup):
    """The `mbrl` group: lists every command of COMMANDS, imports a command's module only when it is
    resolved to run (or to show its own --help). Its own help shows stand-ins carrying the short help."""

    _listing = False

    def list_commands(self, ctx: Any) -> list[str]:
        return [name for name, (module, _) in COMMANDS.items() if _available(module)]

    def get_command(self, ctx: Any, cmd_name: str) -> Any:
        if cmd_name in self.commands:
            return self.commands[cmd_name]
        if cmd_name not in COMMANDS or not _available(COMMANDS[cmd_name][0]):
            return None
        if self._listing:  # `mbrl --help`: the name and its line are enough
            return TyperCommand(cmd_name, short_help=COMMANDS[cmd_name][1])
        self.commands[cmd_name] = command = load_command(cmd_name)
        return command

    def format_help(self, ctx: Any, formatter: Any) -> None:
        self._listing = True
        try:
            super().format_help(ctx, formatter)
        finally:
            self._listing = False

    def resolve_command(self, ctx: Any, args: list[str]) -> Any:
        try:
            return self._click_resolve_command(ctx, args)
        except (
            _ce.UsageError
        ) as exc:  # a typo: suggest the close names (TyperGroup looks only at loaded ones)
            matches = get_close_matches(args[0], self.list_commands(ctx)) if args else []
            if matches:
                exc.message = f"{exc.message.rstrip('.')}. Did you mean {', '.join(repr(m) for m in matches)}?"
            raise


app = typer.Typer(
    name="mbrl",
    cls=LazyGroup,
    help="Model-based planning and planner amortization for continuous control. "
    "Global options: --debug (anywhere) shows the Python traceback of a failure; "
    "--version prints the versions of mbrl-tools and the packages results depend on.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _group() -> None:
    """The group itself does nothing; its commands come from COMMANDS."""


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


STOP_GRACE_S = 5.0  # after a stop signal, the clean-up's time during which more are ignored


def _stop_on_signals() -> tuple[dict[str, Any], dict[int, Any]]:
    """SIGINT and SIGTERM both stop a command as Ctrl-C does (KeyboardInterrupt: workers and
    actors stopped, files closed, resumable). More signals within STOP_GRACE_S of the one that
    raised (a second Ctrl-C, a Ctrl-C to the whole process group, a SIGTERM beside it) are
    ignored instead of interrupting the clean-up with an `Exception ignored ...
    KeyboardInterrupt` traceback; a later one raises again (a clean-up that hangs can still be
    stopped). An interrupt that Python swallows because it landed in a finaliser or weakref
    callback (it printed that traceback and the command went on) is delivered again instead.
    A signal the process was started ignoring (nohup, a parent's choice) stays ignored.
    Returns (the state: which signal came, the previous handlers to restore; key 0: the
    previous sys.unraisablehook)."""
    import time

    state: dict[str, Any] = {"signum": None, "at": -STOP_GRACE_S, "redelivered": 0}

    def handler(signum: int, frame: Any) -> None:
        if time.monotonic() - state["at"] < STOP_GRACE_S:
            return  # stopping is under way
        state["signum"], state["at"] = signum, time.monotonic()
        raise KeyboardInterrupt

    hook = sys.unraisablehook

    def unraisable(info: Any) -> None:
        if (
            isinstance(info.exc_value, KeyboardInterrupt)
            and state["signum"] is not None
            and state["redelivered"] < 10
        ):
            state["redelivered"] += 1
            state["at"] = -STOP_GRACE_S
            signal.raise_signal(state["signum"])  # the handler raises again, at the next bytecode
            return
        hook(info)

    previous: dict[int, Any] = {0: hook}
    sys.unraisablehook = unraisable
    for signum in (signal.SIGINT, signal.SIGTERM):
        try:
            if signal.getsignal(signum) is not signal.SIG_IGN:
                previous[signum] = signal.signal(signum, handler)
        except (ValueError, OSError):  # not the main thread: leave the handlers alone
            pass
    return state, previous


def _stopped(state: dict[str, Any]) -> int:
    """The one line and exit status of a stopped command: 143 after SIGTERM (128 + 15), else 130."""
    if state["signum"] == signal.SIGTERM:
        typer.echo("error: terminated (SIGTERM)", err=True)
        return 143
    typer.echo("error: interrupted", err=True)
    return 130


def version_line() -> str:
    """`mbrl --version`: this package's version and those of the packages results depend on."""
    from importlib.metadata import PackageNotFoundError, version

    def of(name: str) -> str:
        try:
            return version(name)
        except PackageNotFoundError:
            return "not installed"

    return (
        f"mbrl-tools {of('mbrl-tools')} (torch {of('torch')}, mujoco {of('mujoco')}, "
        f"dm-control {of('dm-control')}, Python {sys.version.split()[0]})"
    )


def main(argv: list[str] | None = None, *, keep_handlers: bool = False) -> int:
    """Run the app; returns (and, as a console script, exits with) the status code.

    One error path for every failure: `error: ...` (one line) on stderr and exit status 2,
    130 on Ctrl-C (143 on SIGTERM, handled alike); usage errors (a bad option type, a missing option) included. No
    Python traceback unless the global `--debug` option is given (anywhere in argv).
    `keep_handlers`: leave the SIGINT/SIGTERM handlers installed on return (the console
    script, which exits next); in-process callers get their own handlers back.
    """
    args = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in args
    args = [a for a in args if a != "--debug"]
    if args[:1] == ["--version"]:
        typer.echo(version_line())
        return 0
    if hasattr(
        signal, "SIGXFSZ"
    ):  # a file-size limit (ulimit -f): EFBIG, said in one line, not a core dump
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    state, previous = _stop_on_signals()
    try:
        return _main(args, debug, state)
    finally:
        for signum, handler in previous.items():
            if keep_handlers:
                break
            if signum == 0:
                sys.unraisablehook = handler
            else:
                signal.signal(signum, handler)


def _main(args: list[str], debug: bool, state: dict[str, Any]) -> int:
    from mbrl_tools.core.artifacts import set_invocation

    set_invocation(["mbrl", *args])  # what artifacts record as their command (in-process calls too)
    try:
        return _run(args, debug, state)
    finally:
        set_invocation()


def _run(args: list[str], debug: bool, state: dict[str, Any]) -> int:
    try:
        if any("builtin:" in a for a in args):  # --model builtin:ant-walk etc.: core/builtin.py
            from mbrl_tools.core.builtin import expand_args

            args = expand_args(args)
        result = app(args=args, prog_name="mbrl", standalone_mode=False)
        if result == 130:
            return _stopped(state)
        return result if isinstance(result, int) and not isinstance(result, bool) else 0
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except _EXIT as exc:
        if exc.exit_code == 130:  # typer turns Ctrl-C inside a command into Exit(130)
            return _stopped(state)
        return exc.exit_code
    except _NO_ARGS:  # `mbrl` or `mbrl data` alone: typer has printed the help
        return 0
    except _USAGE as exc:
        command = exc.ctx.command_path if exc.ctx else "mbrl"
        typer.echo(f"error: {_one_line(exc.format_message())} (see `{command} --help`)", err=True)
        return 2
    except _CLICK as exc:
        typer.echo(f"error: {_one_line(exc.format_message())}", err=True)
        return 2
    except MbrlError as exc:
        if debug:
            raise
        typer.echo(f"error: {_one_line(exc)}", err=True)
        return 2
    except (KeyboardInterrupt, *_ABORT):
        if debug:
            raise
        return _stopped(state)
    except BrokenPipeError:  # `mbrl ... | head`
        return 0
    except Exception as exc:  # noqa: BLE001 - the last line of defence: still one line
        if debug:
            raise
        from mbrl_tools.core.writes import disk_full_line

        full = disk_full_line(exc)  # a write no stage wrapped: still said as a full disk
        if full is not None:
            typer.echo(f"error: {full}", err=True)
            return 2
        typer.echo(
            f"error: unexpected {type(exc).__name__}: {_one_line(exc)} "
            "(rerun with --debug for the traceback, and please report it)",
            err=True,
        )
        return 2


def console_main() -> None:
    code = main(keep_handlers=True)
    # The command is over: a Ctrl-C or SIGTERM during the interpreter's exit (atexit joins
    # worker threads, multiprocessing's finalisers release its semaphores) has nothing left to
    # stop, and would only print a KeyboardInterrupt traceback and cut those finalisers short
    # (the resource tracker's `leaked semaphore` warning). An ignored signal is not redelivered.
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, signal.SIG_IGN)
    sys.unraisablehook = sys.__unraisablehook__
    sys.exit(code)
