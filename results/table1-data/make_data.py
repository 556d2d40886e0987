#!/usr/bin/env python
"""A walking model's training data, remade from committed walking policies (issue 26, items 2 and 5).

One command turns a list of walking policies per direction (finetune `policy.pt` files or
their `snapshots/policy-ENVSTEPS.pt`, any `kind: proposal` checkpoint of the direction's
task) into the logs a model and the proposals train on, under OUT/:

    OUT/forward/*.h5, OUT/backward/*.h5   one `mbrl collect` log per part (below)
    OUT/manifest.json                     the plan, every log's transitions, seconds, sha256 and
                                          the `mbrl collect` command that makes it alone, the
                                          model's and each proposal's --data lists, the commands

Per direction, `--transitions N` are split as follows (episodes of `--episode-steps`):

* `--gaussian-share` of N: `gaussian:1.0` episodes (the paper's Gaussian-std-1 coverage;
  the states a planner's noise reaches that no agent visits);
* `--smc-share` of N: ground-truth SMC with each policy as its proposal
  (`planner:smc,model=ground-truth,proposal=POLICY`): the planner's own states (DAgger-like);
* the rest, evenly over the policies x two policy-noise levels: `run:POLICY` (the policy's
  mean, no noise: the agent as deployed) and `checkpoint:POLICY` (a sample of the policy's own
  Gaussian: the agent's exploration noise, as in its replay). Snapshots from several training
  steps add their own noise levels (an early policy's std is larger).

Every log names the policy file it came from (its metadata's `parents`, with sha256; the
Gaussian logs have none). The proposal of a direction clones that direction's sampled-policy
and SMC logs (not the Gaussian or mean-action ones); the model trains on every log of both
directions (one model: the two tasks share dynamics and spec).

Each log is exactly what `mbrl collect` writes for the same arguments (this script calls the
same stage in one process, to pay the start-up once). An existing OUT is refused unless
`--resume` (keep finished episodes, run the missing ones) or `--force` (delete this plan's
logs and manifest first). With no --forward / --backward, the committed policies are used:
results/*/EMBODIMENT-walk-DIRECTION-*/policy.pt and their snapshots/policy-*.pt. The walker is
the Ant unless `--embodiment op3`; `--directions forward` makes one direction's logs only (the
OP3 has a forward walker only).

    python results/table1-data/make_data.py --out datasets/table1 --transitions 300000
    python results/table1-data/make_data.py --embodiment op3 --directions forward --out datasets/op3
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
DIRECTIONS = ("forward", "backward")
EMBODIMENTS = ("ant", "op3")
LEVELS = ("mean", "sample")  # run:POLICY, checkpoint:POLICY


class RecipeError(Exception):
    """Bad input or a refused output: one line, exit status 2, before any episode runs."""


def committed_policies(direction: str, embodiment: str = "ant") -> list[Path]:
    """The walking policies in git for one direction: run policies and their snapshots."""
    runs = sorted(ROOT.glob(f"results/*/{embodiment}-walk-{direction}-*/policy.pt"))
    snaps = sorted(ROOT.glob(f"results/*/{embodiment}-walk-{direction}-*/snapshots/policy-*.pt"))
    return runs + snaps


def policy_tag(path: Path) -> str:
    """A file-name stem naming a policy: its run directory and file stem (snapshots/ skipped)."""
    folder = path.parent.parent if path.parent.name == "snapshots" else path.parent
    return f"{folder.name}-{path.stem}"


def check_policy(path: Path, task: str) -> dict[str, Any]:
    """The policy's record (path, sha256, task, env steps); refuses a file that is not one of `task`."""
    from mbrl_tools.core.artifacts import load_checkpoint, parent_record, relative_to_cwd

    if path.is_dir():
        path = path / "policy.pt"
    if any(c in str(path) for c in ",=:"):  # a policy spec's separators
        raise RecipeError(
            f"{path}: a policy path may not hold ',', '=' or ':' (it goes inside a policy spec)"
        )
    if not path.is_file():
        raise RecipeError(f"{path}: no such policy file")
    try:
        meta = load_checkpoint(path)["metadata"]
    except Exception as exc:  # a file that is no checkpoint: say which, in one line
        raise RecipeError(
            f"{path}: not a checkpoint ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})"
        )
    if meta.get("kind") != "proposal" or not isinstance(meta.get("policy"), dict):
        raise RecipeError(
            f"{path}: a {meta.get('kind')!r} checkpoint, not a policy (kind 'proposal')"
        )
    if meta.get("task") != task:
        raise RecipeError(f"{path}: a policy of task {meta.get('task')!r}, given for {task}")
    record = parent_record(relative_to_cwd(str(path.resolve())), "policy")
    record["task"] = meta["task"]
    record["env_steps"] = (meta.get("finetune") or {}).get("env_steps")
    return record


def split(total: int, parts: int) -> list[int]:
    """`total` as `parts` near-equal integers (the first ones larger)."""
    return [total // parts + (i < total % parts) for i in range(parts)]


def plan(
    args: argparse.Namespace, policies: dict[str, list[dict[str, Any]]]
) -> list[dict[str, Any]]:
    """Every log to collect: direction, file, policy spec, level, episodes, seed."""
    L = args.episode_steps
    parts: list[dict[str, Any]] = []

    def add(
        direction: str, name: str, spec: str, level: str, episodes: int, policy: str | None
    ) -> None:
        if episodes > 0:
            parts.append(
                {
                    "direction": direction,
                    "task": f"{args.embodiment}-walk-{direction}",
                    "path": str(Path(args.out) / direction / f"{name}.h5"),
                    "policy_spec": spec,
                    "level": level,
                    "policy": policy,
                    "episodes": episodes,
                    "seed": args.seed * 1000 + len(parts),
                }
            )

    for direction in args.directions:
        pols = policies[direction]
        gauss = math.ceil(args.transitions * args.gaussian_share / L) if args.gaussian_share else 0
        smc = math.ceil(args.transitions * args.smc_share / L) if args.smc_share else 0
        rest = max(math.ceil(args.transitions / L) - gauss - smc, len(pols) * len(LEVELS))
        add(direction, "gaussian-1", "gaussian:1.0", "gaussian", gauss, None)
        for pol, n in zip(pols, split(smc, len(pols))):
            spec = (
                f"planner:smc,model=ground-truth,proposal={pol['path']},samples={args.smc_samples},"
                f"horizon={args.smc_horizon},threads=1"
            )
            add(direction, f"{pol['tag']}-smc", spec, "smc", n, pol["path"])
        counts = split(rest, len(pols) * len(LEVELS))
        for i, pol in enumerate(pols):
            add(
                direction,
                f"{pol['tag']}-mean",
                f"run:{pol['path']}",
                "mean",
                counts[2 * i],
                pol["path"],
            )
            add(
                direction,
                f"{pol['tag']}-sample",
                f"checkpoint:{pol['path']}",
                "sample",
                counts[2 * i + 1],
                pol["path"],
            )
    return parts


def collect_command(part: dict[str, Any], args: argparse.Namespace) -> str:
    """The `mbrl collect` line that writes this part's log on its own."""
    return shlex.join(
        [
            "mbrl",
            "collect",
            "--task",
            part["task"],
            "--policy",
            part["policy_spec"],
            "--episodes",
            str(part["episodes"]),
            "--episode-steps",
            str(args.episode_steps),
            "--seed",
            str(part["seed"]),
            "--out",
            part["path"],
        ]
    )


def parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        "--out",
        required=True,
        help="Output folder (refused if it holds this plan's files, unless --resume or --force).",
    )
    for d in DIRECTIONS:
        p.add_argument(
            f"--{d}",
            nargs="+",
            type=Path,
            default=None,
            metavar="POLICY",
            help=f"Policies (policy.pt, snapshots, run directories) of EMBODIMENT-walk-{d} "
            "(default: the committed ones).",
        )
    p.add_argument(
        "--embodiment",
        choices=EMBODIMENTS,
        default="ant",
        help="The walker: ant (default; tasks ant-walk-DIRECTION) or op3 (op3-walk-DIRECTION).",
    )
    p.add_argument(
        "--directions",
        type=lambda text: tuple(d.strip() for d in text.split(",") if d.strip()),
        default=DIRECTIONS,
        help="Walking directions to make logs for, comma-separated (default: forward,backward).",
    )
    p.add_argument(
        "--transitions",
        type=int,
        default=300_000,
        help="Transitions per direction (default 300,000).",
    )
    p.add_argument(
        "--episode-steps", type=int, default=1000, help="Episode length (default 1000, the task's)."
    )
    p.add_argument(
        "--gaussian-share", type=float, default=0.1, help="Share of gaussian:1.0 episodes (0.1)."
    )
    p.add_argument(
        "--smc-share",
        type=float,
        default=0.0,
        help="Share of ground-truth SMC episodes with the policies as proposals (0; slow: "
        "samples x horizon simulator steps per action).",
    )
    p.add_argument("--smc-samples", type=int, default=250, help="SMC samples S (250).")
    p.add_argument("--smc-horizon", type=int, default=10, help="SMC horizon H (10).")
    p.add_argument(
        "--seed", type=int, default=0, help="Base seed; part k of the plan uses seed*1000 + k."
    )
    p.add_argument("--workers", type=int, default=1, help="Worker processes per collect (1).")
    p.add_argument(
        "--fill",
        action="store_true",
        help="Top up every log whose episodes ended early (an OP3 falls) with more episodes "
        "until it holds its share of --transitions (without it, each log has the planned "
        "number of episodes, whatever their length; the Ant recipes of round 2 and 3).",
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--resume", action="store_true", help="Keep the finished episodes of an interrupted run."
    )
    g.add_argument(
        "--force", action="store_true", help="Delete this plan's logs and manifest, then collect."
    )
    p.add_argument(
        "--dry-run", action="store_true", help="Print the plan and its commands; collect nothing."
    )
    return p.parse_args(argv)


def check_args(args: argparse.Namespace) -> None:
    bad = [d for d in args.directions if d not in DIRECTIONS]
    if bad or not args.directions or len(set(args.directions)) != len(args.directions):
        raise RecipeError(
            f"--directions: unknown or repeated directions {bad or list(args.directions)}; "
            f"choose from {', '.join(DIRECTIONS)}"
        )
    for d in DIRECTIONS:
        if getattr(args, d) is not None and d not in args.directions:
            raise RecipeError(f"--{d} given, but {d} is not among --directions")
    if args.transitions < 1:
        raise RecipeError(f"--transitions must be at least 1, got {args.transitions}")
    from mbrl_tools.core.validation import check_episode_steps

    check_episode_steps(args.episode_steps)
    for name in ("gaussian_share", "smc_share"):
        v = getattr(args, name)
        if not (math.isfinite(v) and 0 <= v < 1):
            raise RecipeError(f"--{name.replace('_', '-')} must be in [0, 1), got {v}")
    if args.gaussian_share + args.smc_share >= 1:
        raise RecipeError(
            "--gaussian-share + --smc-share must leave a share for the policies (sum < 1)"
        )
    if args.seed < 0 or args.seed > 10**6:
        raise RecipeError(f"--seed must be in [0, 1e6], got {args.seed}")
    if args.workers < 1:
        raise RecipeError(f"--workers must be at least 1, got {args.workers}")
    if min(args.smc_samples, args.smc_horizon) < 1:
        raise RecipeError("--smc-samples and --smc-horizon must be at least 1")


def run(argv: list[str]) -> dict[str, Any]:
    args = parse(argv)
    check_args(args)
    policies: dict[str, list[dict[str, Any]]] = {}
    emb = args.embodiment
    for d in args.directions:
        given = getattr(args, d)
        files = given if given is not None else committed_policies(d, emb)
        if not files:
            raise RecipeError(
                f"no committed {emb}-walk-{d} policies (results/*/{emb}-walk-{d}-*/policy.pt or "
                f"snapshots/policy-*.pt); pass --{d} POLICY..."
            )
        policies[d] = [check_policy(Path(f), f"{emb}-walk-{d}") for f in files]
        for rec in policies[d]:
            rec["tag"] = policy_tag(Path(rec["path"]))
        tags = [r["tag"] for r in policies[d]]
        twice = sorted(t for t in tags if tags.count(t) > 1)
        if twice:
            raise RecipeError(
                f"--{d}: two policies with the same name {twice[0]} (run directory + file stem); "
                "give each once"
            )
    parts = plan(args, policies)
    out = Path(args.out)
    manifest_path = out / "manifest.json"
    existing = [p["path"] for p in parts if Path(p["path"]).exists()] + (
        [str(manifest_path)] if manifest_path.exists() else []
    )
    if args.dry_run:
        for part in parts:
            print(collect_command(part, args))
        return {"parts": parts}
    if existing and not (args.resume or args.force):
        raise RecipeError(
            f"{out}: holds this recipe's files already ({existing[0]}, ...); "
            "pass --resume to continue it or --force to remake it"
        )
    if args.force:
        for path in existing:
            Path(path).unlink()

    from mbrl_tools.core.artifacts import code_version, file_sha256, machine_info, recorded_command
    from mbrl_tools.data.logs import LogFile
    from mbrl_tools.stages.collect import collect

    start = time.perf_counter()
    for k, part in enumerate(parts):
        Path(part["path"]).parent.mkdir(parents=True, exist_ok=True)
        t0, cpu0 = time.perf_counter(), time.process_time()
        # this part's transitions, were no episode cut short
        share = part["episodes"] * args.episode_steps
        if args.resume and args.fill and Path(part["path"]).exists():  # a filled log holds more
            part["episodes"] = max(part["episodes"], LogFile(part["path"]).summary()["episodes"])

        def run_part(resume: bool) -> dict[str, Any]:
            return collect(
                part["task"],
                part["policy_spec"],
                part["episodes"],
                part["path"],
                seed=part["seed"],
                workers=args.workers,
                resume=resume,
                task_config={"episode_steps": args.episode_steps},
            )

        ran = run_part(args.resume)
        summary = LogFile(part["path"]).summary()
        ran_total, kept_some = ran["ran"], ran["skipped"]
        while args.fill and summary["steps"] < share:  # episodes that ended early (a fall): more
            mean_length = summary["steps"] / max(summary["episodes"], 1)
            part["episodes"] += max(1, math.ceil((share - summary["steps"]) / max(mean_length, 1)))
            ran = run_part(True)  # the missing episode indices only: one collect of that many
            ran_total += ran["ran"]
            summary = LogFile(part["path"]).summary()
        ran["ran"], ran["skipped"] = ran_total, kept_some  # (the top-ups skip what ran just before)
        part.update(
            transitions=summary["steps"],
            episodes_in_log=summary["episodes"],
            terminated_episodes=summary["terminated_episodes"],
            return_mean=summary["return"]["mean"],
            ran_episodes=ran["ran"],
            seconds=round(time.perf_counter() - t0, 1),
            cpu_seconds=round(time.process_time() - cpu0, 1),
            sha256=file_sha256(part["path"]),
            command=collect_command(part, args),
        )
        rate = part["transitions"] / part["seconds"] if part["seconds"] else float("nan")
        print(
            f"[{k + 1}/{len(parts)}] {part['path']}: {part['transitions']} transitions, {part['seconds']} s "
            f"({rate:,.{0 if rate >= 10 else 2}f}/s{' this run' if not ran['skipped'] else ', some kept'}), "
            f"return {part['return_mean']:.1f}",
            flush=True,
        )
    seconds = round(time.perf_counter() - start, 1)

    directions: dict[str, Any] = {}
    for d in args.directions:
        mine = [p for p in parts if p["direction"] == d]
        directions[d] = {
            "task": f"{emb}-walk-{d}",
            "policies": policies[d],
            "transitions": sum(p["transitions"] for p in mine),
            "transitions_by_level": {
                lv: sum(p["transitions"] for p in mine if p["level"] == lv)
                for lv in ("gaussian", "smc") + LEVELS
            },
            "proposal_data": [p["path"] for p in mine if p["level"] in ("sample", "smc")],
        }
    model_data = [p["path"] for p in parts]
    manifest = {
        "kind": "data-recipe",
        "command": recorded_command(),
        "code_version": code_version(),
        "machine": machine_info(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "config": {
            k: v
            for k, v in vars(args).items()
            if k not in DIRECTIONS and k not in ("force", "dry_run")
        },
        "seconds": seconds,
        "transitions": sum(p["transitions"] for p in parts),
        "directions": directions,
        "logs": parts,
        "model_data": model_data,
        "train_commands": [
            shlex.join(
                [
                    "mbrl",
                    "train-model",
                    "--task",
                    f"{emb}-walk-{args.directions[0]}",
                    "--data",
                    *model_data,
                    "--out",
                    "model.pt",
                    "--eval-every",
                    "500",
                    "--patience",
                    "10",
                ]
            ),
            *[
                shlex.join(
                    [
                        "mbrl",
                        "train-proposal",
                        "--task",
                        f"{emb}-walk-{d}",
                        "--data",
                        *directions[d]["proposal_data"],
                        "--out",
                        f"proposal-{d}.pt",
                        "--eval-every",
                        "500",
                        "--patience",
                        "10",
                    ]
                )
                for d in args.directions
            ],
        ],
    }
    tmp = manifest_path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(manifest, indent=2) + "\n")
    tmp.replace(manifest_path)
    per = {d: directions[d]["transitions"] for d in args.directions}
    print(
        f"{manifest_path}: {manifest['transitions']} transitions ({per}) in {seconds} s "
        f"({manifest['transitions'] / seconds:,.0f}/s)"
    )
    return manifest


def main() -> int:
    from mbrl_tools.core.errors import MbrlError

    try:
        run(sys.argv[1:])
    except (RecipeError, MbrlError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
