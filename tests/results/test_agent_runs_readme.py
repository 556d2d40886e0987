"""results/agent-runs/README.md says which command made each committed plot and table; the runs
that command names (its globs and braces expanded by bash, from the repository root) must be the
runs the file holds: a plot's sidecar parents, a runs-table's rows. A glob that later also
matches newer runs, or a list that drifted from the file, fails here."""

from __future__ import annotations

import json
import re
import shlex
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "results" / "agent-runs" / "README.md"
_LINE = re.compile(
    r"^- (?P<targets>(`[^`]+`(, | and )?)+): `(?P<command>mbrl (plot|runs-table) [^`]+)`"
)


def _entries() -> list[tuple[str, str]]:
    """(target file or folder under results/agent-runs/, command) per README bullet."""
    entries = []
    for line in README.read_text().splitlines():
        m = _LINE.match(line)
        if not m:
            continue
        targets = re.findall(r"`([^`]+)`", m["targets"])
        first = targets[0]
        for t in targets:  # `table-x-100k/`, `-60k/`: the later ones share the first one's stem
            entries.append(
                (first[: first.rindex("-")] + t if t.startswith("-") else t, m["command"])
            )
    return entries


def _command_runs(command: str) -> set[str]:
    words = command.split()[2:]
    args = []
    for w in words:
        if w.startswith("-") or w.startswith("["):
            break
        args.append(w)
    out = subprocess.run(
        ["bash", "-c", "shopt -s nullglob; printf '%s\\n' " + " ".join(args)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    return {line.rstrip("/") for line in out.splitlines()}


def _file_runs(target: str) -> set[str]:
    path = ROOT / "results" / "agent-runs" / target
    if target.endswith(".png"):
        meta = json.loads(Path(f"{path}.json").read_text())
        return {str(Path(p["path"]).parent) for p in meta["parents"]}
    table = json.loads((path / "table.json").read_text())
    return {r["run"] for row in table["rows"] for r in row["runs"]}


ENTRIES = _entries()


def test_the_readme_lists_the_committed_plots_and_tables():
    listed = {t.rstrip("/") for t, _ in ENTRIES}
    here = ROOT / "results" / "agent-runs"
    committed = {p.name for p in here.glob("*.png")} | {
        p.name for p in here.glob("table-*") if p.is_dir()
    }
    assert committed <= listed, f"not in the README: {sorted(committed - listed)}"


@pytest.mark.parametrize("target,command", ENTRIES, ids=[t for t, _ in ENTRIES])
def test_a_readme_command_names_the_runs_its_file_holds(target, command):
    assert shlex.split(command)  # a command a shell reads
    assert _command_runs(command) == _file_runs(target), (
        f"{target}: the README's command names other runs"
    )
