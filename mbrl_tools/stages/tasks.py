"""`mbrl tasks`: each registered task's spec and which of the toolkit's paths it supports.

Every task supports `collect`, the simulator planners and the model-free agents. The
learned-model paths (`train-model`, learned-model `plan-eval`, the `mpc-*` variants) need
a dynamics model for the embodiment (`models.structure.EMBODIMENT_GROUPS`) and a reward
computable from observations (`envs.registry.observation_reward`); a row says which model
(structured: the paper's per-group model with the joint-angle equation; plain per-group:
every group integrates its own predicted rate) and which reward (the task's own, or a
stand-in the planner scores with, e.g. GTTP's observation-only planner reward).
"""

from __future__ import annotations

from typing import Any, Sequence

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.envs.registry import TASKS, has_observation_task_reward, make_task, task_names
from mbrl_tools.models.integration import is_gttp
from mbrl_tools.models.structure import EMBODIMENT_GROUPS


def model_kind(spec: Any) -> str:
    """The learned dynamics model `train-model` builds for the task, or "none"."""
    roles = EMBODIMENT_GROUPS.get(spec.embodiment)
    if roles is None:
        return "none"
    kind = "structured" if roles.joint_angles is not None else "plain per-group"
    return kind + " + kinematics" if is_gttp(spec) else kind


def model_reward(spec: Any) -> str:
    """What a learned model scores a step with: the task reward, a stand-in, or none."""
    entry = TASKS.get(spec.name)
    if entry is None or entry.observation_reward is None:
        return "none"
    return "task" if has_observation_task_reward(spec) else "stand-in"


def task_rows(names: Sequence[str] | None = None) -> tuple[list[dict[str, Any]], dict[str, str]]:
    """(one dict per task: its spec, group sizes and supported paths; {name: why} of the
    registered tasks that cannot be built here, e.g. the OP3 model not installed). Names
    given explicitly must all build (their error propagates)."""
    rows, skipped = [], {}
    for name in names or task_names():
        try:
            spec = make_task(name).spec
        except MbrlError as exc:
            if names:
                raise
            skipped[name] = str(exc)
            continue
        info = spec.to_json()
        info["proprioceptive_groups"] = {g.name: list(g.shape) for g in spec.proprio_groups}
        info["task_groups"] = {g.name: list(g.shape) for g in spec.task_groups}
        info["proprioceptive_size"] = spec.proprio_size
        info["task_observation_size"] = sum(g.size for g in spec.task_groups)
        info["description"] = TASKS[name].description
        info["learned_model"] = model_kind(spec)
        info["learned_model_reward"] = model_reward(spec)
        info["learned_model_paths"] = (
            info["learned_model"] != "none" and info["learned_model_reward"] != "none"
        )
        rows.append(info)
    return rows, skipped
