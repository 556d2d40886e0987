"""Committed results recompute: every `runs-table` table under results/ equals what its
stage makes again from the committed metrics it names, and the GTTP calibration table equals
what its script makes from the committed plan-eval cells. A table edited by hand, or one
whose parents changed after it was made, fails here."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from mbrl_tools.stages.runs_table import markdown, summarize

ROOT = Path(__file__).resolve().parents[2]
RUNS_TABLES = sorted(
    p
    for p in ROOT.glob("results/**/table.json")
    if json.loads(p.read_text()).get("metadata", {}).get("kind") == "runs-table"
)


def test_there_are_committed_tables_to_check():
    assert len(RUNS_TABLES) >= 5


@pytest.mark.parametrize("path", RUNS_TABLES, ids=lambda p: str(p.parent.relative_to(ROOT)))
def test_runs_table_recomputes_from_its_committed_runs(path, monkeypatch):
    monkeypatch.chdir(ROOT)  # tables name their runs relative to the repository root
    committed = json.loads(path.read_text())
    runs = [r["run"] for row in committed["rows"] for r in row["runs"]]
    missing = [r for r in runs if not (Path(r) / "metrics.jsonl").is_file()]
    assert not missing, f"{path}: parents not committed: {missing}"
    table = summarize(
        runs, committed["final_episodes"], committed["max_env_steps"], committed.get("seeds_asked")
    )
    if committed.get("notes"):  # (transfer-compare: the rows not run yet, which no run names)
        table["notes"] = committed["notes"]
    rows = json.loads(json.dumps(table["rows"]))
    for new, old in zip(
        rows, committed["rows"], strict=True
    ):  # the committed keys (newer columns aside)
        new["runs"] = [
            {k: run[k] for k in old_run}
            for run, old_run in zip(new["runs"], old["runs"], strict=True)
        ]
        assert {k: new[k] for k in old} == old, (
            f"{path}: row {old['label']} differs from its parents"
        )
    assert markdown(table, committed.get("title")) == (path.parent / "table.md").read_text(), (
        f"{path.parent / 'table.md'} differs from what its table.json's runs give"
    )


def test_gttp_calibration_table_recomputes(tmp_path):
    here = ROOT / "results" / "gttp-calibration"
    copy = tmp_path / "gttp-calibration"
    copy.mkdir()
    (copy / "table.py").write_text((here / "table.py").read_text())
    os.symlink(here / "cells", copy / "cells")
    subprocess.run([sys.executable, str(copy / "table.py")], check=True, capture_output=True)
    assert (copy / "table.md").read_text() == (here / "table.md").read_text()
    assert json.loads((copy / "table.json").read_text()) == json.loads(
        (here / "table.json").read_text()
    )
