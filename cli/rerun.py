"""`mbrl rerun RUN --out NEW`: make a run again from the command its run.json recorded.

The recorded command (artifacts.recorded_command: `mbrl` and its arguments, paths relative to
the directory it ran in) is executed again with `--out NEW` in place of its own (and without its
`--force` / `--resume`, and without its `--tensorboard DIR`, whose event files are the original
run's: `rerun --tensorboard NEWDIR` gives the new run its own), from the current directory, so run
it where the original ran (or where the same relative paths hold). The command is the first
sitting's: a run continued with `--resume` is re-made in the same sittings, each resume again
with `--resume` and the values it gave the options a resume may change
(`FinetuneConfig.RESUMABLE`: --steps above all; run.json's "resumes" records them). A `--config-file` is replaced by the file's text as the run
recorded it (written to a temporary file) unless the file still holds that text, so a re-made
run gets the options the original got. The new run's metadata names the record it re-makes
(`rerun_of`: path and sha256). At `--precision fp32` a finetune re-made this way writes the
same metrics.jsonl, wall times aside (tests/cli/test_rerun.py).
"""

from __future__ import annotations

import json
import shlex
import tempfile
from pathlib import Path
from typing import Any, Optional

import typer

from mbrl_tools.core.artifacts import file_sha256, relative_to_cwd, set_invocation
from mbrl_tools.core.errors import MbrlError


def read_record(run: Path) -> tuple[Path, dict[str, Any]]:
    """(path, content) of the run.json of `run` (a run directory or the run.json itself)."""
    path = run / "run.json" if run.is_dir() else run
    if not path.is_file():
        raise MbrlError(
            f"{run}: no run.json (give a run directory of finetune / transfer, or its run.json)"
        )
    try:
        record = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise MbrlError(f"{path}: unreadable ({getattr(exc, 'msg', None) or exc})") from None
    if (
        not isinstance(record, dict)
        or not isinstance(record.get("command"), str)
        or not record["command"].strip()
    ):
        raise MbrlError(f"{path}: records no command to run again")
    return path, record


def _without(args: list[str], option: str, takes_value: bool) -> tuple[list[str], list[str]]:
    """`args` without `option` (and its value: `--out X` or `--out=X`); also the values removed."""
    kept: list[str] = []
    values: list[str] = []
    i = 0
    while i < len(args):
        a = args[i]
        if a == option:
            if takes_value and i + 1 < len(args):
                values.append(args[i + 1])
                i += 1
        elif takes_value and a.startswith(option + "="):
            values.append(a[len(option) + 1 :])
        else:
            kept.append(a)
        i += 1
    return kept, values


def _config_file_sets(record: dict[str, Any], option: str) -> bool:
    """Whether the run's recorded --config-file gives `option` (a key `x_y`, `x-y` or `--x-y`)."""
    options = (record.get("config_file") or {}).get("options")
    return isinstance(options, dict) and any(
        "--" + str(key).lstrip("-").replace("_", "-") == option for key in options
    )


def _at_resume(record_path: Path, record: dict[str, Any], args: list[str], index: int) -> list[str]:
    """`args` (the first sitting's command) with the values resume `index` gave the options that
    may change on --resume (FinetuneConfig.RESUMABLE), where they differ from the first
    sitting's: run.json's "config" is the first sitting's, each "resumes" entry records its
    sitting's. A value the command line cannot give is refused in one line."""
    resumes = record["resumes"]
    resumed = resumes[index].get("config") if isinstance(resumes[index], dict) else None
    first = record.get("config")
    where = f"{record_path}: its resume {index + 1} of {len(resumes)}"
    if not isinstance(resumed, dict) or not isinstance(first, dict):
        raise MbrlError(
            f"{where} records no config (or run.json none), so the values it ran with "
            "(--steps, ...) are unknown; re-make the run's sittings by hand"
        )
    from mbrl_tools.stages.finetune.config import FinetuneConfig

    from .main import load_command

    params = {p.name: p for p in load_command(args[0]).params}
    added: list[str] = []
    for key in FinetuneConfig.RESUMABLE:
        if key not in resumed or resumed[key] == first.get(key) or key not in params:
            continue
        param, value = params[key], resumed[key]
        for name in (*param.opts, *getattr(param, "secondary_opts", ())):
            args, _ = _without(args, name, takes_value=not param.is_flag)
        option = param.opts[0]
        if param.is_flag and isinstance(value, bool):
            given = [option] if value else []
        elif value is not None and not param.is_flag:
            given = [option, str(value)]
        else:
            given = None
        if given is None or (not given and _config_file_sets(record, option)):
            raise MbrlError(
                f"{where} ran with {key}={value!r}, which its command line cannot give; "
                "re-make the run's sittings by hand"
            )
        added += given
    return [*args, *added]


def rerun_sittings(
    record_path: Path,
    record: dict[str, Any],
    out: Path,
    force: bool,
    workdir: Path,
    tensorboard: Path | None = None,
) -> list[list[str]]:
    """The arguments of each sitting of the re-made run: the recorded command with --out `out`
    and `tensorboard` (or no --tensorboard), then one `--resume` per recorded resume, at the
    values that resume gave the options a resume may change. Sitting by sitting, not one
    sitting to the last resume's --steps: the end of a sitting evaluates the policy, which
    shifts the later evaluations' episodes, so only the same sittings make the same run. A
    recorded --config-file becomes a file with the recorded text (in `workdir` when the
    original changed)."""
    from .main import COMMANDS

    try:
        words = shlex.split(record["command"])
    except ValueError as exc:
        raise MbrlError(
            f"{record_path}: its command cannot be split into arguments ({exc})"
        ) from None
    args = words[1:]
    if not args or args[0] not in COMMANDS or args[0] == "rerun":
        raise MbrlError(
            f"{record_path}: its command {record['command']!r} is not an mbrl stage command"
        )
    args, outs = _without(args, "--out", takes_value=True)
    if not outs:
        raise MbrlError(
            f"{record_path}: its command has no --out to replace: {record['command']!r}"
        )
    for flag in ("--force", "--resume"):
        args, _ = _without(args, flag, takes_value=False)
    args, _ = _without(args, "--tensorboard", takes_value=True)  # the original run's events
    if tensorboard is None and _config_file_sets(record, "--tensorboard"):
        raise MbrlError(
            f"{record_path}: its --config-file sets tensorboard, the original run's event files; "
            "pass --tensorboard NEWDIR for the new run's"
        )
    config = record.get("config_file")
    args, files = _without(args, "--config-file", takes_value=True)
    if files:
        if not isinstance(config, dict) or not isinstance(config.get("text"), str):
            raise MbrlError(
                f"{record_path}: its command read --config-file {files[-1]} but the record lacks the "
                "file's text"
            )
        original = Path(files[-1])
        try:
            same = original.is_file() and original.read_text() == config["text"]
        except (OSError, UnicodeDecodeError):
            same = False
        if not same:  # gone or edited since: the text the run was made with
            suffix = {"yaml": ".yaml", "json": ".json"}.get(
                config.get("format"), original.suffix or ".yaml"
            )
            original = workdir / f"config{suffix}"
            original.write_text(config["text"])
        args = [args[0], "--config-file", str(original), *args[1:]]
    resumes = record.get("resumes") or []
    if not isinstance(resumes, list):
        raise MbrlError(f'{record_path}: its "resumes" is not a list')
    common = ["--out", str(out), *(["--tensorboard", str(tensorboard)] if tensorboard else [])]
    return [
        [*args, *common, *(["--force"] if force else [])],
        *(
            [*_at_resume(record_path, record, args, i), *common, "--resume"]
            for i in range(len(resumes))
        ),
    ]


def rerun(
    run: Path = typer.Argument(
        ..., help="A run directory (finetune, transfer) or its run.json.", show_default=False
    ),
    out: Path = typer.Option(
        ..., "--out", help="Where the re-made run goes (refused if it exists, unless --force)."
    ),
    force: bool = typer.Option(False, "--force", help="Replace an existing --out."),
    tensorboard: Optional[Path] = typer.Option(
        None,
        "--tensorboard",
        metavar="DIR",
        help="The new run's TensorBoard directory (the original's --tensorboard is not reused: "
        "its event files are the original run's).",
        show_default=False,
    ),
    dry_run: bool = typer.Option(
        False,
        "--dry-run",
        help="Print the commands that would run (one per sitting), run nothing.",
    ),
) -> None:
    """Make a run again from its run.json: the recorded command, with --out NEW (and a
    resumed run's resumes after it, each with --resume).

    Run it from the directory the original ran in: recorded paths are relative to it. At
    --precision fp32 the re-made run's metrics.jsonl equals the original's (wall times aside).
    """
    record_path, record = read_record(run)
    if out.exists() and not force:
        raise MbrlError(f"--out {out} exists; pass --force to replace it")
    if out.resolve() == record_path.parent.resolve():
        raise MbrlError(f"--out {out} is the run being re-made; give another directory")
    with tempfile.TemporaryDirectory(prefix="mbrl-rerun-") as workdir:
        sittings = rerun_sittings(record_path, record, out, force, Path(workdir), tensorboard)
        if dry_run:
            for args in sittings:
                typer.echo(shlex.join(["mbrl", *args]))
            return
        from .main import main

        rerun_of = {
            "path": relative_to_cwd(str(record_path.absolute())),
            "kind": "run",
            "sha256": file_sha256(record_path),
        }
        for args in sittings:
            typer.echo(f"re-running {record_path}: {shlex.join(['mbrl', *args])}", err=True)
            set_invocation(rerun_of=rerun_of)  # (each command clears the invocation at its end)
            code = main(args)
            if code:
                raise typer.Exit(code)


def register(app: typer.Typer) -> None:
    app.command(
        "rerun",
        short_help="Make a run again from its run.json (the recorded command, a new --out).",
    )(rerun)
