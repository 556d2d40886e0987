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
e.g. the shipped ones); `--rows` runs a subset (rows whose source is missing must be
left out).

Each row is one `mbrl` command run as a child process (`python -m cli ...`, its output in
OUT/logs/ROW-seedS.log), so `--dry-run` prints exactly what runs. `--jobs N` runs N at
once (each child gets OMP_NUM_THREADS=1 unless it is set). Resumable: a run whose
agent.pt has reached --steps is skipped, one with a run.json is continued with --resume
(finetune's own resume: bit-for-bit, options checked), others start fresh; rerun the
command with --resume after an interruption (or with a larger --steps, or more seeds).
Before anything runs, the sources are checked against the target task with `mbrl
transfer`'s own checks (embodiment, proprioceptive groups, actions; the same one-line
errors). The first failing row stops the launching of new ones. When every run has finished, the
table and plot of all of them are written by `stages/runs_table.py`: OUT/table.json,
OUT/table.md, OUT/curves.png (the actor and the amortized policy of every row, mean ±
standard error over seeds). OUT/compare.json records the sources, the commands and
their states.
"""

from __future__ import annotations

import json
import os
import shlex
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from mbrl_tools.core.artifacts import load_checkpoint
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.outputs import OutputLock, atomic_write_text, dumps_json
from mbrl_tools.runners.episode import cached_task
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
    Row("finetune+proposal", "+Finetune + proposal transfer", "mpc-mpo-bc", model="finetune", proposal=True),
    Row("frozen", "+Frozen (model transfer)", "mpc-mpo-bc", model="frozen"),
    Row("frozen+proposal", "+Frozen + proposal transfer", "mpc-mpo-bc", model="frozen", proposal=True),
)
ROW_NAMES = tuple(r.name for r in ROWS)
# options the comparison sets itself, refused after `--`
OWNED = ("--task", "--seed", "--steps", "--out", "--variant", "--from", "--model", "--proposal", "--frozen",
         "--finetune", "--no-proposal", "--anneal-steps", "--resume", "--p-plan", "--proposal-weight",
         "--freeze-model", "--train-proposal")
# MPC-only options that plain `finetune --variant mpo-bc` refuses: left out of that row (value count)
MPC_ONLY = {"--planner": 1, "--planner-temperature": 1, "--model-eval-data": 1, "--value-bootstrap": 0,
            "--no-value-bootstrap": 0}
MANIFEST = "compare.json"


@dataclass(frozen=True)
class CompareConfig:
    task: str
    seeds: tuple[int, ...]
    steps: int
    out: str
    source_run: str | None = None
    model: str | None = None
    proposal: str | None = None
    anneal_steps: int | None = None
    rows: tuple[str, ...] = ROW_NAMES
    extra: tuple[str, ...] = ()  # finetune options for every row
    task_config: dict[str, Any] = field(default_factory=dict)  # the target's --config items among `extra`
    jobs: int = 1
    final_episodes: int = FINAL_EPISODES


@dataclass
class Job:
    row: Row
    seed: int
    out: Path
    args: list[str]  # after `mbrl`
    state: str  # "done", "resume" or "fresh"
    log: Path
    returncode: int | None = None

    @property
    def shell(self) -> str:
        return "mbrl " + " ".join(shlex.quote(a) for a in self.args)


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


def validate(config: CompareConfig) -> tuple[Row, ...]:
    """One-line refusals before any work; returns the rows to run."""
    if not config.seeds:
        raise MbrlError("--seeds needs at least one seed, e.g. --seeds 0,1")
    if len(set(config.seeds)) != len(config.seeds) or min(config.seeds) < 0:
        raise MbrlError(f"--seeds must be distinct non-negative integers, got {list(config.seeds)}")
    if config.steps < 1:
        raise MbrlError(f"--steps must be at least 1, got {config.steps}")
    if config.jobs < 1:
        raise MbrlError(f"--jobs must be at least 1, got {config.jobs}")
    if config.anneal_steps is not None and config.anneal_steps < 1:
        raise MbrlError(f"--anneal-steps must be at least 1, got {config.anneal_steps}")
    unknown = [r for r in config.rows if r not in ROW_NAMES]
    if unknown or not config.rows or len(set(config.rows)) != len(config.rows):
        raise MbrlError(f"--rows: unknown or repeated rows {unknown or list(config.rows)}; choose from "
                        f"{', '.join(ROW_NAMES)}")
    for arg in config.extra:
        if _option_name(arg) in OWNED:
            raise MbrlError(f"{_option_name(arg)} after --: transfer-compare sets it itself (options after -- are "
                            f"finetune options for every row)")
    if config.source_run is not None and config.model is not None:
        raise MbrlError("give --source RUN_DIR or --model CKPT, not both")
    rows = tuple(r for r in ROWS if r.name in config.rows)
    model_rows = [r.name for r in rows if r.model]
    proposal_rows = [r.name for r in rows if r.proposal]
    has_model = config.model is not None
    has_proposal = config.proposal is not None
    if config.source_run is not None:
        sources = resolve_sources(config.source_run, None, None, want_model=bool(model_rows), run_proposal=False)
        has_model = has_model or sources.model is not None
        has_proposal = has_proposal or (Path(config.source_run) / "proposal.pt").exists()
    for path, option in ((config.model, "--model"), (config.proposal, "--proposal")):
        if path is not None and not Path(path).is_file():
            raise MbrlError(f"{option} {path}: no such file")
    if model_rows and not has_model:
        raise MbrlError(f"rows {', '.join(model_rows)} transfer a model: give --source (an mpc-* run) or --model, "
                        f"or leave them out with --rows")
    if proposal_rows and not has_proposal:
        where = f"{config.source_run} has no proposal.pt (run it with --train-proposal)" if config.source_run \
            else "no --proposal given"
        raise MbrlError(f"rows {', '.join(proposal_rows)} transfer a proposal but {where}; give --proposal or "
                        f"leave them out with --rows")
    if config.anneal_steps is not None and not proposal_rows:
        raise MbrlError("--anneal-steps needs a proposal row")
    target = cached_task(config.task, dict(config.task_config)).spec  # unknown task / bad --config: refused here
    model = None
    if model_rows:  # the file the model rows' `mbrl transfer` loads: --source's agent.pt or --model
        model = resolve_sources(config.source_run, config.model if config.source_run is None else None, None,
                                want_model=True, run_proposal=False)
    # the same checks (and one-line errors) as `mbrl transfer`, before any row starts
    check_sources(Sources(model.model if model else None, model.model_kind if model else None,
                          _proposal_file(config) if proposal_rows else None, None, None), target)
    return rows


def _proposal_file(config: CompareConfig) -> str:
    return str(config.proposal) if config.proposal is not None else str(Path(str(config.source_run)) / "proposal.pt")


def _arguments(config: CompareConfig, row: Row, seed: int, out: Path) -> list[str]:
    """The `mbrl` arguments of one run (without --resume)."""
    args = [row.command, "--task", config.task, "--variant", row.variant, "--seed", str(seed),
            "--steps", str(config.steps), "--out", str(out)]
    if row.model is not None and config.source_run is not None:
        args += ["--from", str(config.source_run)]  # its learner's model (and, by default, its proposal.pt)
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


def run_state(out: Path, steps: int) -> str:
    """'done' (agent.pt reached `steps`), 'resume' (a run.json) or 'fresh' (nothing, or a transfer model only)."""
    if (out / "agent.pt").exists():
        meta = load_checkpoint(out / "agent.pt", "agent")["metadata"]
        if int(meta.get("env_steps", 0)) >= steps:
            return "done"
    if (out / "run.json").exists():
        return "resume"
    if out.exists() and not out.is_dir():
        raise MbrlError(f"{out}: is a file where a run directory belongs")
    leftovers = sorted(p.name for p in out.iterdir()) if out.is_dir() else []
    if [p for p in leftovers if p != "transfer-model.pt" and not p.startswith(".")]:
        raise MbrlError(f"{out}: exists but is not a run (no run.json: {', '.join(leftovers[:3])}); remove it")
    return "fresh"


def plan(config: CompareConfig, rows: Sequence[Row] | None = None) -> list[Job]:
    """The commands of the comparison and each run's state, in row order then seed order."""
    rows = validate(config) if rows is None else rows
    root = Path(config.out)
    jobs = []
    for row in rows:
        for seed in config.seeds:
            out = root / "runs" / row.name / f"seed{seed}"
            state = run_state(out, config.steps)
            args = _arguments(config, row, seed, out) + (["--resume"] if state == "resume" else [])
            jobs.append(Job(row, seed, out, args, state, root / "logs" / f"{row.name}-seed{seed}.log"))
    return jobs


def _manifest(config: CompareConfig, jobs: list[Job]) -> dict[str, Any]:
    return {"task": config.task, "seeds": list(config.seeds), "steps": config.steps,
            "source": {"run": config.source_run, "model": config.model, "proposal": config.proposal},
            "anneal_steps": config.anneal_steps, "extra": list(config.extra),
            "rows": [{"name": j.row.name, "label": j.row.label, "seed": j.seed, "out": str(j.out),
                      "command": j.shell, "state": j.state, "returncode": j.returncode} for j in jobs]}


def _check_out(config: CompareConfig, resume: bool) -> None:
    root = Path(config.out)
    if root.exists() and not root.is_dir():
        raise MbrlError(f"--out {root} is a file; give a directory")
    manifest = root / MANIFEST
    if root.exists() and any(root.iterdir()) and not resume:
        raise MbrlError(f"{root} exists; pass --resume to continue the comparison (finished runs are skipped) "
                        f"or choose another --out")
    if resume and manifest.exists():
        old = json.loads(manifest.read_text())
        for key, now in (("task", config.task), ("source", {"run": config.source_run, "model": config.model,
                                                            "proposal": config.proposal})):
            if old.get(key) != now:
                raise MbrlError(f"{root}: cannot resume with {key} {now!r}; the comparison used {old.get(key)!r}")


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


def compare(config: CompareConfig, *, resume: bool = False, dry_run: bool = False,
            callback: Callable[[str, Job], None] | None = None, poll_seconds: float = 0.2) -> CompareResult:
    """Run (or print, with `dry_run`) the comparison; see the module docstring."""
    callback = callback or (lambda event, job: None)
    rows = validate(config)
    jobs = plan(config, rows)
    if dry_run:
        return CompareResult(jobs)
    with OutputLock(Path(config.out)):  # one comparison per --out; its runs lock their own directories
        return _compare_locked(config, rows, plan(config, rows), resume, callback, poll_seconds)


def _compare_locked(config: CompareConfig, rows: tuple[Row, ...], jobs: list[Job], resume: bool,
                    callback: Callable[[str, Job], None], poll_seconds: float) -> CompareResult:
    """compare's work under --out's lock (the jobs planned under it: what is done is read there)."""
    _check_out(config, resume)
    root = Path(config.out)
    (root / "logs").mkdir(parents=True, exist_ok=True)
    atomic_write_text(root / MANIFEST, dumps_json(_manifest(config, jobs)) + "\n")
    pending = [j for j in jobs if j.state != "done"]
    for job in jobs:
        if job.state == "done":
            callback("skip", job)
    running: dict[int, tuple[Job, subprocess.Popen, Any]] = {}
    env = _child_env(config.jobs)
    failed: Job | None = None
    result = CompareResult(jobs)
    try:
        while pending or running:
            while pending and len(running) < config.jobs and failed is None:
                job = pending.pop(0)
                if job.state == "fresh":
                    _clear_leftovers(job.out)
                log = open(job.log, "a")
                log.write(f"$ {job.shell}\n")
                log.flush()
                proc = subprocess.Popen([sys.executable, "-m", "cli", *job.args], stdout=log,
                                        stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env,
                                        preexec_fn=_die_with_parent)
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
                if code == 0:
                    job.state = "done"
                    callback("done", job)
                else:
                    failed = failed or job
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
        raise
    finally:
        atomic_write_text(root / MANIFEST, dumps_json(_manifest(config, jobs)) + "\n")
    if failed is not None:
        raise MbrlError(f"row {failed.row.name} seed {failed.seed} failed (exit {failed.returncode}): "
                        f"{_last_line(failed.log)} (log: {failed.log}); fix it and rerun with --resume")
    extra = {"comparison": str(root / MANIFEST), "source": _manifest(config, jobs)["source"],
             "rows": [r.name for r in rows]}
    result.table = write_table([j.out for j in jobs], root, final_episodes=config.final_episodes, force=True,
                              title=f"{config.task}: transfer comparison", extra_metadata=extra)
    return result


def describe(jobs: list[Job]) -> str:
    """The dry run's text: one command per run, with its state."""
    lines = []
    for job in jobs:
        note = {"done": "# done: skipped", "resume": "# resumed", "fresh": ""}[job.state]
        lines.append(f"{job.shell}  {note}".rstrip())
    return "\n".join(lines) + "\n"
