"""`mbrl runs-table`: final and area-under-curve returns of runs, mean ± standard error over seeds.

Inputs are finetune / transfer run directories (read by `plots.load_run`). Runs of one
task and one variant label (`plots.Run.variant`: a transfer run's label also names its
mode and proposal transfer, e.g. `mpc-mpo-bc +frozen +proposal`) are the seeds of one
group; groups keep the order in which their first run was given. Per run:

  actor final    mean return of the last `final_episodes` (10) behaviour episodes (the
                 actor: with planning where the variant plans)
  actor AUC      area under the piecewise-linear return-vs-env-steps curve through the
                 episode points, divided by the env steps it spans: the run's mean return
                 with each point weighted by the env steps it stands for (in return units,
                 so runs of different lengths compare; one point: its return)
  policy final   the last evaluation's return (the amortized policy: π's mean, no planning)
  policy AUC     the same area over the evaluation points (env step 0 included)
  targets final, targets AUC   (GTTP runs) the same two of the behaviour episodes'
                 targets reached per episode

and per group the mean ± standard error over its seeds (sample std, ddof 1, / sqrt(n);
no standard error for one seed). With `seeds_asked` (transfer-compare, whose rows are each
asked for the same seeds), every group records the seeds it lacks and table.md shows its
seed count as "n of N", marking a group with fewer seeds than asked as incomplete: its
statistics are over the seeds it has, never passed off as the full set. Writes, in the
output directory:

  table.json   per group: task, label, seeds, runs, env steps, every run's four values
               and the four statistics; the definitions above; parents (run.json and
               metrics.jsonl of every run, sha256)
  table.md     the same as a Markdown table
  curves.png   the learning curves (`plots.learning_curves`, the actor and the amortized
               policy in separate panels), with its sidecar

`mbrl transfer-compare` writes its table with this stage; the issue-10 comparisons
(several seeds of `mpo` and `mpc-mpo-bc`) are `mbrl runs-table RUN... --out DIR`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from mbrl_tools.core.artifacts import make_metadata, parent_record
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.outputs import OutputLock, atomic_write_text, check_output_path, dumps_json
from mbrl_tools.stages import plots

FILES = ("table.json", "table.md", "curves.png")
FINAL_EPISODES = 10
COLUMNS = (
    ("actor_final", "actor final"),
    ("actor_auc", "actor AUC"),
    ("policy_final", "policy final"),
    ("policy_auc", "policy AUC"),
)
TARGET_COLUMNS = (
    ("targets_final", "targets final"),
    ("targets_auc", "targets AUC"),
)  # where episodes record them
DEFINITIONS = {
    "actor_final": "mean return of the last {n} behaviour episodes",
    "actor_auc": "area under the episode-return curve over env steps / env steps spanned (mean return)",
    "policy_final": "return of the last evaluation of the policy mean (no planning)",
    "policy_auc": "area under the evaluation-return curve over env steps / env steps spanned (mean return)",
    "targets_final": "mean targets reached per episode over the last {n} behaviour episodes",
    "targets_auc": "area under the behaviour episodes' targets-reached curve / env steps spanned",
    "stderr": "sample standard deviation over seeds (ddof 1) / sqrt(seeds); null for one seed",
}


def curve_auc(points: np.ndarray) -> float | None:
    """Trapezoidal area under [n, 2] (env_steps, return) points / env steps spanned; None if empty."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(points) == 0:
        return None
    x, y = points[:, 0], points[:, 1]
    span = x[-1] - x[0]
    if span <= 0:
        return float(y.mean())
    return float(np.sum((x[1:] - x[:-1]) * (y[1:] + y[:-1]) / 2.0) / span)


def final_return(points: np.ndarray, last: int) -> float | None:
    """Mean return of the last `last` points (all of them if fewer); None if empty."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    return float(points[-last:, 1].mean()) if len(points) else None


def mean_stderr(values: Sequence[float | None]) -> dict[str, Any]:
    """{"mean", "stderr", "n"} over the values that exist (stderr None for fewer than 2)."""
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=np.float64)
    if len(v) == 0:
        return {"mean": None, "stderr": None, "n": 0}
    stderr = float(v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else None
    return {"mean": float(v.mean()), "stderr": stderr, "n": int(len(v))}


def run_values(run: plots.Run, final_episodes: int = FINAL_EPISODES) -> dict[str, Any]:
    """The four per-run values (and its env steps) of one run."""
    ends = ([run.actor[-1, 0]] if len(run.actor) else []) + (
        [run.policy[-1, 0]] if len(run.policy) else []
    )
    return {
        "run": str(run.path),
        "seed": run.seed,
        "env_steps": int(max(ends)) if ends else 0,
        "episodes": int(len(run.actor)),
        "evaluations": int(len(run.policy)),
        "actor_final": final_return(run.actor, final_episodes),
        "actor_auc": curve_auc(run.actor),
        "policy_final": final_return(run.policy, 1),
        "policy_auc": curve_auc(run.policy),
        "targets_final": final_return(run.targets, final_episodes),
        "targets_auc": curve_auc(run.targets),
        "nonfinite_records": run.nonfinite,
    }


def _refuse_repeated_seeds(task: str, label: str, members: Sequence[plots.Run]) -> None:
    """Runs of one group are its seeds: two runs with one seed are not two seeds (they are
    other settings, or the same run twice), so averaging them would misreport the table."""
    by_seed: dict[Any, plots.Run] = {}
    for run in members:
        first = by_seed.setdefault(run.seed, run)
        if first is run:
            continue
        a, b = first.meta.get("config") or {}, run.meta.get("config") or {}
        differ = sorted(
            k for k in set(a) | set(b) if a.get(k) != b.get(k) and k not in ("steps", "seed")
        )
        what = f"they differ in {', '.join(differ)}" if differ else "the same settings"
        raise MbrlError(
            f"{first.path} and {run.path} are both seed {run.seed} of {task} {label} ({what}); "
            f"a row averages seeds: give each setting its own table or other seeds"
        )


def summarize(
    run_dirs: Sequence[str | Path],
    final_episodes: int = FINAL_EPISODES,
    max_env_steps: int | None = None,
    seeds_asked: Sequence[Any] | None = None,
) -> dict[str, Any]:
    """The table: one group per (task, variant label) in input order, with per-seed values and
    statistics; `max_env_steps` cuts every run there (equal env steps for runs of different lengths);
    `seeds_asked`: the seeds every group was asked for (each group's missing ones are recorded)."""
    if not run_dirs:
        raise MbrlError("no run directories to summarise")
    if final_episodes < 1:
        raise MbrlError(f"--final-episodes must be at least 1, got {final_episodes}")
    if max_env_steps is not None and max_env_steps < 1:
        raise MbrlError(f"--max-env-steps must be at least 1, got {max_env_steps}")
    runs = [plots.load_run(p, max_env_steps) for p in run_dirs]
    seen: set[str] = set()
    for r in runs:
        key = str(r.path.resolve())
        if key in seen:
            raise MbrlError(f"{r.path}: given twice")
        seen.add(key)
    groups: dict[tuple[str, str], list[plots.Run]] = {}
    for r in runs:
        groups.setdefault((r.task, r.variant), []).append(r)
    for (task, label), members in groups.items():
        _refuse_repeated_seeds(task, label, members)
    rows = []
    for (task, label), members in groups.items():
        values = [run_values(r, final_episodes) for r in members]
        steps = sorted({v["env_steps"] for v in values})
        rows.append(
            {
                "task": task,
                "label": label,
                "seeds": [v["seed"] for v in values],
                "env_steps": steps[0] if len(steps) == 1 else steps,
                "runs": values,
                **{
                    key: mean_stderr([v[key] for v in values])
                    for key, _ in COLUMNS + TARGET_COLUMNS
                },
            }
        )
        if seeds_asked is not None:
            missing = [s for s in seeds_asked if s not in rows[-1]["seeds"]]
            rows[-1].update(
                seeds_asked=list(seeds_asked), missing_seeds=missing, complete=not missing
            )
    definitions = dict(
        DEFINITIONS,
        actor_final=DEFINITIONS["actor_final"].format(n=final_episodes),
        targets_final=DEFINITIONS["targets_final"].format(n=final_episodes),
    )
    table = {
        "rows": rows,
        "final_episodes": final_episodes,
        "max_env_steps": max_env_steps,
        "definitions": definitions,
        "tasks": sorted({r.task for r in runs}),
    }
    if seeds_asked is not None:
        table["seeds_asked"] = list(seeds_asked)
    return table


def seed_count(row: dict[str, Any]) -> str:
    """A group's seed count: "n", or with the seeds it was asked for "n of N" (+ "incomplete")."""
    if "seeds_asked" not in row:
        return str(len(row["seeds"]))
    text = f"{len(row['seeds'])} of {len(row['seeds_asked'])}"
    return text if row.get("complete") else f"{text}, incomplete"


def _pm(stats: dict[str, Any], seeds: int) -> str:
    """One cell: mean ± s.e.; a statistic over fewer of the row's `seeds` than it has (a run with no
    such value, or a non-finite one) says over how many, so it is never read as the row's mean."""
    if stats["mean"] is None:
        return "–"
    text = (
        f"{stats['mean']:.2f}"
        if stats["stderr"] is None
        else f"{stats['mean']:.2f} ± {stats['stderr']:.2f}"
    )
    n = stats.get("n", seeds)
    return text if n >= seeds else f"{text} ({n} of {seeds} seeds)"


def markdown(table: dict[str, Any], title: str | None = None) -> str:
    """table.md: one line per group (and the table's `notes`, if any, under it)."""
    lines = [f"# {title}", ""] if title else []
    columns = COLUMNS + (
        TARGET_COLUMNS
        if any(row.get("targets_final", {}).get("mean") is not None for row in table["rows"])
        else ()
    )
    lines += [
        "| task | variant | seeds | env steps | " + " | ".join(name for _, name in columns) + " |",
        "|---|---|---|---|" + "---|" * len(columns),
    ]
    for row in table["rows"]:
        steps = row["env_steps"]
        steps = steps if isinstance(steps, int) else f"{min(steps)}–{max(steps)}"
        lines.append(
            f"| {row['task']} | {row['label']} | {seed_count(row)} | {steps} | "
            + " | ".join(_pm(row.get(key, {"mean": None}), len(row["seeds"])) for key, _ in columns)
            + " |"
        )
    cut = table.get("max_env_steps")
    lines += [
        "",
        (f"Every run cut at {cut} env steps. " if cut else "")
        + "mean ± standard error over seeds. "
        + "; ".join(f"{name}: {table['definitions'][key]}" for key, name in columns)
        + ".",
    ]
    if "seeds_asked" in table:
        lines[-1] += (
            f" seeds: finished of the {len(table['seeds_asked'])} asked "
            f"({', '.join(map(str, table['seeds_asked']))}); an incomplete row's statistics are over the "
            f"seeds it has."
        )
    lines += [""] + list(table["notes"]) if table.get("notes") else []
    return "\n".join(lines) + "\n"


def check_outputs(out: str | Path, force: bool) -> Path:
    """Refuse (before any work) an --out whose table files exist, unless `force`."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise MbrlError(f"--out {out} is a file; give a directory")
    for name in (*FILES, "curves.png.json"):
        check_output_path(out / name, force=force, hint="pass --force to replace it")
    return out


def runs_table(
    run_dirs: Sequence[str | Path],
    out: str | Path,
    *,
    final_episodes: int = FINAL_EPISODES,
    title: str | None = None,
    force: bool = False,
    smooth_episodes: int = 10,
    extra_metadata: dict[str, Any] | None = None,
    max_env_steps: int | None = None,
) -> dict[str, Any]:
    """Write table.json, table.md and curves.png for `run_dirs` into `out`; returns the table.

    One writer per output directory: `out`'s OutputLock is held from the checks to the last
    file, so two tables written into one directory at once are refused, not interleaved."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise MbrlError(f"--out {out} is a file; give a directory")
    with OutputLock(out):
        return write_table(
            run_dirs,
            out,
            final_episodes=final_episodes,
            title=title,
            force=force,
            smooth_episodes=smooth_episodes,
            extra_metadata=extra_metadata,
            max_env_steps=max_env_steps,
        )


def write_table(
    run_dirs: Sequence[str | Path],
    out: str | Path,
    *,
    final_episodes: int = FINAL_EPISODES,
    title: str | None = None,
    force: bool = False,
    smooth_episodes: int = 10,
    extra_metadata: dict[str, Any] | None = None,
    max_env_steps: int | None = None,
    seeds_asked: Sequence[Any] | None = None,
    notes: Sequence[str] = (),
) -> dict[str, Any]:
    """`runs_table` for a caller that already holds `out`'s OutputLock (transfer-compare), which
    also passes the seeds each row was asked for (`summarize`) and lines to print under the
    table (`notes`: e.g. the rows not run yet); the plot's legend then names each row's count."""
    out = check_outputs(out, force)
    table = summarize(run_dirs, final_episodes, max_env_steps, seeds_asked)
    if notes:
        table["notes"] = list(notes)
    out.mkdir(parents=True, exist_ok=True)
    parents = []
    for row in table["rows"]:
        for v in row["runs"]:
            path = Path(v["run"])
            parents += [
                parent_record(path / "run.json", "run"),
                parent_record(path / "metrics.jsonl", "metrics"),
            ]
    title = title or f"{', '.join(table['tasks'])}: final and area-under-curve returns"
    doc = {
        "metadata": make_metadata(
            "runs-table", ",".join(table["tasks"]), {}, parents=parents, **(extra_metadata or {})
        ),
        "title": title,
        **table,
    }
    atomic_write_text(out / "table.json", dumps_json(doc) + "\n")
    atomic_write_text(out / "table.md", markdown(table, title))
    labels = (
        {
            row["label"]: f"{row['label']} ({len(row['seeds'])} of {len(row['seeds_asked'])} seeds"
            + ("" if row["complete"] else ", incomplete")
            + ")"
            for row in table["rows"]
        }
        if seeds_asked is not None
        else None
    )
    plot = plots.learning_curves(
        [v["run"] for row in table["rows"] for v in row["runs"]],
        out / "curves.png",
        smooth_episodes=smooth_episodes,
        title=title,
        split_policy=True,
        max_env_steps=max_env_steps,
        labels=labels,
    )
    doc["files"] = [str(out / "table.json"), str(out / "table.md"), *plot["files"]]
    return doc
