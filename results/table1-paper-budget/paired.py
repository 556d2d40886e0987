"""The paper-budget rows of results/table1-paper-budget against the cheap-budget rows of
results/table1-more-episodes, episode by episode (episode i has seed i in every row of both).

For each direction and each row it is compared with: the number of episodes both have (the
first n), the two means, and the per-episode difference paper-budget learned row - row (mean
± standard error). Prints Markdown.
    python results/table1-paper-budget/paired.py > results/table1-paper-budget/paired.md
"""

import json
import sys
from pathlib import Path

from mbrl_tools.stages.runs_table import mean_stderr

RESULTS = Path(__file__).resolve().parent.parent
LEARNED = "learned model + SMC, pre-trained proposal"


def by_episode(row: dict) -> list[float]:
    return [e["return"] for e in sorted(row["per_episode"], key=lambda e: e["episode"])]


def mean_se(values: list[float]) -> tuple[float, float]:
    """Mean and standard error (`mbrl_tools.stages.runs_table.mean_stderr`)."""
    stats = mean_stderr(values)
    return stats["mean"], stats["stderr"]


def rows(path: Path) -> list[dict]:
    return json.loads(path.read_text())["rows"] if path.exists() else []


def main() -> str:
    lines = [
        "| direction | paper-budget learned row against | episodes | learned (paper) | that row | "
        "difference per episode |",
        "|---|---|---|---|---|---|",
    ]
    for direction in ("forward", "backward"):
        (learned,) = [
            by_episode(r)
            for r in rows(RESULTS / "table1-paper-budget" / direction / "results.json")
        ]
        others = []
        seen = set()
        for r in rows(RESULTS / "table1-more-episodes" / direction / "results.json"):
            if r["label"] not in seen:  # the proposal alone appears twice there, equal
                seen.add(r["label"])
                others.append((f"{r['label']} (cheap)", by_episode(r)))
        for r in rows(RESULTS / "table1-paper-budget" / f"simulator-{direction}" / "results.json"):
            others.append((f"{r['label']} (paper)", by_episode(r)))
        for name, other in others:
            n = min(len(learned), len(other))
            a, b = learned[:n], other[:n]
            d = mean_se([x - y for x, y in zip(a, b)])
            cells = [
                direction,
                name,
                str(n),
                f"{sum(a) / n:.1f}",
                f"{sum(b) / n:.1f}",
                f"{d[0]:.1f} ± {d[1]:.1f}",
            ]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.stdout.write(main())
