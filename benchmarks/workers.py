"""Worker processes must share the cores without fighting: plan-eval ms/action with
`--workers 2` next to `--workers 1`, measured in the same run.

    .venv/bin/python benchmarks/workers.py [--repeats 3] [--episode-steps 30]

Runs the real `mbrl` console script in a subprocess (its `__main__` imports torch, which
is what made spawned workers ignore OMP_NUM_THREADS), with OMP_NUM_THREADS / MKL_NUM_THREADS
removed from the child's environment so that the default path is measured. Runs of the
two worker counts alternate; each figure is the median over repeats of the mean planning
ms per action. Target: workers-2 / workers-1 <= 1.3 (on a machine other jobs load, a
worker gets a smaller share of a core than a single process does, so expect the ratio to
rise towards (L + 2) / (L + 1) for L cores' worth of other load; the load average is printed).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGET = 1.3


def mbrl_command() -> list[str]:
    script = Path(sys.executable).parent / "mbrl"
    return (
        [str(script)]
        if script.exists()
        else [sys.executable, "-c", "from cli.main import console_main; console_main()"]
    )


def _command(
    workers: int, args: argparse.Namespace, out: Path, episodes: int | None = None
) -> list[str]:
    return mbrl_command() + [
        "plan-eval",
        "--task",
        args.task,
        "--planner",
        "smc",
        "--model",
        args.model,
        "--proposal",
        args.proposal,
        "--episodes",
        str(episodes or args.episodes),
        "--episode-steps",
        str(args.episode_steps),
        "--seed",
        "1",
        "--workers",
        str(workers),
        "--out",
        str(out),
        "--json",
        "--force",
    ]


def _env(spincount: str | None = None) -> dict[str, str]:
    """The default path: no thread-count variables; GOMP_SPINCOUNT as given (None: the CLI's default)."""
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "GOMP_SPINCOUNT")
    }
    if spincount is not None:
        env["GOMP_SPINCOUNT"] = spincount
    return env


def _ms(stdout: str) -> tuple[float, float]:
    row = json.loads(stdout)["rows"][0]
    return row["planning_ms_per_action"]["mean"], row["return"]["mean"]


def run(workers: int, args: argparse.Namespace, out: Path) -> tuple[float, float]:
    """(mean planning ms per action, mean return) of one plan-eval run."""
    proc = subprocess.run(
        _command(workers, args, out),
        cwd=ROOT,
        env=_env(),
        capture_output=True,
        text=True,
        check=True,
    )
    return _ms(proc.stdout)


def concurrent(args: argparse.Namespace, tmp: Path, spincount: str | None) -> tuple[float, float]:
    """(ms/action alone, mean ms/action of two `--workers 1` processes started together): two
    commands at once on the same cores, e.g. a plan-eval beside a finetune run."""
    alone = subprocess.run(
        _command(1, args, tmp / "alone.json", 1),
        cwd=ROOT,
        env=_env(spincount),
        capture_output=True,
        text=True,
        check=True,
    )
    pair = [
        subprocess.Popen(
            _command(1, args, tmp / f"pair{i}.json", 1),
            cwd=ROOT,
            env=_env(spincount),
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        for i in range(2)
    ]
    both = [_ms(p.communicate()[0])[0] for p in pair]
    return _ms(alone.stdout)[0], statistics.mean(both)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--episode-steps", type=int, default=30)
    parser.add_argument("--task", default="ant-walk-backward")
    parser.add_argument("--model", default="checkpoints/ant-walk/model.pt")
    parser.add_argument("--proposal", default="checkpoints/ant-walk/proposal-backward.pt")
    parser.add_argument(
        "--contention",
        action="store_true",
        help="also two --workers 1 commands at once, "
        "with libgomp's default spin-wait and with the CLI's",
    )
    args = parser.parse_args()
    load_before = os.getloadavg()[0]
    ms: dict[int, list[float]] = {1: [], 2: []}
    returns: dict[int, set[float]] = {1: set(), 2: set()}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            for workers in (1, 2):
                value, ret = run(workers, args, Path(tmp) / f"w{workers}-{i}.json")
                ms[workers].append(value)
                returns[workers].add(round(ret, 9))
    one, two = statistics.median(ms[1]), statistics.median(ms[2])
    print(
        f"{args.task}, learned-model SMC S=250 H=10, {args.episodes} episodes x {args.episode_steps} steps, "
        f"{os.cpu_count()} cores, load average {load_before:.2f} before / {os.getloadavg()[0]:.2f} after"
    )
    print(f"{'row':28s} {'ms/action':>10s}  runs")
    print(f"{'plan-eval --workers 1':28s} {one:10.1f}  {' '.join(f'{v:.1f}' for v in ms[1])}")
    print(f"{'plan-eval --workers 2':28s} {two:10.1f}  {' '.join(f'{v:.1f}' for v in ms[2])}")
    same = returns[1] == returns[2] and len(returns[1]) == 1
    print(
        f"workers-2 / workers-1: {two / one:.2f} (target <= {TARGET}: {'ok' if two / one <= TARGET else 'MISSED'}); "
        f"returns {'identical' if same else 'DIFFER: ' + str(returns)}"
    )
    if args.contention:
        # torch's OpenMP threads spin-wait between parallel regions (libgomp: 300,000 spins when
        # OMP_WAIT_POLICY is unset); two such processes on the same cores steal each other's
        # time slices. The CLI sets GOMP_SPINCOUNT (cli/main.py) unless the user did.
        print(
            f"{'two commands at once':28s} {'alone':>10s} {'each of 2':>10s}  ratio  (ms/action, 1 episode each)"
        )
        with tempfile.TemporaryDirectory() as tmp:
            for label, spin in (("libgomp default spin", "300000"), ("the CLI's default", None)):
                rows = [concurrent(args, Path(tmp), spin) for _ in range(args.repeats)]
                alone = statistics.median(r[0] for r in rows)
                pair = statistics.median(r[1] for r in rows)
                print(
                    f"{label:28s} {alone:10.1f} {pair:10.1f}  {pair / alone:5.2f}  "
                    f"runs {' '.join(f'{a:.0f}/{b:.0f}' for a, b in rows)}"
                )


if __name__ == "__main__":
    main()
