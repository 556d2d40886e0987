"""Start-up time of the `mbrl` command (issue 25: `mbrl doctor` under 2 s), measured in one run.

    .venv/bin/python benchmarks/startup.py [--repeats 3] [--tree DIR ...] [--json]

Each case runs `python -m cli ARGS` in a fresh interpreter (stdout discarded) from each source tree
(`--tree`, default this checkout; give an earlier commit's tree, e.g. `git archive REV | tar -x -C
DIR`, to compare before and after), interleaved round by round so that a burst of load hits every
case, and reports the median wall time over repeats. Two floors are measured beside them: a bare
interpreter (`python -c pass`) and `python -c "import torch"` (what `doctor` cannot avoid: it times
torch matmuls). On a shared machine compare ratios within one run, not absolute seconds.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CASES = {
    "--version": ["--version"],
    "--help": ["--help"],
    "doctor": ["doctor"],
    "tasks": ["tasks"],
    "plan-eval --help": ["plan-eval", "--help"],
}
FLOORS = {"python -c pass": ["-c", "pass"], "import torch": ["-c", "import torch"]}
DOCTOR_TARGET_S = 2.0


def _wall(argv: list[str], cwd: Path) -> float:
    """Seconds one `python ARGV` takes from `cwd` (its source tree comes first on sys.path)."""
    env = {**os.environ, "PYTHONPATH": str(cwd)}
    start = time.perf_counter()
    subprocess.run(
        [sys.executable, *argv],
        cwd=cwd,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        check=False,
    )
    return time.perf_counter() - start


def startup_rows(trees: list[Path], repeats: int = 3) -> dict[str, dict[str, float]]:
    """{case: {tree label: median s}} for CASES per tree and FLOORS, interleaved round by round."""
    runs: dict[tuple[str, str], list[float]] = {}
    for _ in range(repeats):
        for name, argv in FLOORS.items():
            runs.setdefault((name, "floor"), []).append(_wall(argv, ROOT))
        for name, args in CASES.items():
            for tree in trees:
                runs.setdefault((name, str(tree)), []).append(_wall(["-m", "cli", *args], tree))
    rows: dict[str, dict[str, float]] = {}
    for (name, label), times in runs.items():
        rows.setdefault(name, {})[label] = round(statistics.median(times), 3)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--tree",
        type=Path,
        action="append",
        help="source tree to time (repeatable; default: this checkout)",
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    trees = [t.resolve() for t in (args.tree or [ROOT])]
    rows = startup_rows(trees, args.repeats)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"median of {args.repeats} fresh interpreters, seconds (load average {load:.1f} on "
        f"{os.cpu_count()} cores); trees: " + ", ".join(f"[{i}] {t}" for i, t in enumerate(trees))
    )
    for name, per in rows.items():
        cells = (
            "  ".join(f"[{i}] {per[str(t)]:6.2f}" for i, t in enumerate(trees))
            if "floor" not in per
            else f"{per['floor']:6.2f} (floor)"
        )
        ratio = (
            f"  [0]/[{len(trees) - 1}] {per[str(trees[0])] / per[str(trees[-1])]:.1f}x"
            if "floor" not in per and len(trees) > 1
            else ""
        )
        print(f"  {name:<18} {cells}{ratio}")
    doctor = rows["doctor"][str(trees[-1])]
    print(
        f"doctor: {doctor:.2f} s (target < {DOCTOR_TARGET_S:g} s; import torch alone {rows['import torch']['floor']:.2f} s)"
    )
    if args.json:
        print(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
