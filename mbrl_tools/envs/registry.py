"""The task registry: names -> task factories, imported lazily.

`make_task("ant-walk-forward", episode_steps=100)` builds a task; keyword arguments are
the task's config (recorded in every artifact made from it). Each entry also holds the
task's planner defaults (`default_planner_temperature`): they are not part of the task's
spec, so artifacts made before they existed read the same.
"""

from __future__ import annotations

import importlib
import importlib.util
from dataclasses import dataclass, field
from typing import Any

from mbrl_tools.envs.base import Task
from mbrl_tools.core.errors import MbrlError


class UnknownTaskError(MbrlError):
    pass


# The paper's best SMC temperature τ (appendix E, "From scratch results": τ = 0.01 for
# every task except the Ant walking tasks, where τ = 0.1 worked best).
DEFAULT_PLANNER_TEMPERATURE = 0.01
ANT_WALK_PLANNER_TEMPERATURE = 0.1


@dataclass(frozen=True)
class TaskEntry:
    module: str
    factory: str
    kwargs: dict[str, Any] = field(default_factory=dict)
    description: str = ""
    planner_temperature: float = DEFAULT_PLANNER_TEMPERATURE  # SMC τ when none is given


TASKS: dict[str, TaskEntry] = {
    "ant-walk-forward": TaskEntry("mbrl_tools.envs.ant.walk", "AntWalkTask", {"direction": 1.0},
                                  "Ant walks along +x of a corridor; r = v . e_target", ANT_WALK_PLANNER_TEMPERATURE),
    "ant-walk-backward": TaskEntry("mbrl_tools.envs.ant.walk", "AntWalkTask", {"direction": -1.0},
                                   "Ant walks along -x of a corridor; r = v . e_target", ANT_WALK_PLANNER_TEMPERATURE),
    "ant-gttp": TaskEntry("mbrl_tools.envs.gttp", "make_gttp_task", {"embodiment": "ant"},
                          "Ant go-to-target-pose (appendix A.2)"),
    "op3-walk-forward": TaskEntry("mbrl_tools.envs.op3.walk", "make_op3_walk_task", {"direction": 1.0},
                                  "OP3 walks forward; r = v . e_target + pose regulariser"),
    "op3-walk-backward": TaskEntry("mbrl_tools.envs.op3.walk", "make_op3_walk_task", {"direction": -1.0},
                                   "OP3 walks backward; r = v . e_target + pose regulariser"),
    "op3-gttp": TaskEntry("mbrl_tools.envs.gttp", "make_gttp_task", {"embodiment": "op3"},
                          "OP3 go-to-target-pose (appendix A.2)"),
    "point-mass-reach": TaskEntry("mbrl_tools.envs.point.reach", "PointMassReachTask", {},
                                  "2-D point mass, forces as actions, pushed to a fixed goal; known optimum"),
}
for _domain in ("walker", "humanoid"):
    for _name in ("stand", "walk", "run"):
        TASKS[f"{_domain}-{_name}"] = TaskEntry(
            "mbrl_tools.envs.suite.tasks", "SuiteTask", {"domain": _domain, "task": _name},
            f"Control Suite {_domain}-{_name}")


def default_planner_temperature(name: str) -> float:
    """The task's default SMC τ: 0.1 on the Ant walking tasks, 0.01 elsewhere (unknown names too)."""
    entry = TASKS.get(name)
    return entry.planner_temperature if entry is not None else DEFAULT_PLANNER_TEMPERATURE


def default_value_bootstrap(name: str) -> bool:
    """Whether the MPC actor's planner bootstraps with the critic by default: the paper's
    choice, on for the Ant and OP3 walking tasks (App. E.2), off for GTTP (App. E.2) and
    for the Control Suite (its presented results are without; bootstrapping made no
    significant difference there) and the point mass."""
    return name.startswith(("ant-walk", "op3-walk"))


def task_names(available_only: bool = True) -> list[str]:
    """Registered task names (only those whose module exists, by default)."""
    names = []
    for name, entry in TASKS.items():
        if available_only and importlib.util.find_spec(entry.module) is None:
            continue
        names.append(name)
    return names


# The task options a user may set (`--config KEY=VALUE`), with their type and range:
# checked here, once, so a bad key or value is one line naming it, never a traceback.
_COMMON_KEYS = {"episode_steps": ("int", 1)}
_NOISE_KEYS = {"joint_noise": ("float", 0.0), "yaw_noise": ("float", 0.0)}
CONFIG_KEYS: dict[str, dict[str, tuple[str, Any]]] = {
    "mbrl_tools.envs.ant.walk": {**_COMMON_KEYS, **_NOISE_KEYS},
    "mbrl_tools.envs.op3.walk": {**_COMMON_KEYS, **_NOISE_KEYS, "model_path": ("file", None)},
    "mbrl_tools.envs.gttp": {**_COMMON_KEYS, "poses": ("file", None), "model_path": ("file", None),
                             "curriculum_offset": ("int", 0)},  # upper bound (M) checked by the task
    "mbrl_tools.envs.suite.tasks": dict(_COMMON_KEYS),
    "mbrl_tools.envs.point.reach": dict(_COMMON_KEYS),
}


def check_task_config(name: str, config: dict[str, Any]) -> dict[str, Any]:
    """`config` checked against the task's declared options: known keys, types, ranges."""
    import math
    import os

    entry = TASKS[name]
    declared = CONFIG_KEYS.get(entry.module, {})
    out: dict[str, Any] = {}
    for key, value in config.items():
        if key not in declared:
            known = ", ".join(sorted(declared)) or "none"
            raise MbrlError(f"unknown task option {key!r} for {name}; known: {known}")
        kind, low = declared[key]
        if kind == "int":
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise MbrlError(f"task option {key} must be an integer of at least {low}, got {value!r}")
        elif kind == "float":
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value < low:
                raise MbrlError(f"task option {key} must be a finite number of at least {low:g}, got {value!r}")
            value = float(value)
        elif kind == "file":
            if not isinstance(value, str) or not value:
                raise MbrlError(f"task option {key} must be a path, got {value!r}")
            if not os.path.exists(value):
                raise MbrlError(f"task option {key}={value}: no such file or directory")
        out[key] = value
    return out


def make_task(name: str, **config: Any) -> Task:
    """Build a task by name; `config` overrides its defaults (e.g. episode_steps)."""
    entry = TASKS.get(name)
    if entry is None or importlib.util.find_spec(entry.module) is None:
        known = ", ".join(task_names())
        raise UnknownTaskError(f"unknown task {name!r}; known tasks: {known}")
    config = check_task_config(name, config)
    factory = getattr(importlib.import_module(entry.module), entry.factory)
    return factory(name=name, **entry.kwargs, **config)
