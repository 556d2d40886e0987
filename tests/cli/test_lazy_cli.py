"""The `mbrl` command imports a command's module only when that command runs or shows its own --help
(cli/main.py's LazyGroup): `mbrl --version` and `mbrl --help` never load torch, mujoco or a stage,
while every command still lists all its options."""

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

CLI = Path(__file__).resolve().parents[2] / "cli"
HEAVY = ("torch", "mujoco", "dm_control", "h5py", "mbrl_tools.stages", "mbrl_tools.envs")


def _modules_after(*argv: str) -> set[str]:
    """Which of HEAVY (and cli.* stage modules) a fresh interpreter holds after `mbrl ARGV`."""
    code = (
        "import sys; from cli.main import main; code = main(sys.argv[1:]); "
        "print('MODULES', code, ' '.join(sorted(sys.modules)))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, *argv],
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, "COLUMNS": "120"},
    ).stdout
    line = next(line for line in out.splitlines() if line.startswith("MODULES "))
    _, status, *names = line.split()
    assert status == "0", out
    return set(names)


@pytest.mark.parametrize("argv", [("--version",), ("--help",), ()])
def test_version_and_help_import_no_torch_and_no_stage(argv):
    loaded = _modules_after(*argv)
    heavy = sorted(m for m in loaded if any(m == h or m.startswith(h + ".") for h in HEAVY))
    stages = sorted(m for m in loaded if m.startswith("cli.") and m not in ("cli.main",))
    assert heavy == [] and stages == [], (heavy, stages)


def test_a_commands_help_imports_only_its_own_module():
    loaded = _modules_after("doctor", "--help")
    assert "cli.doctor" in loaded and "torch" not in loaded
    assert not {"cli.plan_eval", "cli.finetune", "cli.tasks"} & loaded


def test_every_registering_module_is_listed():
    """A new cli/<stage>.py with register(app) must get its COMMANDS line (or it would be unreachable)."""
    from cli.main import COMMANDS

    registering = {
        path.stem
        for path in CLI.glob("*.py")
        if any(
            isinstance(node, ast.FunctionDef) and node.name == "register"
            for node in ast.parse(path.read_text()).body
        )
    }
    assert registering == {module for module, _ in COMMANDS.values()}


def test_the_listed_lines_are_the_registered_ones(mbrl, monkeypatch):
    """`mbrl --help` shows COMMANDS' lines without importing a module: they must equal what each module
    registers, and each command's own --help (the real one, with all its options) must work."""
    from cli.main import COMMANDS, load_command

    monkeypatch.setenv("COLUMNS", "300")
    for name, (_, line) in COMMANDS.items():
        command = load_command(name)
        assert (command.short_help or command.help) == line, name
        code, out, err = mbrl(name, "--help")
        assert code == 0, (name, err)
        assert f"Usage: mbrl {name}" in out and "--help" in out
        for param in command.params:
            for option in param.opts:
                if option.startswith("--"):
                    assert option in out, (name, option)
    code, out, _ = mbrl("--help")
    assert code == 0 and all(
        name in out and " ".join(line.split()) in " ".join(out.split())
        for name, (_, line) in COMMANDS.items()
    )


def test_a_mistyped_command_is_refused_with_the_close_names(mbrl):
    code, _, err = mbrl("tsks")
    assert code == 2
    assert (
        err.startswith("error: No such command 'tsks'. Did you mean 'tasks'?")
        and err.count("\n") == 1
    )
