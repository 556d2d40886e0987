"""What the wheel installs (pyproject.toml): every package under mbrl_tools/, the CLI as
`mbrl_tools_cli` (never a top-level `cli`), the shipped checkpoints as package data; and
cli/ files that run under either name (relative imports only)."""

import re
import tomllib
from pathlib import Path

from setuptools import find_packages

from mbrl_tools.core import builtin

ROOT = Path(__file__).resolve().parents[2]
SETUPTOOLS = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def test_the_explicit_package_list_is_every_package_under_mbrl_tools():
    listed = set(SETUPTOOLS["packages"]) - {"mbrl_tools_cli", "mbrl_tools.checkpoints"}
    assert listed == set(find_packages(str(ROOT), include=["mbrl_tools", "mbrl_tools.*"]))
    assert not [p for p in SETUPTOOLS["packages"] if p == "cli" or p.startswith("cli.")]


def test_cli_installs_as_mbrl_tools_cli_and_checkpoints_as_package_data():
    assert SETUPTOOLS["package-dir"] == {
        "mbrl_tools_cli": "cli",
        "mbrl_tools.checkpoints": "checkpoints",
    }
    assert PROJECT["scripts"]["mbrl"] == "mbrl_tools_cli.main:console_main"
    shipped = {
        p.relative_to(ROOT / "checkpoints").as_posix()
        for p in (ROOT / "checkpoints").glob("*/*.pt")
    }
    patterns = SETUPTOOLS["package-data"]["mbrl_tools.checkpoints"]
    covered = {
        p.relative_to(ROOT / "checkpoints").as_posix()
        for pattern in patterns
        for p in (ROOT / "checkpoints").glob(pattern)
    }
    assert covered == shipped and {e.path.name for e in builtin.available()} <= {
        Path(s).name for s in shipped
    }
    assert (
        sum((ROOT / "checkpoints" / s).stat().st_size for s in shipped) < 10e6
    )  # a wheel of a few MB


def test_cli_files_import_each_other_relatively():
    """An absolute `cli.` import would fail in a wheel install, where the package is mbrl_tools_cli."""
    absolute = re.compile(
        r"^\s*(from cli[. ]|import cli\b)|import_module\(f?[\"']cli\.|find_spec\(f?[\"']cli\.", re.M
    )
    offenders = [
        p.name for p in sorted((ROOT / "cli").glob("*.py")) if absolute.search(p.read_text())
    ]
    assert offenders == []
