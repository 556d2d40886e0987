"""The GTTP calibration table (issue 24) from the plan-eval results under cells/.

    python3 results/gttp-calibration/table.py        # writes table.md and table.json here

One row per (embodiment, curriculum offset c, episode length L, pose library) found in any
cells/*/results.json (each cell file says how it was made: its metadata's command); the
columns are the paper's Table 1 rows that calibrate the task: a motionless robot
(Gaussian std 0.01 alone), the Gaussian proposal alone (best of std 0.5, 1, 2), ground
truth + SMC and + CEM with the Gaussian (std 1, the cheap budget S 250, H 10). Each cell
gives the mean return ± standard error over its episodes, targets reached per episode and
the episode count; a last column has ground truth + SMC with the shipped GTTP proposal
(`builtin:EMB-gttp/proposal`). Standard library only, so that it runs without the toolkit installed.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

HERE = Path(__file__).resolve().parent
PAPER = {  # Table 1 of the paper (Gaussian proposal rows; S 2000, H 30, 100 episodes) and the near-optimal agent
    "ant": {"gaussian": 197, "smc": 378, "cem": 400, "near_optimal": 650},
    "op3": {"gaussian": 9, "smc": 11, "cem": 10, "near_optimal": 730},
}
COLUMNS = ("motionless", "gaussian", "smc", "cem", "smc_proposal")


def _stats(values: list[float]) -> tuple[float, float | None]:
    n = len(values)
    mean = sum(values) / n
    if n < 2:
        return mean, None
    var = sum((v - mean) ** 2 for v in values) / (n - 1)
    return mean, math.sqrt(var / n)


def _cell(row: dict) -> dict:
    episodes = row["per_episode"]
    mean, stderr = _stats([e["return"] for e in episodes])
    targets, _ = _stats([e.get("targets_reached", 0) for e in episodes])
    return {
        "return": mean,
        "stderr": stderr,
        "targets": targets,
        "episodes": len(episodes),
        "std": _std(row["proposal"]),
    }


def _std(proposal: str) -> float | None:
    return float(proposal.split(":", 1)[1]) if proposal.startswith("gaussian:") else None


def _library(config: dict) -> str:
    """The cell's pose library: "built-in" (the shipped one, recorded by its path or name) or the
    file's name."""
    poses = str(config.get("poses", ""))
    if not poses or "mbrl_tools/envs/data/" in poses or poses.startswith("builtin:"):
        return "built-in"
    return Path(poses).name


def collect() -> dict[tuple[str, int, int, str], dict[str, dict]]:
    table: dict[tuple[str, int, int, str], dict[str, dict]] = {}
    for path in sorted(HERE.glob("cells/*/results.json")):
        doc = json.loads(path.read_text())
        emb = doc["task_spec"]["embodiment"]
        config = doc["task_spec"]["config"]
        offset = int(config.get("curriculum_offset", 0))
        key = (emb, offset, int(doc["episode_steps"]), _library(config))
        cells = table.setdefault(key, {})
        for row in doc["rows"]:
            cell = _cell(row)
            if row["planner"] == "none":
                name = "motionless" if cell["std"] is not None and cell["std"] < 0.1 else "gaussian"
            else:
                name = row["planner"] + ("" if cell["std"] is not None else "_proposal")
            old = cells.get(name)
            if old is None or (name == "gaussian" and cell["return"] > old["return"]):
                cells[name] = cell  # the Gaussian column: the best std, as the paper's table
    return table


def _fmt(cell: dict | None) -> str:
    if cell is None:
        return "–"
    se = f" ± {cell['stderr']:.0f}" if cell["stderr"] is not None else ""
    std = f" (std {cell['std']:g})" if cell["std"] is not None and cell["std"] >= 0.1 else ""
    return f"{cell['return']:.0f}{se}{std}; {cell['targets']:.2f} t; n {cell['episodes']}"


def main() -> None:
    table = collect()
    lines = [
        "# GTTP calibration: the task's reading against the paper's Table 1",
        "",
        "Made by `python3 results/gttp-calibration/table.py` from `cells/*/results.json` "
        "(`bash results/gttp-calibration/run.sh` makes the cells). Each cell: mean return ± "
        "standard error; targets reached per episode (t); episodes (n). Seed 21; ground truth "
        "rows at the cheap budget (S 250, H 10, τ 0.01; CEM I 2, E 0.15, σ 0.5), Gaussian std 1; "
        "the paper's rows are S 2000, H 30, best of sweeps, 100 episodes. c: curriculum offset, "
        "k = min((m + c) / 4, 1); L: episode length in control steps; poses: the target pose "
        "library (built-in: the shipped synthetic one; ant-walk-poses.h5: harvested from a walking "
        "agent's states, `run.sh`'s header says how).",
        "",
    ]
    for emb in sorted({k[0] for k in table}):
        p = PAPER[emb]
        lines += [
            f"## {emb}-gttp",
            "",
            "| c | L | poses | motionless | Gaussian alone (best std) | GT + SMC | GT + CEM "
            "| GT + SMC, pre-trained proposal |",
            "|---|---|---|---|---|---|---|---|",
            f"| paper | ? | – | – | {p['gaussian']} | {p['smc']} | {p['cem']} "
            f"(near-optimal agent: {p['near_optimal']}) | – |",
        ]
        # per (c, L) the built-in library first
        for key in sorted(
            (k for k in table if k[0] == emb), key=lambda k: (k[1], k[2], k[3] != "built-in", k[3])
        ):
            cells = table[key]
            lines.append(
                f"| {key[1]} | {key[2]} | {key[3]} | "
                + " | ".join(_fmt(cells.get(c)) for c in COLUMNS)
                + " |"
            )
        lines.append("")
    (HERE / "table.md").write_text("\n".join(lines))
    doc = [
        {"embodiment": k[0], "curriculum_offset": k[1], "episode_steps": k[2], "poses": k[3], **v}
        for k, v in sorted(table.items())
    ]
    (HERE / "table.json").write_text(json.dumps({"paper": PAPER, "rows": doc}, indent=1) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
