"""`mbrl transfer-compare`: the paper's transfer comparison for one source -> target pair.

The rows (paper section 5.3, figure 5; the same seeds for every row):

  mpo-bc                MPO+BC from scratch                  mbrl finetune --variant mpo-bc
  mpo-bc+proposal       MPO+BC + proposal transfer           mbrl transfer --variant mpo-bc --proposal P
  mpc-mpo-bc            MPC+MPO+BC from scratch              mbrl finetune --variant mpc-mpo-bc
  mpc-mpo-bc+proposal   MPC+MPO+BC + proposal transfer       mbrl transfer --proposal P
  finetune              + model transfer, finetuned          mbrl transfer --from RUN --no-proposal --finetune
  finetune+proposal     + both                               mbrl transfer --from RUN --finetune
  frozen                + model transfer, frozen             mbrl transfer --from RUN --no-proposal --frozen
  frozen+proposal       + both                               mbrl transfer --from RUN --frozen

each with `--task TARGET --seed S --steps N --out OUT/runs/ROW/seedS`, `--anneal-steps M`
on the proposal rows, and the finetune options given after `--` (e.g. network sizes,
--episode-steps, --bc-weight). The source is an MPC run directory (`--source RUN`: its
learner's model and its proposal.pt), or checkpoints (`--model M.pt`, `--proposal P.pt`,
e.g. the shipped ones).

The study and its sittings. `--rows` and `--seeds` are the study: the table's rows and the
seeds each row is asked for. They are recorded in OUT/compare.json; a later sitting
(`--resume`) takes them from there when not given, and may add rows or seeds but not drop
any (a part of the study is chosen with `--only-rows` / `--only-seeds`: the runs launched
this sitting; the table still covers the whole study). A sitting launches only the
selected runs that have not finished, `--jobs N` at once, and then rebuilds the table from
every finished run of the study, whichever sitting (or machine) made it. A run is
*finished* when its directory has run.json (this row's task, seed, variant and transfer)
and a metrics.jsonl whose last evaluation record is at env steps >= --steps and >= the
--steps the run itself was last started for (finetune writes that evaluation last, after
the final episode): the files that are committed to git. agent.pt, episodes.h5 and the
replay are not needed for a finished run, only to continue an unfinished one. Each run's
state:

  done      finished: skipped; its metrics go into the table
  resume    unfinished, with agent.pt: continued with --resume (finetune's own resume:
            bit-for-bit, options checked), e.g. after an interruption or a larger --steps
  fresh     no directory yet (or only a killed writer's temporaries): started
  stale     unfinished and no agent.pt to continue from (e.g. committed metrics of a
            shorter run): refused before any run starts, unless --force, which deletes
            its directory (only a run's own files) and starts it over
  later     not selected this sitting (--only-rows / --only-seeds)

The table (`stages/runs_table.py`: OUT/table.json, OUT/table.md, OUT/curves.png; the
actor and the amortized policy of every row, mean ± standard error over seeds) shows each
row's seed count as "n of N": a row with fewer finished seeds than asked is marked
incomplete in table.md, table.json (`missing_seeds`, `complete`) and the plot's legend,
its statistics are over the seeds it has, and rows with no finished seed are listed under
the table as not run yet. `--table-only` rebuilds the table from what is there and
launches nothing (no source needed).

Each run is one `mbrl` command run as a child process (`python -m mbrl_tools_cli ...`, its output in
OUT/logs/ROW-seedS.log), so `--dry-run` prints exactly what runs. Each child gets
OMP_NUM_THREADS=1 unless it is set (with --jobs > 1). Before anything runs, the sources are
checked against the target task with `mbrl transfer`'s own checks (embodiment,
proprioceptive groups, actions; the same one-line errors), and a later sitting must give
the comparison's task, sources, --anneal-steps and finetune options (after `--`) again:
every row's runs are made with the same settings. The first failing run stops the
launching of new ones; the table is then rebuilt from the finished runs and the failure
reported. OUT/compare.json records the study, the sources, every run's command and state,
and one entry per sitting that launched runs (when, its command, which runs it launched,
which finished or failed).
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Sequence

from mbrl_tools.core.artifacts import recorded_command
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.outputs import OutputLock, atomic_write_text, dumps_json
from mbrl_tools.runners.episode import cached_task
from mbrl_tools.runs.metrics import read_metrics
from mbrl_tools.stages.runs_table import FINAL_EPISODES, write_table
from mbrl_tools.stages.transfer import Sources, check_sources, resolve_sources


@dataclass(frozen=True)
class Row:
    name: str
    label: str  # the paper's name
    variant: str
    model: str | None = None  # "finetune" | "frozen": model transfer
    proposal: bool = False  # proposal transfer

    @property
    def command(self) -> str:
        return "finetune" if self.model is None and not self.proposal else "transfer"


ROWS = (
    Row("mpo-bc", "MPO+BC", "mpo-bc"),
    Row("mpo-bc+proposal", "MPO+BC + proposal transfer", "mpo-bc", proposal=True),
    Row("mpc-mpo-bc", "MPC+MPO+BC (scratch)", "mpc-mpo-bc"),
    Row("mpc-mpo-bc+proposal", "MPC+MPO+BC + proposal transfer", "mpc-mpo-bc", proposal=True),
    Row("finetune", "+Finetune (model transfer)", "mpc-mpo-bc", model="finetune"),
    Row(
        "finetune+proposal",
        "+Finetune + proposal transfer",
        "mpc-mpo-bc",
        model="finetune",
        proposal=True,
    ),
    Row("frozen", "+Frozen (model transfer)", "mpc-mpo-bc", model="frozen"),
    Row(
        "frozen+proposal",
        "+Frozen + proposal transfer",
        "mpc-mpo-bc",
        model="frozen",
        proposal=True,
    ),
)
ROW_NAMES = tuple(r.name for r in ROWS)
DEFAULT_SEEDS = (0, 1)
# options the comparison sets itself, refused after `--`
OWNED = (
    "--task",
    "--seed",
    "--steps",
    "--out",
    "--variant",
    "--from",
    "--model",
    "--proposal",
    "--frozen",
    "--finetune",
    "--no-proposal",
    "--anneal-steps",
    "--resume",
    "--force",
    "--p-plan",
    "--proposal-weight",
    "--freeze-model",
    "--train-proposal",
)
# MPC-only options that plain `finetune --variant mpo-bc` refuses: left out of that row (value count)
MPC_ONLY = {
    "--planner": 1,
    "--planner-temperature": 1,
    "--model-eval-data": 1,
    "--value-bootstrap": 0,
    "--no-value-bootstrap": 0,
}
MANIFEST = "compare.json"
# what a finetune / transfer run directory holds: all that --force deletes (anything else there is refused)
RUN_ENTRIES = (
    "run.json",
    "agent.pt",
    "episodes.h5",
    "metrics.jsonl",
    "policy.pt",
    "proposal.pt",
    "model.pt",
    "snapshots",
    "transfer-model.pt",
)
STATE_NOTES = {
    "done": "# done: skipped",
    "resume": "# resumed",
    "fresh": "",
    "stale": "# unfinished and no agent.pt: refused without --force",
    "restart": "# started over (--force)",
}


@dataclass(frozen=True)
class CompareConfig:
    """One comparison. `seeds` / `rows` None: the study recorded in `out` (else 0,1 and all rows);
    `only_seeds` / `only_rows`: the part of the study this sitting launches (None: all of it)."""

    task: str
    seeds: tuple[int, ...] | None
    steps: int
    out: str
    source_run: str | None = None
    model: str | None = None
    proposal: str | None = None
    anneal_steps: int | None = None
    rows: tuple[str, ...] | None = None
    extra: tuple[str, ...] = ()  # finetune options for every row
    task_config: dict[str, Any] = field(
        default_factory=dict
    )  # the target's --config items among `extra`
    jobs: int = 1
    final_episodes: int = FINAL_EPISODES
    only_rows: tuple[str, ...] | None = None
    only_seeds: tuple[int, ...] | None = None


@dataclass
class Job:
    row: Row
    seed: int
    out: Path
    args: list[str]  # after `mbrl`
    state: str  # "done", "resume", "fresh", "stale" or "restart" (see the module docstring)
    log: Path
    selected: bool = True  # launched this sitting (else: "later")
    reached: int | None = None  # env steps of the run's last evaluation record, if any
    returncode: int | None = None

    @property
    def shell(self) -> str:
        return "mbrl " + " ".join(shlex.quote(a) for a in self.args)

    @property
    def name(self) -> str:
        return f"{self.row.name}/seed{self.seed}"


@dataclass
class CompareResult:
    jobs: list[Job]
    table: dict[str, Any] | None = None


def _option_name(arg: str) -> str:
    return arg.split("=", 1)[0]


def _without(args: Sequence[str], drop: dict[str, int]) -> list[str]:
    """`args` without the options in `drop` (each with its number of values; --opt=value too)."""
    out, i = [], 0
    while i < len(args):
        name = _option_name(args[i])
        if name in drop:
            i += 1 if "=" in args[i] else 1 + drop[name]
            continue
        out.append(args[i])
        i += 1
    return out


def _read_json(path: Path) -> dict[str, Any]:
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise MbrlError(f"{path}: unreadable ({exc})") from None
    if not isinstance(doc, dict):
        raise MbrlError(f"{path}: not a JSON object")
    return doc


def recorded_study(out: str | Path) -> tuple[tuple[str, ...], tuple[int, ...]] | None:
    """The rows and seeds recorded in `out`'s compare.json (None when there is none). Comparisons
    made before the study was recorded list their rows only as runs: their row names, in order."""
    path = Path(out) / MANIFEST
    if not path.is_file():
        return None
    doc = _read_json(path)
    names = doc.get("row_names") or list(dict.fromkeys(r.get("name") for r in doc.get("rows", [])))
    return tuple(str(n) for n in names), tuple(int(s) for s in doc.get("seeds", []))


def study(config: CompareConfig) -> CompareConfig:
    """`config` with its study filled in: --rows / --seeds as given, else those recorded in --out,
    else all rows and seeds 0,1. A study only grows: rows or seeds that --out's comparison has
    and the given ones leave out are refused (choose this sitting's part with --only-*)."""
    recorded = recorded_study(config.out)
    rows = config.rows if config.rows is not None else recorded[0] if recorded else ROW_NAMES
    seeds = config.seeds if config.seeds is not None else recorded[1] if recorded else DEFAULT_SEEDS
    if recorded is not None:
        for option, given, old in (("--rows", rows, recorded[0]), ("--seeds", seeds, recorded[1])):
            dropped = [x for x in old if x not in given]
            if dropped and old:
                raise MbrlError(
                    f"{option} leaves out {', '.join(map(str, dropped))} of the comparison in "
                    f"{config.out} ({option} {','.join(map(str, old))}); a study only grows: run a "
                    f"part of it with --only-rows / --only-seeds"
                )
    return replace(config, rows=tuple(rows), seeds=tuple(seeds))


def _validate_options(config: CompareConfig) -> tuple[Row, ...]:
    """The refusals that need no source: seeds, steps, jobs, rows, this sitting's part, `--` options."""
    seeds, names = config.seeds or (), config.rows or ()
    if not seeds:
        raise MbrlError("--seeds needs at least one seed, e.g. --seeds 0,1")
    if len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise MbrlError(f"--seeds must be distinct non-negative integers, got {list(seeds)}")
    if config.steps < 1:
        raise MbrlError(f"--steps must be at least 1, got {config.steps}")
    if config.jobs < 1:
        raise MbrlError(f"--jobs must be at least 1, got {config.jobs}")
    if config.anneal_steps is not None and config.anneal_steps < 1:
        raise MbrlError(f"--anneal-steps must be at least 1, got {config.anneal_steps}")
    unknown = [r for r in names if r not in ROW_NAMES]
    if unknown or not names or len(set(names)) != len(names):
        raise MbrlError(
            f"--rows: unknown or repeated rows {unknown or list(names)}; choose from "
            f"{', '.join(ROW_NAMES)}"
        )
    if config.only_rows is not None:
        outside = [r for r in config.only_rows if r not in names]
        if not config.only_rows or outside:
            raise MbrlError(
                f"--only-rows: {', '.join(outside) or 'none given'} not among the comparison's rows "
                f"({', '.join(names)}); add rows to the study with --rows"
            )
    if config.only_seeds is not None:
        outside = [s for s in config.only_seeds if s not in seeds]
        if not config.only_seeds or outside:
            raise MbrlError(
                f"--only-seeds: {', '.join(map(str, outside)) or 'none given'} not among the "
                f"comparison's seeds ({','.join(map(str, seeds))}); add seeds with --seeds"
            )
    for arg in config.extra:
        if _option_name(arg) in OWNED:
            raise MbrlError(
                f"{_option_name(arg)} after --: transfer-compare sets it itself (options after -- are "
                f"finetune options for every row)"
            )
    return tuple(r for r in ROWS if r.name in names)


def validate(config: CompareConfig) -> tuple[Row, ...]:
    """One-line refusals before any work (`config` with its study filled in); returns the study's rows."""
    rows = _validate_options(config)
    if config.source_run is not None and config.model is not None:
        raise MbrlError("give --source RUN_DIR or --model CKPT, not both")
    model_rows = [r.name for r in rows if r.model]
    proposal_rows = [r.name for r in rows if r.proposal]
    has_model = config.model is not None
    has_proposal = config.proposal is not None
    if config.source_run is not None:
        sources = resolve_sources(
            config.source_run, None, None, want_model=bool(model_rows), run_proposal=False
        )
        has_model = has_model or sources.model is not None
        has_proposal = has_proposal or (Path(config.source_run) / "proposal.pt").exists()
    for path, option in ((config.model, "--model"), (config.proposal, "--proposal")):
        if path is not None and not Path(path).is_file():
            raise MbrlError(f"{option} {path}: no such file")
    if model_rows and not has_model:
        raise MbrlError(
            f"rows {', '.join(model_rows)} transfer a model: give --source (an mpc-* run) or --model, "
            f"or leave them out with --rows"
        )
    if proposal_rows and not has_proposal:
        where = (
            f"{config.source_run} has no proposal.pt (run it with --train-proposal)"
            if config.source_run
            else "no --proposal given"
        )
        raise MbrlError(
            f"rows {', '.join(proposal_rows)} transfer a proposal but {where}; give --proposal or "
            f"leave them out with --rows"
        )
    if config.anneal_steps is not None and not proposal_rows:
        raise MbrlError("--anneal-steps needs a proposal row")
    target = cached_task(
        config.task, dict(config.task_config)
    ).spec  # unknown task / bad --config: refused here
    model = None
    if model_rows:  # the file the model rows' `mbrl transfer` loads: --source's agent.pt or --model
        model = resolve_sources(
            config.source_run,
            config.model if config.source_run is None else None,
            None,
            want_model=True,
            run_proposal=False,
        )
    # the same checks (and one-line errors) as `mbrl transfer`, before any row starts
    check_sources(
        Sources(
            model.model if model else None,
            model.model_kind if model else None,
            _proposal_file(config) if proposal_rows else None,
            None,
            None,
        ),
        target,
    )
    return rows


def _proposal_file(config: CompareConfig) -> str:
    return (
        str(config.proposal)
        if config.proposal is not None
        else str(Path(str(config.source_run)) / "proposal.pt")
    )


def _arguments(config: CompareConfig, row: Row, seed: int, out: Path) -> list[str]:
    """The `mbrl` arguments of one run (without --resume)."""
    args = [
        row.command,
        "--task",
        config.task,
        "--variant",
        row.variant,
        "--seed",
        str(seed),
        "--steps",
        str(config.steps),
        "--out",
        str(out),
    ]
    if row.model is not None and config.source_run is not None:
        args += [
            "--from",
            str(config.source_run),
        ]  # its learner's model (and, by default, its proposal.pt)
        if not row.proposal:
            args.append("--no-proposal")
        elif config.proposal is not None:
            args += ["--proposal", str(config.proposal)]
    elif row.model is not None:
        args += ["--model", str(config.model)]
        if row.proposal:
            args += ["--proposal", _proposal_file(config)]
    elif row.proposal:
        args += ["--proposal", _proposal_file(config)]
    if row.model is not None:
        args.append(f"--{row.model}")
    if row.proposal and config.anneal_steps is not None:
        args += ["--anneal-steps", str(config.anneal_steps)]
    extra = list(config.extra)
    if row.command == "finetune" and row.variant == "mpo-bc":
        extra = _without(extra, MPC_ONLY)
    return args + extra


def run_progress(out: Path) -> tuple[int | None, int | None]:
    """(env steps of the last evaluation record in `out`'s metrics.jsonl, the --steps the run was
    last started or resumed for, from run.json); None where there is none."""
    meta = _read_json(out / "run.json")
    resumes = meta.get("resumes") or []
    config = (
        resumes[-1].get("config") if resumes and isinstance(resumes[-1], dict) else None
    ) or meta.get("config")
    target = config.get("steps") if isinstance(config, dict) else None
    reached = None
    metrics = out / "metrics.jsonl"
    if metrics.is_file():
        for record in read_metrics(
            metrics, kind="eval"
        ):  # a killed writer's half last line is skipped
            if record.get("env_steps") is not None:
                reached = max(reached or 0, int(record["env_steps"]))
    return reached, (int(target) if target is not None else None)


def finished(out: Path, steps: int) -> bool:
    """Whether the run in `out` is finished for a comparison of `steps` env steps (module docstring)."""
    if not (out / "run.json").is_file():
        return False
    reached, target = run_progress(out)
    return reached is not None and reached >= steps and (target is None or reached >= target)


def _check_identity(out: Path, task: str, row: Row, seed: int) -> None:
    """Refuse a run directory that holds another row's, seed's or task's run (it would be counted as this one)."""
    meta = _read_json(out / "run.json")
    transfer = meta.get("transfer") if isinstance(meta.get("transfer"), dict) else None
    have = (
        (transfer.get("variant"), transfer.get("mode"), bool(transfer.get("proposal")))
        if transfer
        else (meta.get("variant"), None, False)
    )
    want = (row.variant, row.model, row.proposal)
    problems = [f"task {meta.get('task')!r}, not {task!r}"] if meta.get("task") != task else []
    problems += [f"seed {meta.get('seed')!r}, not {seed}"] if meta.get("seed") != seed else []
    if have != want:
        problems.append(
            f"variant {have[0]!r} transfer mode {have[1]!r} proposal {have[2]}, not row {row.name}'s "
            f"{want[0]!r} {want[1]!r} {want[2]}"
        )
    if problems:
        raise MbrlError(
            f"{out}: its run.json is of {'; '.join(problems)}; move it out of the comparison"
        )


def run_state(
    out: Path,
    steps: int,
    *,
    task: str | None = None,
    row: Row | None = None,
    seed: int | None = None,
) -> str:
    """'done', 'resume', 'fresh' or 'stale' (see the module docstring) of the run in `out`; with
    `task`, `row` and `seed`, a run.json of another run there is refused."""
    if out.exists() and not out.is_dir():
        raise MbrlError(f"{out}: is a file where a run directory belongs")
    if (out / "run.json").is_file():
        if task is not None and row is not None and seed is not None:
            _check_identity(out, task, row, seed)
        if finished(out, steps):
            return "done"
        return "resume" if (out / "agent.pt").exists() else "stale"
    leftovers = sorted(p.name for p in out.iterdir()) if out.is_dir() else []
    if [p for p in leftovers if p != "transfer-model.pt" and not p.startswith(".")]:
        raise MbrlError(
            f"{out}: exists but is not a run (no run.json: {', '.join(leftovers[:3])}); remove it"
        )
    return "fresh"


def _selected(config: CompareConfig, row: Row, seed: int) -> bool:
    return (config.only_rows is None or row.name in config.only_rows) and (
        config.only_seeds is None or seed in config.only_seeds
    )


def plan(
    config: CompareConfig, rows: Sequence[Row] | None = None, *, force: bool = False
) -> list[Job]:
    """Every run of the study with its command and state, in row order then seed order
    (`config` with its study filled in, see `study`). `force`: this sitting's stale runs
    are started over ('restart')."""
    rows = validate(config) if rows is None else rows
    root = Path(config.out)
    jobs = []
    for row in rows:
        for seed in config.seeds or ():
            out = root / "runs" / row.name / f"seed{seed}"
            state = run_state(out, config.steps, task=config.task, row=row, seed=seed)
            selected = _selected(config, row, seed)
            if state == "stale" and selected and force:
                _run_entries(out)  # refuses, before any work, a directory that is not only a run
                state = "restart"
            args = _arguments(config, row, seed, out) + (["--resume"] if state == "resume" else [])
            reached = run_progress(out)[0] if (out / "run.json").is_file() else None
            jobs.append(
                Job(
                    row,
                    seed,
                    out,
                    args,
                    state,
                    root / "logs" / f"{row.name}-seed{seed}.log",
                    selected,
                    reached,
                )
            )
    return jobs


def _run_entries(out: Path) -> list[Path]:
    """What --force deletes in a run directory; refuses one that holds anything no run writes."""
    entries = list(out.iterdir())
    foreign = sorted(
        p.name
        for p in entries
        if p.name not in RUN_ENTRIES and not p.name.startswith(".") and not p.name.endswith(".tmp")
    )
    if foreign:
        raise MbrlError(
            f"{out}: holds {', '.join(foreign[:5])}, which no run writes; --force deletes only a run's "
            f"own files: move them away or delete the directory yourself"
        )
    return entries


def _refuse_stale(jobs: Sequence[Job], steps: int) -> None:
    """A selected unfinished run with nothing to continue from: one line naming it and what to do."""
    stale = [j for j in jobs if j.selected and j.state == "stale"]
    if not stale:
        return
    first = stale[0]
    reached = (
        f"evaluated to env step {first.reached}" if first.reached is not None else "no evaluation"
    )
    more = (
        f" ({len(stale) - 1} more: {', '.join(j.name for j in stale[1:4])}{', ...' if len(stale) > 4 else ''})"
        if len(stale) > 1
        else ""
    )
    raise MbrlError(
        f"{first.out}: unfinished ({reached}, --steps {steps}) and no agent.pt to resume from{more}; "
        f"pass --force to start this sitting's such runs over (--only-rows {first.row.name} "
        f"--only-seeds {first.seed} for this one alone), or delete the directory"
    )


def _manifest(
    config: CompareConfig, jobs: list[Job], sittings: list[dict[str, Any]]
) -> dict[str, Any]:
    return {
        "task": config.task,
        "seeds": list(config.seeds or ()),
        "row_names": list(config.rows or ()),
        "steps": config.steps,
        "source": {"run": config.source_run, "model": config.model, "proposal": config.proposal},
        "anneal_steps": config.anneal_steps,
        "extra": list(config.extra),
        "rows": [
            {
                "name": j.row.name,
                "label": j.row.label,
                "seed": j.seed,
                "out": str(j.out),
                "command": j.shell,
                "state": j.state,
                "env_steps": j.reached,
                "returncode": j.returncode,
            }
            for j in jobs
        ],
        "sittings": sittings,
    }


def _check_out(config: CompareConfig, resume: bool) -> list[dict[str, Any]]:
    """Refuse an existing comparison without --resume, or one made with other settings; returns
    its sittings so far."""
    root = Path(config.out)
    if root.exists() and not root.is_dir():
        raise MbrlError(f"--out {root} is a file; give a directory")
    manifest = root / MANIFEST
    if root.exists() and any(root.iterdir()) and not resume:
        raise MbrlError(
            f"{root} exists; pass --resume to continue the comparison (finished runs are skipped) "
            f"or choose another --out"
        )
    if not manifest.exists():
        return []
    old = _read_json(manifest)
    if resume:
        for key, now in (
            ("task", config.task),
            (
                "source",
                {"run": config.source_run, "model": config.model, "proposal": config.proposal},
            ),
            ("anneal_steps", config.anneal_steps),
            ("extra", list(config.extra)),
        ):
            if key in old and old.get(key) != now:
                what = {"extra": "finetune options after --", "anneal_steps": "--anneal-steps"}.get(
                    key, key
                )
                raise MbrlError(
                    f"{root}: cannot resume with {what} {now!r}; the comparison used {old.get(key)!r} "
                    f"(every run of a row is made with the same settings)"
                )
    return list(old.get("sittings") or [])


def _die_with_parent() -> None:
    """In the child, before exec: Linux kills it when the comparison dies (kill -9 included)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _clear_leftovers(out: Path) -> None:
    """A fresh run's directory: drop temporary files of a killed writer, and the directory if then empty."""
    if not out.is_dir():
        return
    for p in out.iterdir():
        if p.name.startswith(".") and p.is_file():
            p.unlink()
    if not any(out.iterdir()):
        out.rmdir()


def _start_over(out: Path) -> None:
    """--force on a stale run: delete its own files (under its lock: no live writer) and the directory."""
    with OutputLock(out):
        for p in _run_entries(out):
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
        out.rmdir()


def _child_env(jobs: int) -> dict[str, str]:
    env = dict(os.environ)
    if jobs > 1:
        env.setdefault("OMP_NUM_THREADS", "1")
    return env


def _last_line(path: Path) -> str:
    try:
        lines = [line for line in path.read_text(errors="replace").splitlines() if line.strip()]
    except OSError:
        return ""
    return lines[-1] if lines else ""


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def compare(
    config: CompareConfig,
    *,
    resume: bool = False,
    dry_run: bool = False,
    force: bool = False,
    table_only: bool = False,
    callback: Callable[[str, Job], None] | None = None,
    poll_seconds: float = 0.2,
) -> CompareResult:
    """Run (or print, with `dry_run`) this sitting of the comparison and rebuild its table;
    `table_only`: rebuild the table only. See the module docstring."""
    callback = callback or (lambda event, job: None)
    if table_only:
        if dry_run or force or config.only_rows is not None or config.only_seeds is not None:
            raise MbrlError(
                "--table-only launches nothing: not with --dry-run, --force, --only-rows or --only-seeds"
            )
        return table_only_compare(config, callback)
    config = study(config)
    rows = validate(config)
    jobs = plan(config, rows, force=force)
    if dry_run:
        return CompareResult(jobs)
    _refuse_stale(jobs, config.steps)
    with OutputLock(
        Path(config.out)
    ):  # one comparison per --out; its runs lock their own directories
        sittings = _check_out(config, resume)
        jobs = plan(config, rows, force=force)  # what is done is read under the lock
        _refuse_stale(jobs, config.steps)
        return _compare_locked(config, rows, jobs, sittings, callback, poll_seconds)


def table_only_compare(
    config: CompareConfig, callback: Callable[[str, Job], None] | None = None
) -> CompareResult:
    """--table-only: the table of the study's finished runs in --out; no source is needed, nothing runs."""
    callback = callback or (lambda event, job: None)
    config = study(config)
    rows = _validate_options(config)
    cached_task(config.task, dict(config.task_config))  # unknown task / bad --config: refused here
    root = Path(config.out)
    if not (root / "runs").is_dir():
        raise MbrlError(f"{root}: no runs/ to make a table of (is it a transfer-compare --out?)")
    with OutputLock(root):
        old = _read_json(root / MANIFEST) if (root / MANIFEST).is_file() else {}
        if old.get("task", config.task) != config.task:
            raise MbrlError(
                f"{root}: is a comparison on task {old.get('task')!r}, not {config.task!r}"
            )
        jobs = plan(config, rows)
        for job in jobs:
            callback("skip" if job.state == "done" else "missing", job)
        if not any(j.state == "done" for j in jobs):
            raise MbrlError(
                f"{root}: no finished run of the comparison yet (--steps {config.steps}); nothing to "
                f"tabulate"
            )
        source = old.get("source") or {
            "run": config.source_run,
            "model": config.model,
            "proposal": config.proposal,
        }
        return CompareResult(jobs, _write_table(config, rows, jobs, source))


def _write_table(
    config: CompareConfig, rows: Sequence[Row], jobs: Sequence[Job], source: dict[str, Any]
) -> dict[str, Any]:
    """table.json / table.md / curves.png of the study's finished runs, each row's seeds counted against
    the seeds asked; rows with none finished are named under the table."""
    root = Path(config.out)
    done = [j for j in jobs if j.state == "done"]
    missing = {
        row.name: [j.seed for j in jobs if j.row is row and j.state != "done"] for row in rows
    }
    notes = []
    empty = [name for name, seeds in missing.items() if len(seeds) == len(config.seeds or ())]
    if empty:
        notes.append(f"Not run yet (0 of {len(config.seeds or ())} seeds): {', '.join(empty)}.")
    partial = [
        f"{name} (missing seed{'s' if len(s) > 1 else ''} {', '.join(map(str, s))})"
        for name, s in missing.items()
        if s and name not in empty
    ]
    if partial:
        notes.append(
            f"Incomplete rows, their statistics over the seeds they have: {'; '.join(partial)}."
        )
    extra = {
        "comparison": str(root / MANIFEST),
        "source": source,
        "rows": [r.name for r in rows],
        "steps": config.steps,
        "row_seeds": {row.name: [j.seed for j in done if j.row is row] for row in rows},
    }
    return write_table(
        [j.out for j in done],
        root,
        final_episodes=config.final_episodes,
        force=True,
        title=f"{config.task}: transfer comparison",
        extra_metadata=extra,
        seeds_asked=list(config.seeds or ()),
        notes=notes,
    )


def cli_module() -> str:
    """The module that runs `mbrl` in a child process: the installed CLI package
    (`mbrl_tools_cli`, the repository's `cli/` folder under its installed name), else the
    checkout's `cli` (a source tree run from its root without an install)."""
    import importlib.util

    return "mbrl_tools_cli" if importlib.util.find_spec("mbrl_tools_cli") is not None else "cli"


def _compare_locked(
    config: CompareConfig,
    rows: tuple[Row, ...],
    jobs: list[Job],
    sittings: list[dict[str, Any]],
    callback: Callable[[str, Job], None],
    poll_seconds: float,
) -> CompareResult:
    """compare's work under --out's lock (the jobs planned under it: what is done is read there)."""
    root = Path(config.out)
    (root / "logs").mkdir(parents=True, exist_ok=True)
    pending = [j for j in jobs if j.selected and j.state != "done"]
    sitting: dict[str, Any] = {
        "created": _now(),
        "command": recorded_command(),
        "launched": [j.name for j in pending],
        "finished": [],
        "failed": [],
        "ended": None,
    }
    sittings = sittings + (
        [sitting] if pending else []
    )  # a sitting that launched nothing is not one
    atomic_write_text(root / MANIFEST, dumps_json(_manifest(config, jobs, sittings)) + "\n")
    for job in jobs:
        if job.state == "done":
            callback("skip", job)
        elif not job.selected:
            callback("later", job)
    running: dict[int, tuple[Job, subprocess.Popen, Any]] = {}
    env = _child_env(config.jobs)
    failed: Job | None = None
    result = CompareResult(jobs)
    try:
        while pending or running:
            while pending and len(running) < config.jobs and failed is None:
                job = pending.pop(0)
                if job.state == "restart":
                    _start_over(job.out)
                elif job.state == "fresh":
                    _clear_leftovers(job.out)
                log = open(job.log, "a")
                log.write(f"$ {job.shell}\n")
                log.flush()
                proc = subprocess.Popen(
                    [sys.executable, "-m", cli_module(), *job.args],
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    stdin=subprocess.DEVNULL,
                    env=env,
                    preexec_fn=_die_with_parent,
                )
                running[proc.pid] = (job, proc, log)
                callback("start", job)
            if failed is not None:
                pending.clear()
            for pid, (job, proc, log) in list(running.items()):
                code = proc.poll()
                if code is None:
                    continue
                log.close()
                del running[pid]
                job.returncode = code
                job.reached = run_progress(job.out)[0] if (job.out / "run.json").is_file() else None
                if code == 0 and finished(job.out, config.steps):
                    job.state = "done"
                    sitting["finished"].append(job.name)
                    callback("done", job)
                else:
                    failed = failed or job
                    sitting["failed"].append(job.name)
                    callback("failed", job)
            if running:
                time.sleep(poll_seconds)
    except BaseException:
        for job, proc, log in running.values():  # Ctrl-C: the children keep their last checkpoint
            proc.send_signal(signal.SIGINT)
        for job, proc, log in running.values():
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            log.close()
        sitting["ended"] = "interrupted"
        raise
    finally:
        sitting["ended"] = sitting["ended"] or _now()
        atomic_write_text(root / MANIFEST, dumps_json(_manifest(config, jobs, sittings)) + "\n")
    source = {"run": config.source_run, "model": config.model, "proposal": config.proposal}
    if any(j.state == "done" for j in jobs):
        result.table = _write_table(config, rows, jobs, source)
    if failed is not None:
        made = "; the table has the finished runs" if result.table is not None else ""
        raise MbrlError(
            f"row {failed.row.name} seed {failed.seed} failed (exit {failed.returncode}): "
            f"{_last_line(failed.log)} (log: {failed.log}){made}; fix it and rerun with --resume"
        )
    return result


def describe(jobs: list[Job]) -> str:
    """The dry run's text: one command per run, with its state."""
    lines = []
    for job in jobs:
        note = (
            STATE_NOTES[job.state]
            if job.selected or job.state == "done"
            else "# not in this sitting"
        )
        lines.append(f"{job.shell}  {note}".rstrip())
    return "\n".join(lines) + "\n"


def seed_counts(jobs: Sequence[Job]) -> list[str]:
    """One line per row of the study: its finished seeds out of those asked."""
    lines = []
    for name in dict.fromkeys(j.row.name for j in jobs):
        mine = [j for j in jobs if j.row.name == name]
        done = [j.seed for j in mine if j.state == "done"]
        missing = [j.seed for j in mine if j.state != "done"]
        lines.append(
            f"{name}: {len(done)} of {len(mine)} seeds"
            + (
                f" (missing seed{'s' if len(missing) > 1 else ''} {', '.join(map(str, missing))})"
                if missing
                else ""
            )
        )
    return lines
