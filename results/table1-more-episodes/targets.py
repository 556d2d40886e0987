"""Issue 26's two targets on the paired episodes of results/table1-more-episodes/{forward,backward}.

Every row of a plan-eval runs the same episode seeds, so the rows compare episode by episode:
for each direction, the per-episode differences learned - 0.8 x simulator (target: >= 0) and
learned - proposal alone (target: more than two standard errors above 0), mean and standard
error over the episodes, and the ratio of the rows' means. Prints Markdown.
    python results/table1-more-episodes/targets.py > results/table1-more-episodes/targets.md
"""

import json
import sys
from pathlib import Path

from mbrl_tools.stages.runs_table import mean_stderr

ROWS = {
    "learned": "learned model + SMC, pre-trained proposal",
    "simulator": "ground truth + SMC, pre-trained proposal",
    "alone": "pre-trained proposal alone",
}


def returns(doc: dict, label: str) -> list[float]:
    """The row's returns by episode; a label given by several rows (the proposal alone, once
    per --model before plan-eval ran it once) must have the same returns in each."""
    found = [
        [e["return"] for e in sorted(r["per_episode"], key=lambda e: e["episode"])]
        for r in doc["rows"]
        if r["label"] == label
    ]
    assert found and all(f == found[0] for f in found), label
    return found[0]


def mean_se(values: list[float]) -> tuple[float, float]:
    """Mean and standard error (`mbrl_tools.stages.runs_table.mean_stderr`)."""
    stats = mean_stderr(values)
    return stats["mean"], stats["stderr"]


def main(root: Path) -> str:
    lines = [
        "| direction | episodes | learned / simulator | learned - 0.8 x simulator | "
        "learned - proposal alone |",
        "|---|---|---|---|---|",
    ]
    for direction in ("forward", "backward"):
        doc = json.loads((root / direction / "results.json").read_text())
        r = {k: returns(doc, v) for k, v in ROWS.items()}
        n = len(r["learned"])
        assert all(len(v) == n for v in r.values())
        ratio = sum(r["learned"]) / sum(r["simulator"])
        d08 = mean_se([a - 0.8 * b for a, b in zip(r["learned"], r["simulator"])])
        dal = mean_se([a - b for a, b in zip(r["learned"], r["alone"])])
        cells = [f"{d08[0]:.1f} ± {d08[1]:.1f}", f"{dal[0]:.1f} ± {dal[1]:.1f}"]
        lines.append(f"| {direction} | {n} | {ratio:.2f} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.stdout.write(main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).parent))
