"""`mbrl transfer`: a finetune run on a target task started from another run's artifacts (paper 5.3).

A thin stage over `stages/finetune/` (no second agent loop). It resolves the sources,
checks they fit the target, and runs finetune with:

  model transfer     the source's dynamics model, `--frozen` (never updated) or
                     `--finetune` (Adam 1e-4, the paper's), on an MPC variant;
  proposal transfer  the source's task-agnostic proposal mixed into the actor's proposal
                     with weight annealed linearly 1 -> 0 over M = `--anneal-steps`
                     learner steps (`linear:1,0,M`, agents/mpc/schedule.py);
  both, or `--variant mpo-bc` with proposal transfer only (run as the MPC machinery with
  p_plan 0: no planning, the actor samples the annealed mixture; the learner still fits
  an unused model).

Sources: `--from RUN_DIR` (an MPC finetune run: its model is the learner's model in
agent.pt, its proposal `proposal.pt` when it was run with --train-proposal), or `--model
CKPT` (a `dynamics-model` checkpoint) and/or `--proposal CKPT` (a `proposal` checkpoint).

The model is rewritten for the target task as `RUN/transfer-model.pt`
(`models/loading.transfer_model`): its proprioceptive networks and normaliser carry over,
the target's task observations are integrated by the target's closed-form integrators.
A walking model on a GTTP target has no kinematics model: the target gets a fresh one,
which the learner trains from the target's exact poses (also with --frozen, where only
the carried-over networks stay fixed). run.json's `transfer` key names the sources with
sha256, the source task, the mode and M.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from mbrl_tools.agents.mpc.model_learning import model_from_state
from mbrl_tools.core.artifacts import file_sha256, load_checkpoint, make_metadata, save_checkpoint
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.outputs import OutputLock
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.models.loading import KIND as MODEL_KIND
from mbrl_tools.models.loading import load_model, transfer_model
from mbrl_tools.policies.bc_learner import KIND as PROPOSAL_KIND
from mbrl_tools.policies.bc_learner import load_proposal
from mbrl_tools.runners.episode import cached_task
from mbrl_tools.stages.finetune import (
    AGENT_KIND,
    RUN_KIND,
    VARIANTS,
    FinetuneConfig,
    RunResult,
    finetune,
    validate,
)

MODEL_FILE = "transfer-model.pt"
MODES = ("frozen", "finetune")
TRANSFER_VARIANTS = ("mpc-mpo-bc", "mpo-bc")
DEFAULT_ANNEAL_STEPS = 10_000
# options transfer sets itself (giving them in the base config is refused)
OWNED = ("model", "freeze_model", "proposal", "proposal_weight", "p_plan")


@dataclass(frozen=True)
class Sources:
    model: str | None  # a dynamics-model checkpoint or a run dir's agent.pt
    model_kind: str | None  # MODEL_KIND or AGENT_KIND
    proposal: str | None
    source_task: str | None
    source_spec: TaskSpec | None


def _same(a: str | Path, b: str | Path) -> bool:
    return Path(a).resolve() == Path(b).resolve()


def _read_run(run_dir: Path) -> dict[str, Any]:
    run_json = run_dir / "run.json"
    if not run_dir.is_dir() or not run_json.exists():
        raise MbrlError(f"--from {run_dir}: not a run directory (no run.json)")
    try:
        meta = json.loads(run_json.read_text())
    except (OSError, ValueError) as exc:
        raise MbrlError(f"{run_json}: unreadable ({exc})") from None
    if not isinstance(meta, dict) or meta.get("kind") != RUN_KIND:
        raise MbrlError(f"{run_json}: is not a finetune run's run.json")
    return meta


def resolve_sources(
    source_run: str | None,
    model: str | None,
    proposal: str | None,
    want_model: bool,
    run_proposal: bool = True,
) -> Sources:
    """The model and proposal files to transfer (before any check of what they hold)."""
    if source_run is not None and model is not None:
        raise MbrlError("give --from RUN_DIR or --model CKPT, not both")
    task = spec = None
    model_kind = None
    if source_run is not None:
        run_dir = Path(source_run)
        meta = _read_run(run_dir)
        task, spec = meta.get("task"), TaskSpec.from_json(meta["task_spec"])
        if want_model:
            if not VARIANTS.get(meta.get("variant"), VARIANTS["mpo"]).mpc:
                raise MbrlError(
                    f"--from {run_dir}: a {meta.get('variant')} run has no model (model transfer "
                    f"needs an mpc-* run; for proposal transfer only use --proposal)"
                )
            if not (run_dir / "agent.pt").exists():
                raise MbrlError(f"--from {run_dir}: has no agent.pt (no checkpoint yet)")
            model, model_kind = str(run_dir / "agent.pt"), AGENT_KIND
        if proposal is None and run_proposal and (run_dir / "proposal.pt").exists():
            proposal = str(run_dir / "proposal.pt")
        if not want_model and proposal is None and run_proposal:
            raise MbrlError(f"--from {run_dir}: has no proposal.pt (run it with --train-proposal)")
    elif model is not None:
        model_kind = MODEL_KIND
    return Sources(model, model_kind, proposal, task, spec)


def _load_source_model(path: str, kind: str, target: TaskSpec) -> tuple[Any, dict[str, Any]]:
    """(model, source metadata) of a dynamics checkpoint or a run's agent.pt; embodiment checked."""
    blob = load_checkpoint(path, kind) if kind == AGENT_KIND else None
    if kind == MODEL_KIND:
        meta = load_checkpoint(path, None)["metadata"]
        if meta.get("kind") != MODEL_KIND:
            raise MbrlError(
                f"--model {path}: is a {meta.get('kind')!r} checkpoint, not a dynamics model "
                f"({MODEL_KIND!r})"
            )
        try:
            source = TaskSpec.from_json(meta["task_spec"])
        except (KeyError, TypeError, ValueError) as exc:
            raise MbrlError(
                f"{path}: damaged dynamics checkpoint, its metadata lacks {exc}"
            ) from None
        _check_fits(path, meta.get("task"), source, target)
        model, meta = load_model(path)
        return model, meta
    assert blob is not None
    meta = blob["metadata"]
    source = TaskSpec.from_json(meta["task_spec"])
    _check_fits(path, meta.get("task"), source, target)
    try:
        state = blob["state"]["learner"]["model"]
    except (KeyError, TypeError):
        raise MbrlError(f"{path}: is not an MPC run's checkpoint (no learner model)") from None
    if state.get("model") is None:
        raise MbrlError(
            f"{path}: the run has no model yet (it stopped before its first learner step)"
        )
    try:
        model = model_from_state(
            source, state
        )  # the run's recorded architecture (integration, kinematics)
    except RuntimeError as exc:
        raise MbrlError(
            f"{path}: damaged checkpoint, the model does not fit ({' '.join(str(exc).split())[:200]})"
        ) from None
    return model.eval(), meta


def _check_fits(path: str, task: Any, source: TaskSpec, target: TaskSpec) -> None:
    errors = target.compatibility_errors(source, proprio_only=True)
    if errors:
        raise MbrlError(
            f"{path}: trained on task {task!r}, does not fit task {target.name!r}: {'; '.join(errors)}"
        )


def check_proposal(path: str, target: TaskSpec) -> dict[str, Any]:
    """The metadata of a task-agnostic proposal checkpoint that fits `target` (embodiment,
    proprioception, actions; a policy over other groups refused), else a one-line MbrlError."""
    _, meta = load_proposal(path, target)  # refuses another embodiment / proprioception / actions
    proprio = [g.name for g in target.proprio_groups]
    groups = list(meta.get("policy", {}).get("groups", []))
    if groups != proprio:
        raise MbrlError(
            f"{path}: is a policy over {groups}, not a task-agnostic proposal over "
            f"{target.name}'s proprioception {proprio}"
        )
    return meta


def check_sources(sources: Sources, target: TaskSpec) -> None:
    """Every check `transfer` makes of its sources against the target, with the same one-line
    errors, without running anything (`mbrl transfer-compare` calls it before launching rows)."""
    if sources.model is not None:
        _load_source_model(sources.model, str(sources.model_kind), target)
    if sources.proposal is not None:
        check_proposal(sources.proposal, target)


def _source_record(path: str, kind: str, task: Any) -> dict[str, Any]:
    return {"path": str(path), "kind": kind, "sha256": file_sha256(path), "task": task}


def transfer(
    base: FinetuneConfig,
    out: str | Path,
    *,
    source_run: str | None = None,
    model: str | None = None,
    proposal: str | None = None,
    mode: str | None = None,
    anneal_steps: int | None = None,
    resume: bool = False,
    callback: Any = None,
    frozen: bool = False,
    finetune_model: bool = False,
    no_proposal: bool = False,
) -> RunResult:
    """Check everything, write RUN/transfer-model.pt, run finetune; see the module docstring.

    `mode` is "frozen" or "finetune" (or give the flags `frozen` / `finetune_model`, as the CLI does);
    `no_proposal`: transfer a --from run's model only, not its proposal.pt.
    """
    if no_proposal and (proposal is not None or source_run is None):
        raise MbrlError(
            "--no-proposal only leaves out a --from run's proposal.pt (drop --proposal instead)"
        )
    if frozen and finetune_model:
        raise MbrlError(
            "--frozen and --finetune exclude each other: freeze the transferred model or finetune it"
        )
    mode = mode or ("frozen" if frozen else "finetune" if finetune_model else None)
    if mode is not None and mode not in MODES:
        raise MbrlError(f"transfer mode must be one of {', '.join(MODES)}, got {mode!r}")
    if base.variant not in TRANSFER_VARIANTS:
        raise MbrlError(
            f"transfer --variant must be one of {', '.join(TRANSFER_VARIANTS)}, got {base.variant!r}"
        )
    for name in OWNED:
        if getattr(base, name) not in (None, False):
            raise MbrlError(
                f"transfer sets --{name.replace('_', '-')} itself (use --from/--model/--proposal, "
                f"--frozen/--finetune and --anneal-steps)"
            )
    out = Path(out)
    for given, option in ((source_run, "--from"), (model, "--model"), (proposal, "--proposal")):
        if given is not None and (
            _same(given, out) or Path(out).resolve() in Path(given).resolve().parents
        ):
            raise MbrlError(
                f"{option} {given}: is the target run itself (--out {out}); transfer from another run"
            )
    mpc = VARIANTS[base.variant].mpc
    want_model = mpc and (model is not None or source_run is not None)
    if not mpc and model is not None:
        raise MbrlError(
            "--variant mpo-bc has no model: transfer its proposal only (--proposal or --from)"
        )
    if want_model and mode is None:
        raise MbrlError(
            "model transfer needs --frozen (keep the source model fixed) or --finetune (Adam 1e-4)"
        )
    if not want_model and mode is not None:
        raise MbrlError(f"--{mode} needs a model to transfer (--from an mpc-* run or --model CKPT)")
    sources = resolve_sources(source_run, model, proposal, want_model, run_proposal=not no_proposal)
    if sources.model is None and sources.proposal is None:
        raise MbrlError("nothing to transfer: give --from RUN_DIR, --model CKPT or --proposal CKPT")
    if not mpc and sources.proposal is None:
        raise MbrlError(
            "--variant mpo-bc transfers a proposal: give --proposal CKPT (or --from a run with "
            "proposal.pt)"
        )
    if anneal_steps is not None and anneal_steps < 1:
        raise MbrlError(f"--anneal-steps must be at least 1, got {anneal_steps}")
    if anneal_steps is not None and sources.proposal is None:
        raise MbrlError(
            "--anneal-steps needs a proposal to transfer (--proposal CKPT or --from a run with proposal.pt)"
        )
    task = cached_task(
        base.task, base.full_task_config()
    )  # unknown task / bad task option: refused here
    target = task.spec

    record: dict[str, Any] = {
        "source_task": sources.source_task,
        "mode": mode,
        "variant": base.variant,
        "anneal_steps": None,
        "model": None,
        "proposal": None,
    }
    adapted = None
    if sources.model is not None:
        source_model, meta = _load_source_model(sources.model, sources.model_kind, target)
        adapted, carried, refit = transfer_model(source_model, target)
        record["model"] = _source_record(sources.model, sources.model_kind, meta.get("task"))
        record["source_task"] = record["source_task"] or meta.get("task")
        record["kinematics"] = (
            None
            if adapted.kinematics is None
            else "carried over"
            if carried
            else "new, trained from the target's poses"
        )
        # (--frozen: fitted beside the model, which stays bit-identical, for its reported loss and errors)
        record["task_loss_scale"] = (
            {"fitted on the first target batch": refit}
            if refit
            else "carried over"
            if target.task_groups
            else None
        )
        adapted_meta = make_metadata(
            MODEL_KIND,
            target.name,
            target.to_json(),
            parents=[{k: v for k, v in record["model"].items() if k != "task"}],
            normalizer={k: v.tolist() for k, v in _normalizer(adapted).items()},
            architecture=adapted.architecture(),
            transferred_from=meta.get("task"),
            kinematics_trained=(adapted.kinematics is None or carried),
            loss_std_refit=refit,
        )
    weight = None
    if sources.proposal is not None:
        pmeta = check_proposal(sources.proposal, target)
        m = anneal_steps or DEFAULT_ANNEAL_STEPS
        weight = f"linear:1,0,{m}"
        record["anneal_steps"] = m
        record["proposal"] = _source_record(sources.proposal, PROPOSAL_KIND, pmeta.get("task"))
        record["source_task"] = record["source_task"] or pmeta.get("task")
    config = replace(
        base,
        variant="mpc-mpo-bc",
        p_plan=None if mpc else 0.0,
        model=str(out / MODEL_FILE) if adapted is not None else None,
        freeze_model=mode == "frozen",
        proposal=sources.proposal,
        proposal_weight=weight,
    )
    validate(config)  # refused before the lock file is made
    with OutputLock(
        out
    ):  # one writer per run directory, from its first look at `out` to the run's end
        return _transfer_locked(
            config,
            out,
            record,
            resume,
            adapted,
            adapted_meta if adapted is not None else None,
            callback,
        )


def _transfer_locked(
    config: FinetuneConfig,
    out: Path,
    record: dict[str, Any],
    resume: bool,
    adapted: Any,
    adapted_meta: dict[str, Any] | None,
    callback: Any,
) -> RunResult:
    """transfer's writes, under `out`'s lock: transfer-model.pt, then the finetune run."""
    if resume:
        _check_same_sources(out, record)
    restart = out.is_dir() and {p.name for p in out.iterdir()} <= {
        MODEL_FILE
    }  # killed before run.json
    fresh = not resume and (not out.exists() or restart)
    if adapted is not None and not resume:
        if not fresh:
            raise MbrlError(f"{out} exists; pass --resume to continue it or choose another --out")
        save_checkpoint(out / MODEL_FILE, adapted_meta, {"model": adapted.state_dict()})
    try:
        return finetune(
            config,
            out,
            resume=resume,
            callback=callback,
            extra_metadata={"transfer": record},
            prepared=(MODEL_FILE,) if fresh else (),
            locked=True,
        )
    except BaseException:
        if (
            fresh and out.exists() and not (out / "run.json").exists()
        ):  # refused before any work: leave nothing
            shutil.rmtree(out, ignore_errors=True)
        raise


def _check_same_sources(out: Path, record: dict[str, Any]) -> None:
    """On --resume: the sources must be the files the run started from (sha256 in run.json)."""
    try:
        started = json.loads((out / "run.json").read_text()).get("transfer") or {}
    except (OSError, ValueError):
        return  # no readable run.json: finetune's resume refuses it in its own words
    for part in ("model", "proposal"):
        old, new = started.get(part), record.get(part)
        if old and new and old.get("sha256") != new.get("sha256"):
            raise MbrlError(
                f"{new['path']}: changed since {out} started from it (sha256 {old.get('sha256', '?')[:12]}... "
                f"then, {new['sha256'][:12]}... now); resume with the same {part} source"
            )


def _normalizer(model: Any) -> dict[str, Any]:
    return {
        k: getattr(model, k).detach().cpu().numpy()
        for k in ("input_mean", "input_std", "output_mean", "output_std", "loss_std")
    }
