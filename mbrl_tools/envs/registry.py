"""The task registry: names -> task factories, imported lazily.

`make_task("ant-walk-forward", episode_steps=100)` builds a task; keyword arguments are
the task's config (recorded in every artifact made from it).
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


@dataclass(frozen=True)
class TaskEntry:
    module: str
    factory: str
    kwargs: dict[str, Any] = field(default_factory=dict)
    description: str = ""


TASKS: dict[str, TaskEntry] = {
    "ant-walk-forward": TaskEntry("mbrl_tools.envs.ant.walk", "AntWalkTask", {"direction": 1.0},
                                  "Ant walks along +x of a corridor; r = v . e_target"),
    "ant-walk-backward": TaskEntry("mbrl_tools.envs.ant.walk", "AntWalkTask", {"direction": -1.0},
                                   "Ant walks along -x of a corridor; r = v . e_target"),
    "ant-gttp": TaskEntry("mbrl_tools.envs.gttp", "make_gttp_task", {"embodiment": "ant"},
                          "Ant go-to-target-pose (appendix A.2)"),
    "op3-walk-forward": TaskEntry("mbrl_tools.envs.op3.walk", "make_op3_walk_task", {"direction": 1.0},
                                  "OP3 walks forward; r = v . e_target + pose regulariser"),
    "op3-walk-backward": TaskEntry("mbrl_tools.envs.op3.walk", "make_op3_walk_task", {"direction": -1.0},
                                   "OP3 walks backward; r = v . e_target + pose regulariser"),
    "op3-gttp": TaskEntry("mbrl_tools.envs.gttp", "make_gttp_task", {"embodiment": "op3"},
                          "OP3 go-to-target-pose (appendix A.2)"),
}
for _domain in ("walker", "humanoid"):
    for _name in ("stand", "walk", "run"):
        TASKS[f"{_domain}-{_name}"] = TaskEntry(
            "mbrl_tools.envs.suite.tasks", "SuiteTask", {"domain": _domain, "task": _name},
            f"Control Suite {_domain}-{_name}")


def task_names(available_only: bool = True) -> list[str]:
    """Registered task names (only those whose module exists, by default)."""
    names = []
    for name, entry in TASKS.items():
        if available_only and importlib.util.find_spec(entry.module) is None:
            continue
        names.append(name)
    return names


def make_task(name: str, **config: Any) -> Task:
    """Build a task by name; `config` overrides its defaults (e.g. episode_steps)."""
    entry = TASKS.get(name)
    if entry is None or importlib.util.find_spec(entry.module) is None:
        known = ", ".join(task_names())
        raise UnknownTaskError(f"unknown task {name!r}; known tasks: {known}")
    factory = getattr(importlib.import_module(entry.module), entry.factory)
    return factory(name=name, **entry.kwargs, **config)
