"""What a finetune run exports for other commands: policy.pt, proposal.pt, model.pt and snapshots/.

At every evaluation the run rewrites policy.pt (the actors' policy, a `proposal`
checkpoint: plan-eval --proposal, collect --policy checkpoint:), with --train-proposal
proposal.pt (the task-agnostic proposal), and for a planning variant model.pt (the
learner's dynamics model, a `dynamics-model` checkpoint: plan-eval --model, model-eval,
transfer --model); every --snapshot-every env steps it copies them to snapshots/. Each
names the run's run.json and the run's parents.
"""

from __future__ import annotations

import datetime as _dt
import os
import shutil
from dataclasses import fields
from pathlib import Path
from typing import Any

from mbrl_tools.agents.learner import Learner
from mbrl_tools.core.artifacts import make_metadata, parent_record, save_checkpoint
from mbrl_tools.core.outputs import json_safe
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.stages.finetune.config import FinetuneConfig
from mbrl_tools.stages.finetune.layout import POLICY_KIND, RUN_KIND


class RunExports:
    """The exports of one run (`config`: resolved) and the metadata of its artifacts."""

    def __init__(
        self,
        out: Path,
        paths: dict[str, Path],
        config: FinetuneConfig,
        spec: TaskSpec,
        parents: list[dict[str, Any]],
        extra_metadata: dict[str, Any],
    ):
        self.out, self.paths, self.config, self.spec = out, paths, config, spec
        self.parents, self.extra_metadata = parents, extra_metadata
        self._cache: dict[str, dict[str, Any]] = {}

    def metadata(self, kind: str, **extra: Any) -> dict[str, Any]:
        """Artifact metadata; the expensive part (versions, git) is computed once per run."""
        if kind not in self._cache:
            self._cache[kind] = make_metadata(
                kind,
                self.config.task,
                self.spec.to_json(),
                seeds={"seed": self.config.seed},
                **self.extra_metadata,
            )  # a transfer's lineage
        saved = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        return json_safe({**self._cache[kind], "saved": saved, **extra})

    def write(self, learner: Learner, env_steps: int, last_eval: dict[str, Any] | None) -> None:
        """policy.pt; with --train-proposal proposal.pt; with planning model.pt (not at learner step 0)."""
        meta = self.metadata(
            POLICY_KIND,
            parents=[parent_record(self.paths["run.json"], RUN_KIND)] + self.parents,
            embodiment=self.spec.embodiment,
            policy={
                "groups": [g.name for g in self.spec.observation_groups],
                "hidden": list(self.config.policy_hidden),
            },
            finetune={
                "run": str(self.out),
                "variant": self.config.variant,
                "env_steps": env_steps,
                "learner_steps": learner.steps,
                "weights": "the actors' (target) policy",
                "eval_return_mean": (last_eval or {}).get("return_mean"),
            },
        )
        weights = {
            k: v.detach().to("cpu").float().clone() for k, v in learner.actor_weights().items()
        }
        save_checkpoint(self.paths["policy.pt"], meta, {"policy": weights})
        if self.config.train_proposal and learner.proposal_weights() is not None:
            from mbrl_tools.agents.mpc.builder import export_proposal

            meta = self.metadata(
                POLICY_KIND,
                parents=[parent_record(self.paths["run.json"], RUN_KIND)] + self.parents,
                embodiment=self.spec.embodiment,
                finetune={
                    "run": str(self.out),
                    "variant": self.config.variant,
                    "env_steps": env_steps,
                    "learner_steps": learner.steps,
                    "weights": "the task-agnostic proposal (BC on executed actions)",
                },
            )
            export_proposal(self.paths["proposal.pt"], learner, meta)
        models = learner.dynamics()
        if (
            self.config.p_plan
            and learner.steps > 0
            and models is not None
            and models.model is not None
        ):
            self.model(
                learner, env_steps
            )  # not at step 0 (a transfer's loss scales are refit on the first batch)

    def snapshot(self, env_steps: int, last_snapshot: int) -> int:
        """Copy the exports just written (policy.pt; mpc-*: model.pt, proposal.pt) to
        snapshots/NAME-ENVSTEPS.pt when a snapshot is due. Their metadata name the env step;
        small (about 0.3 MB a policy), they are what outlives a machine. Returns the new
        `last_snapshot` (env steps // snapshot_every of the last snapshot)."""
        every = self.config.snapshot_every
        if not every or env_steps // every <= last_snapshot:
            return last_snapshot
        folder = self.out / "snapshots"
        folder.mkdir(exist_ok=True)
        for name in ("policy.pt", "proposal.pt", "model.pt"):
            source = self.paths.get(name)
            if source is not None and source.exists():
                target = folder / f"{source.stem}-{env_steps:08d}.pt"
                shutil.copyfile(source, target.with_suffix(".tmp"))
                os.replace(target.with_suffix(".tmp"), target)
        return env_steps // every

    def model(self, learner: Learner, env_steps: int) -> None:
        """model.pt: the learner's dynamics model as a `dynamics-model` checkpoint (plan-eval
        --model, model-eval, transfer --model), with the loss scales its errors are reported on."""
        from mbrl_tools.models.loading import KIND as MODEL_KIND
        from mbrl_tools.models.normalizer import Normalizer

        models = learner.dynamics()
        state = {k: v.detach().to("cpu", copy=True) for k, v in models.model.state_dict().items()}
        state["loss_std"] = (
            models.loss_std().detach().to("cpu", copy=True)
        )  # a frozen transfer's refit scales
        normalizer = Normalizer(
            **{f.name: state[f.name].numpy() for f in fields(Normalizer)}
        ).to_json()
        meta = self.metadata(
            MODEL_KIND,
            parents=[parent_record(self.paths["run.json"], RUN_KIND)] + self.parents,
            normalizer=normalizer,
            architecture=models.model.architecture(),
            kinematics_trained=True,
            loss_std_refit=list(models.refit_loss_std),
            finetune={
                "run": str(self.out),
                "variant": self.config.variant,
                "env_steps": env_steps,
                "learner_steps": learner.steps,
                "weights": (
                    "the frozen --model's networks (unchanged), with the loss "
                    "scales and any new kinematics model fitted in this run"
                )
                if self.config.freeze_model
                else "the learner's dynamics model",
            },
        )
        save_checkpoint(self.paths["model.pt"], meta, {"model": state})
