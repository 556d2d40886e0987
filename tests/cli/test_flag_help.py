"""`--help` rows: a flag shows no value placeholder (it takes none), every other option its own."""

import re

import pytest

from cli.main import COMMANDS, load_command

TYPE = re.compile(r"^<.+>$|^BOOLEAN$")  # typer's placeholder of a type: <int>, <path>, <bool>


def _commands():
    """(argv to the command, its click command) for every command and group subcommand."""
    for name in COMMANDS:
        command = load_command(name)
        yield (name,), command
        for sub, subcommand in getattr(command, "commands", {}).items():
            yield (name, sub), subcommand


def _rows(out: str) -> dict[str, list[str]]:
    """The first line of each option's help row: its first name -> the cells after it."""
    rows = {}
    for line in out.splitlines():
        cells = line.strip().strip("│").split()
        if cells[:1] == ["*"]:
            cells = cells[1:]
        if cells and cells[0].startswith("-"):
            for name in cells[0].split(","):  # aliases share a cell: --device,--learner-device
                rows[name] = cells[1:]
    return rows


def _type_cell(option, cells: list[str]) -> str | None:
    """The cell after the option's names in its row (the placeholder column, or help text)."""
    names = {*option.opts, *option.secondary_opts}
    rest = [c for c in cells if not set(c.split(",")) <= names]
    return rest[0] if rest else None


@pytest.mark.parametrize(
    "argv,command", list(_commands()), ids=lambda v: " ".join(v) if isinstance(v, tuple) else ""
)
def test_flags_show_no_placeholder_and_valued_options_do(mbrl, monkeypatch, argv, command):
    monkeypatch.setenv("COLUMNS", "400")  # one help row per line's start, no wrapping of names
    code, out, err = mbrl(*argv, "--help")
    assert code == 0, err
    rows = _rows(out)
    assert "--help" in rows and not TYPE.match(rows["--help"][0])
    for param in command.params:
        if param.param_type_name != "option" or param.hidden:
            continue
        first = next((o for o in param.opts if o.startswith("--")), param.opts[0])
        assert first in rows, f"{' '.join(argv)}: no help row for {first}"
        cell = _type_cell(param, rows[first])
        if param.is_flag or param.count:
            assert cell is None or not TYPE.match(cell), f"{first} shows {cell!r}"
        else:  # its type, or its own metavar (ADDRESS, a|b|c)
            assert cell is not None and (TYPE.match(cell) or cell == param.metavar), first
