"""`--config-file FILE`: a command's options from a YAML or JSON file.

The file is one mapping whose keys are the command's option names (`batch-size`, with or
without the leading `--`, `_` for `-` accepted); its values become the options' defaults
through click's `default_map`, so they are converted and checked exactly like the same
options typed on the command line, and an option given on the command line wins over the
file. An unknown key is refused in one line naming the nearest option. The file's path,
format, text and parsed options go into every artifact's metadata (`config_file`, through
`artifacts.set_invocation`), so a run records what it was given even after the file changes.

The option is added to the commands of main.CONFIG_FILE_COMMANDS when cli/main.py builds them
(`add_config_file_option`), so no command module declares it. JSON needs nothing; YAML
needs PyYAML (the `config` extra).
"""

from __future__ import annotations

import json
from difflib import get_close_matches
from pathlib import Path
from typing import Any, Optional

import typer
import typer.main

from mbrl_tools.core.artifacts import relative_to_cwd, set_invocation

CONFIG_FILE_HELP = (
    "Options from a YAML or JSON file: one mapping of option names (e.g. batch-size: 64) to "
    "values; options given on the command line win. Recorded in the artifacts' metadata."
)


try:  # typer >= 0.20 carries its own copy of click
    from typer._click.exceptions import UsageError as _UsageError
except ImportError:  # pragma: no cover - older typer on click
    from click.exceptions import UsageError as _UsageError


class ConfigFileError(_UsageError):
    """A config file that cannot be used: `error: --config-file FILE: ...`, exit status 2 (cli/main.py)."""

    def __init__(self, message: str, param_hint: str = "--config-file") -> None:
        super().__init__(f"{param_hint} {message}")


def read_config_file(path: Path) -> tuple[str, str, dict[str, Any]]:
    """(format, text, mapping) of a config file: `.json` as JSON, `.yaml`/`.yml` as YAML."""
    suffix = path.suffix.lower()
    if suffix not in (".json", ".yaml", ".yml"):
        raise ConfigFileError(f"{path}: give a .json, .yaml or .yml file")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigFileError(
            f"{path}: cannot be read ({getattr(exc, 'strerror', None) or exc})"
        ) from None
    if suffix == ".json":
        fmt = "json"
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ConfigFileError(
                f"{path}: not valid JSON (line {exc.lineno}: {exc.msg})"
            ) from None
    else:
        fmt = "yaml"
        try:
            import yaml
        except ImportError:
            raise ConfigFileError(
                f"{path}: reading YAML needs PyYAML (pip install -e '.[config]'), "
                "or give the options as a .json file"
            ) from None
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            where = f"line {mark.line + 1}: " if mark is not None else ""
            raise ConfigFileError(
                f"{path}: not valid YAML ({where}{getattr(exc, 'problem', None) or exc})"
            ) from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigFileError(
            f"{path}: must hold one mapping of option names to values, "
            f"found a {type(data).__name__}"
        )
    return fmt, text, data


def _scalar_or_list(value: Any) -> bool:
    if isinstance(value, list):
        return all(_scalar_or_list(v) and not isinstance(v, list) for v in value)
    return value is None or isinstance(value, (str, int, float, bool))


def default_map(command: Any, path: Path, data: dict[str, Any]) -> dict[str, Any]:
    """The click default_map of `data` for `command`: keys mapped to the options' parameter names;
    an unknown key, an argument, a value that is no scalar or list, is refused in one line."""
    options: dict[str, Any] = {}  # "--batch-size" -> param, "--no-x" -> (param, False)
    for param in command.params:
        if getattr(param, "param_type_name", "") != "option" or param.name == "config_file":
            continue
        for opt in param.opts:
            options[opt] = (param, None)
        for opt in getattr(param, "secondary_opts", ()):
            options[opt] = (param, False)
    out: dict[str, Any] = {}
    for key, value in data.items():
        name = "--" + str(key).lstrip("-").replace("_", "-")
        if name not in options:
            near = get_close_matches(
                name, [o for o in options if o.startswith("--")], n=1, cutoff=0.6
            )
            hint = (
                f"nearest option: {near[0]}"
                if near
                else f"see `{command.name} --help` for the options"
            )
            what = (
                "names another config file"
                if name == "--config-file"
                else "is not an option of this command"
            )
            raise ConfigFileError(f"{path}: key {key!r} {what} ({hint})")
        if not _scalar_or_list(value):
            raise ConfigFileError(
                f"{path}: key {key!r}: give a number, a string, a boolean or a list of them, "
                f"not a {type(value).__name__}"
            )
        param, forced = options[name]
        if forced is False:  # `no-resume: true` -> resume False
            value = not value if isinstance(value, bool) else value
        if param.multiple and not isinstance(value, list):
            value = [value]
        if param.name in out:
            raise ConfigFileError(f"{path}: option {name} is given twice")
        out[param.name] = value
    return out


def _apply(ctx: typer.Context, param: typer.CallbackParam, value: Optional[Path]) -> None:
    """The eager --config-file callback: runs before the other options are read, so the file's
    values become their defaults (ctx.default_map) and the command line still wins."""
    if value is None or ctx.resilient_parsing:
        return
    fmt, text, data = read_config_file(Path(value))
    mapping = default_map(ctx.command, Path(value), data)
    ctx.default_map = {**(ctx.default_map or {}), **mapping}
    set_invocation(
        config_file={
            "path": relative_to_cwd(str(value)),
            "format": fmt,
            "text": text,
            "options": data,
        }
    )


def _option() -> Any:
    """The --config-file click option, built by Typer (so help and types look like every other option)."""
    holder = typer.Typer(add_completion=False)

    @holder.command()
    def _stand_in(
        config_file: Optional[Path] = typer.Option(
            None,
            "--config-file",
            help=CONFIG_FILE_HELP,
            is_eager=True,
            expose_value=False,
            callback=_apply,
            exists=True,
            dir_okay=False,
            show_default=False,
        ),
    ) -> None:
        """Only here to give Typer a signature to build the option from."""

    return next(p for p in typer.main.get_command(holder).params if p.name == "config_file")


def add_config_file_option(command: Any) -> Any:
    """`command` with --config-file as its first option (once)."""
    if not any(p.name == "config_file" for p in command.params):
        command.params.insert(0, _option())
    return command
