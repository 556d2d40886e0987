"""Issue 26's two targets for every learned model of results/table1-ensemble/{forward,backward}.

As results/table1-more-episodes/targets.py, on the same paired episodes (episode i has seed i in
every row), with one line per learned model: learned + SMC + pre-trained proposal against ground
truth + SMC (ratio of means; per-episode learned - 0.8 x simulator, target >= 0) and against
the proposal alone (per-episode difference, target: more than two standard errors above 0).
Prints Markdown.
    python results/table1-ensemble/targets.py > results/table1-ensemble/targets.md
"""

import json
import sys
from pathlib import Path

from mbrl_tools.stages.runs_table import mean_stderr

LEARNED = "learned model + SMC, pre-trained proposal"
SIMULATOR = "ground truth + SMC, pre-trained proposal"
ALONE = "pre-trained proposal alone"


def by_episode(row: dict) -> list[float]:
    return [e["return"] for e in sorted(row["per_episode"], key=lambda e: e["episode"])]


def mean_se(values: list[float]) -> tuple[float, float]:
    """Mean and standard error (`mbrl_tools.stages.runs_table.mean_stderr`)."""
    stats = mean_stderr(values)
    return stats["mean"], stats["stderr"]


def main(root: Path) -> str:
    lines = [
        "| direction | model | episodes | return | learned / simulator | "
        "learned - 0.8 x simulator | learned - proposal alone |",
        "|---|---|---|---|---|---|---|",
    ]
    for direction in ("forward", "backward"):
        rows = json.loads((root / direction / "results.json").read_text())["rows"]
        (simulator,) = [by_episode(r) for r in rows if r["label"] == SIMULATOR]
        alone = [by_episode(r) for r in rows if r["label"] == ALONE][0]
        for row in (r for r in rows if r["label"] == LEARNED):
            learned = by_episode(row)
            assert len(learned) == len(simulator) == len(alone)
            ret = mean_se(learned)
            d08 = mean_se([a - 0.8 * b for a, b in zip(learned, simulator)])
            dal = mean_se([a - b for a, b in zip(learned, alone)])
            cells = [
                direction,
                Path(row["model"]).name,
                str(len(learned)),
                f"{ret[0]:.1f} ± {ret[1]:.1f}",
                f"{sum(learned) / sum(simulator):.2f}",
                f"{d08[0]:.1f} ± {d08[1]:.1f}",
                f"{dal[0]:.1f} ± {dal[1]:.1f}",
            ]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.stdout.write(main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).parent))
