"""Entry point of the `mbrl` command: assembles the stage commands into one Typer app.

Each stage lives in its own module exposing `register(app)`; library errors
(`MbrlError`) become a one-line message and exit status 2, never a traceback.
"""

from __future__ import annotations

import importlib
import os
import signal
import sys
from typing import Any

# Before any stage imports torch (its OpenMP runtime reads this once, at load): waiting
# threads spin for 1,000 iterations instead of libgomp's 300,000 before they sleep. With the
# default, two mbrl commands on the same 2 cores (a plan-eval beside a finetune) each ran
# 8-28x slower than alone; with 1,000, 1.8x. The price: a lone 2-thread process's small
# learned-model ops wait longer for sleeping threads (SMC S 250: 42 -> 54 ms/action).
# `benchmarks/workers.py --contention` measures both. A user's own GOMP_SPINCOUNT wins.
os.environ.setdefault("GOMP_SPINCOUNT", "1000")

import typer

from mbrl_tools.core.errors import MbrlError

app = typer.Typer(
    name="mbrl",
    help="Model-based planning and planner amortization for continuous control. "
         "Global options: --debug (anywhere) shows the Python traceback of a failure; "
         "--version prints the versions of mbrl-tools and the packages results depend on.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

_STAGES = ("tasks", "collect", "data", "poses", "train_model", "model_eval",
           "train_proposal", "plan_eval", "finetune", "transfer", "transfer_compare", "plot", "runs_table",
           "video", "report", "export", "doctor")

for _stage in _STAGES:
    try:
        _module = importlib.import_module(f"cli.{_stage}")
    except ModuleNotFoundError as exc:
        if exc.name != f"cli.{_stage}":
            raise
        continue
    _module.register(app)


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
        if (isinstance(info.exc_value, KeyboardInterrupt) and state["signum"] is not None
                and state["redelivered"] < 10):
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

    return (f"mbrl-tools {of('mbrl-tools')} (torch {of('torch')}, mujoco {of('mujoco')}, "
            f"dm-control {of('dm-control')}, Python {sys.version.split()[0]})")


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
    try:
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
        typer.echo(f"error: unexpected {type(exc).__name__}: {_one_line(exc)} "
                   "(rerun with --debug for the traceback, and please report it)", err=True)
        return 2


def console_main() -> None:
    code = main(keep_handlers=True)
    # The command is over: a Ctrl-C during the interpreter's exit (atexit joins worker threads)
    # has nothing left to stop, and would only print a KeyboardInterrupt traceback.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    sys.exit(code)
