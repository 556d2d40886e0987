"""Committed results recompute: every `runs-table` table under results/ equals what its
stage makes again from the committed metrics it names; every plan-eval results.md equals
what its results.json gives; every plot's sidecar names parents that are committed with the
contents it was drawn from; the GTTP calibration table equals what its script makes from the
committed plan-eval cells; and every number a README quotes under a `<!-- quotes: FILE -->`
marker is in FILE. A table edited by hand, or one whose parents changed after it was made,
fails here."""

from __future__ import annotations

import hashlib
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from mbrl_tools.stages.plan_eval import results_markdown
from mbrl_tools.stages.runs_table import markdown, summarize

ROOT = Path(__file__).resolve().parents[2]
RUNS_TABLES = sorted(
    p
    for p in ROOT.glob("results/**/table.json")
    if json.loads(p.read_text()).get("metadata", {}).get("kind") == "runs-table"
)


def _committed(pattern: str) -> list[Path]:
    """The files git holds under results/ and docs/ whose names match `pattern`."""
    found = subprocess.run(
        ["git", "ls-files", "--", f"results/{pattern}", f"docs/{pattern}"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    ).stdout.split()
    return (
        sorted(ROOT / f for f in found)
        if found
        else sorted([*ROOT.glob(f"results/**/{pattern}"), *ROOT.glob(f"docs/**/{pattern}")])
    )  # (no git: a source tree; every such file)


def _metadata(path: Path) -> dict:
    """An artifact's metadata: its `metadata` block (results documents) or the document
    itself (sidecars)."""
    doc = json.loads(path.read_text())
    return (doc.get("metadata") or doc) if isinstance(doc, dict) else {}


def _kind(path: Path) -> str | None:
    return _metadata(path).get("kind")


PLAN_EVAL_RESULTS = [p for p in _committed("*results.json") if _kind(p) == "plan-eval results"]
PLOT_SIDECARS = [p for p in _committed("*.png.json") if _kind(p) == "plot"]
QUOTE_MARKER = re.compile(r"<!-- quotes: (\S+) -->")
QUOTED_NUMBER = re.compile(r"-?\d+(?:\.\d+)? ± \d+(?:\.\d+)?")
READMES = [ROOT / "README.md", *_committed("README.md")]


def test_there_are_committed_tables_to_check():
    assert len(RUNS_TABLES) >= 5
    assert len(PLAN_EVAL_RESULTS) >= 20 and len(PLOT_SIDECARS) >= 20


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


@pytest.mark.parametrize("study", ["table1-more-episodes", "table1-ensemble"])
def test_table1_targets_recompute_from_their_results(study):
    """results/STUDY/targets.md: issue 26's targets on paired episodes."""
    here = ROOT / "results" / study
    made = subprocess.run(
        [sys.executable, str(here / "targets.py"), str(here)],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    assert made == (here / "targets.md").read_text()


def test_table1_paper_budget_pairs_recompute_from_their_results():
    """results/table1-paper-budget/paired.md: the paper-budget rows against the cheap ones."""
    here = ROOT / "results" / "table1-paper-budget"
    made = subprocess.run(
        [sys.executable, str(here / "paired.py")], check=True, capture_output=True, text=True
    ).stdout
    assert made == (here / "paired.md").read_text()


@pytest.mark.parametrize("path", PLAN_EVAL_RESULTS, ids=lambda p: str(p.parent.relative_to(ROOT)))
def test_plan_eval_markdown_recomputes_from_its_results_json(path):
    assert (
        results_markdown(json.loads(path.read_text())) == (path.parent / "results.md").read_text()
    ), f"{path.parent / 'results.md'} differs from what its results.json gives"


@pytest.mark.parametrize("path", PLOT_SIDECARS, ids=lambda p: str(p.relative_to(ROOT)))
def test_plot_parents_are_committed_as_the_plot_read_them(path):
    for parent in _metadata(path)["parents"]:
        file = ROOT / parent["path"]
        assert file.is_file(), f"{path}: parent {parent['path']} is not committed"
        digest = hashlib.sha256(file.read_bytes()).hexdigest()
        assert digest == parent["sha256"], (
            f"{path}: {parent['path']} changed after the plot was made; make the plot again"
        )


def quoted_numbers(readme: Path) -> list[tuple[str, str]]:
    """(source file, quoted 'mean ± s.e.') for each number in the paragraph after each
    `<!-- quotes: FILE -->` marker of `readme` (the paragraph ends at a blank line)."""
    quotes, source = [], None
    for line in readme.read_text().splitlines():
        marker = QUOTE_MARKER.search(line)
        if marker:
            source = marker.group(1)
        elif not line.strip():
            source = None
        elif source is not None:
            quotes += [(source, number) for number in QUOTED_NUMBER.findall(line)]
    return quotes


def test_readme_quotes_are_in_their_sources():
    checked = 0
    for readme in READMES:
        for source, number in quoted_numbers(readme):
            text = (ROOT / source).read_text()
            assert number in text, f"{readme.relative_to(ROOT)} quotes {number!r}, not in {source}"
            checked += 1
    assert checked >= 3  # the README's main job paragraph at least


def test_a_quote_that_its_source_lacks_is_found(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text(
        "<!-- quotes: results/table1-round3/forward/results.md -->\n"
        "learned 130.5 ± 9.3, made up 999.9 ± 0.1\n\nnot quoted: 1.0 ± 2.0\n"
    )
    assert quoted_numbers(readme) == [
        ("results/table1-round3/forward/results.md", "130.5 ± 9.3"),
        ("results/table1-round3/forward/results.md", "999.9 ± 0.1"),
    ]
