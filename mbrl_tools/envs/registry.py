"""The task registry: names -> task factories, imported lazily, and the facts about each task.

`make_task("ant-walk-forward", episode_steps=100)` builds a task; keyword arguments are
the task's config (recorded in every artifact made from it). Each entry also holds what
the layers above need to know about a task and would otherwise look up by its name: the
per-step reward bounds (the critic's support), the paper's actor steps per learner step,
whether MPC bootstraps with the critic, the SMC temperature, and how far a video's camera
stands from the robot. They are not part of the
task's spec, so artifacts made before they existed read the same. Adding a task is one
entry here (and its module); no code outside `envs/` tests a task's name.

Per-step reward bounds [r_min, r_max] (the critic's support is bounds / (1 - γ), see
`agents/mpo/networks.critic_support`):
  walker-*, humanoid-*   r in [0, 1] (dm_control tolerances)
  ant-walk-*             r = v . e_target, m/s, negative when walking the wrong way; the
                         Ant sustains about 3 m/s: [-1, 3] (the paper's 0..300 top)
  op3-walk-*             r = v . e_target + 0.1 pose term; the OP3 is slower (well under
                         1 m/s): [-0.5, 1.1]
  ant-gttp, op3-gttp     r = r_dense (in [0, 1]) + 50 on success; a new target follows each
                         success, so the bonus comes at most about once per 10 steps (the
                         Ant needs 10 steps above threshold; for the OP3, N = 1, this is a
                         declared assumption): [0, 1 + 50/10]
  point-mass-reach       r = 1 - |p - goal| / |goal|: 1 at the goal; below -2 only 1.5 m
                         off, out of reach of 50 steps at its top speed (2 m/s): [-2, 1]
"""

from __future__ import annotations

import importlib
import importlib.util
from dataclasses import dataclass, field
from typing import Any, Callable

from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.envs.base import Task
from mbrl_tools.core.errors import MbrlError


class UnknownTaskError(MbrlError):
    pass


# The paper's best SMC temperature τ (appendix E, "From scratch results": τ = 0.01 for
# every task except the Ant walking tasks, where τ = 0.1 worked best).
DEFAULT_PLANNER_TEMPERATURE = 0.01
ANT_WALK_PLANNER_TEMPERATURE = 0.1


# The paper's rate limit (App. E.1): 16 actor steps per learner step on GTTP, 8 on walking.
GTTP_STEPS_PER_UPDATE = 16
DEFAULT_STEPS_PER_UPDATE = 8

# A video's tracking camera, metres from the torso: the robot's size sets it (`mbrl video`)
DEFAULT_CAMERA_DISTANCE = 4.0


@dataclass(frozen=True)
class TaskEntry:
    """A task's factory and the facts the layers above need about it (module docstring)."""

    module: str
    factory: str
    kwargs: dict[str, Any] = field(default_factory=dict)
    description: str = ""
    reward_bounds: tuple[float, float] | None = None  # per-step [r_min, r_max]; None: not declared
    planner_temperature: float = DEFAULT_PLANNER_TEMPERATURE  # SMC τ when none is given
    steps_per_update: int = DEFAULT_STEPS_PER_UPDATE  # actor steps per learner step
    # MPC bootstraps with the critic: the paper's choice, on for the Ant and OP3 walking
    # tasks (App. E.2), off for GTTP (App. E.2), the Control Suite (its presented results
    # are without; bootstrapping made no significant difference there) and the point mass
    value_bootstrap: bool = False
    # A learned model's reward: the name of a function of `module`, spec -> (observation
    # groups -> reward [B], torch), or None where there is none
    observation_reward: str | None = "observation_reward"
    observation_reward_is_task_reward: bool = (
        True  # False: a planner's stand-in (GTTP, most of the Suite)
    )
    camera_distance: float = DEFAULT_CAMERA_DISTANCE  # `mbrl video`'s, metres from the torso


_ANT = dict(camera_distance=3.5)
_OP3 = dict(camera_distance=1.4)
_ANT_WALK = dict(
    **_ANT,
    reward_bounds=(-1.0, 3.0),
    planner_temperature=ANT_WALK_PLANNER_TEMPERATURE,
    value_bootstrap=True,
)
_OP3_WALK = dict(**_OP3, reward_bounds=(-0.5, 1.1), value_bootstrap=True)
_GTTP = dict(
    reward_bounds=(0.0, 6.0),
    steps_per_update=GTTP_STEPS_PER_UPDATE,
    observation_reward_is_task_reward=False,
)

TASKS: dict[str, TaskEntry] = {
    "ant-walk-forward": TaskEntry(
        "mbrl_tools.envs.ant.walk",
        "AntWalkTask",
        {"direction": 1.0},
        "Ant walks along +x of a corridor; r = v . e_target",
        **_ANT_WALK,
    ),
    "ant-walk-backward": TaskEntry(
        "mbrl_tools.envs.ant.walk",
        "AntWalkTask",
        {"direction": -1.0},
        "Ant walks along -x of a corridor; r = v . e_target",
        **_ANT_WALK,
    ),
    "ant-gttp": TaskEntry(
        "mbrl_tools.envs.gttp",
        "make_gttp_task",
        {"embodiment": "ant"},
        "Ant go-to-target-pose (appendix A.2)",
        **_GTTP,
        **_ANT,
    ),
    "op3-walk-forward": TaskEntry(
        "mbrl_tools.envs.op3.walk",
        "make_op3_walk_task",
        {"direction": 1.0},
        "OP3 walks forward; r = v . e_target + pose regulariser",
        **_OP3_WALK,
    ),
    "op3-walk-backward": TaskEntry(
        "mbrl_tools.envs.op3.walk",
        "make_op3_walk_task",
        {"direction": -1.0},
        "OP3 walks backward; r = v . e_target + pose regulariser",
        **_OP3_WALK,
    ),
    "op3-gttp": TaskEntry(
        "mbrl_tools.envs.gttp",
        "make_gttp_task",
        {"embodiment": "op3"},
        "OP3 go-to-target-pose (appendix A.2)",
        **_GTTP,
        **_OP3,
    ),
    "point-mass-reach": TaskEntry(
        "mbrl_tools.envs.point.reach",
        "PointMassReachTask",
        {},
        "2-D point mass, forces as actions, pushed to a fixed goal; known optimum",
        reward_bounds=(-2.0, 1.0),
        camera_distance=1.5,
    ),
}
for _domain in ("walker", "humanoid"):
    for _name in ("stand", "walk", "run"):
        TASKS[f"{_domain}-{_name}"] = TaskEntry(
            "mbrl_tools.envs.suite.tasks",
            "SuiteTask",
            {"domain": _domain, "task": _name},
            f"Control Suite {_domain}-{_name}",
            reward_bounds=(0.0, 1.0),
            observation_reward_is_task_reward=(_domain, _name) == ("walker", "stand"),
        )


def task_entry(name: str) -> TaskEntry:
    """The registry entry of `name`, or a one-line error listing the known tasks."""
    entry = TASKS.get(name)
    if entry is None:
        raise UnknownTaskError(f"unknown task {name!r}; known tasks: {', '.join(TASKS)}")
    return entry


def default_planner_temperature(name: str) -> float:
    """The task's default SMC τ: 0.1 on the Ant walking tasks, 0.01 elsewhere (unknown names too)."""
    entry = TASKS.get(name)
    return entry.planner_temperature if entry is not None else DEFAULT_PLANNER_TEMPERATURE


def default_value_bootstrap(name: str) -> bool:
    """Whether the MPC actor's planner bootstraps with the critic by default (`TaskEntry.value_bootstrap`)."""
    entry = TASKS.get(name)
    return entry.value_bootstrap if entry is not None else False


def default_steps_per_update(name: str) -> int:
    """The paper's actor steps per learner step for the task: 16 on GTTP, 8 elsewhere (unknown names too)."""
    entry = TASKS.get(name)
    return entry.steps_per_update if entry is not None else DEFAULT_STEPS_PER_UPDATE


def camera_distance(name: str) -> float:
    """How far `mbrl video`'s tracking camera stands from the task's robot, in metres
    (`DEFAULT_CAMERA_DISTANCE` for a name the registry does not hold)."""
    entry = TASKS.get(name)
    return entry.camera_distance if entry is not None else DEFAULT_CAMERA_DISTANCE


def reward_bounds(name: str) -> tuple[float, float]:
    """The task's declared per-step reward bounds, or a one-line error saying how to set a support."""
    entry = TASKS.get(name)
    if entry is None or entry.reward_bounds is None:
        raise MbrlError(
            f"no reward bounds known for task {name!r}: set critic_v_min and critic_v_max"
        )
    return entry.reward_bounds


def observation_reward(spec: TaskSpec) -> Callable[[dict[str, Any]], Any]:
    """The reward a learned model scores a step with, from its post-step observation groups
    (torch, batched [B]): the task reward's torch twin, or GTTP's planner reward."""
    entry = TASKS.get(spec.name)
    if entry is None or entry.observation_reward is None:
        groups = sorted(g.name for g in spec.task_groups)
        raise MbrlError(
            f"task {spec.name}: no observation-based reward for task groups {groups} "
            f"in the learned model yet"
        )
    return getattr(importlib.import_module(entry.module), entry.observation_reward)(spec)


def has_observation_task_reward(spec: TaskSpec) -> bool:
    """Whether `observation_reward(spec)` is the task reward itself (False: GTTP's planner reward)."""
    entry = TASKS.get(spec.name)
    return (
        entry is not None
        and entry.observation_reward is not None
        and entry.observation_reward_is_task_reward
    )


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
    "mbrl_tools.envs.gttp": {
        **_COMMON_KEYS,
        "poses": ("file", None),
        "model_path": ("file", None),
        "curriculum_offset": ("int", 0),
    },  # upper bound (M) checked by the task
    "mbrl_tools.envs.suite.tasks": dict(_COMMON_KEYS),
    "mbrl_tools.envs.point.reach": dict(_COMMON_KEYS),
}


def check_task_config(name: str, config: dict[str, Any]) -> dict[str, Any]:
    """`config` checked against the task's declared options: known keys, types, ranges."""
    import math

    from mbrl_tools.envs.task_files import resolve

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
                raise MbrlError(
                    f"task option {key} must be an integer of at least {low}, got {value!r}"
                )
        elif kind == "float":
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not math.isfinite(value)
                or value < low
            ):
                raise MbrlError(
                    f"task option {key} must be a finite number of at least {low:g}, got {value!r}"
                )
            value = float(value)
        elif kind == "file":
            if not isinstance(value, str) or not value:
                raise MbrlError(f"task option {key} must be a path, got {value!r}")
            if not resolve(value).exists():  # a path, or a built-in file's recorded name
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
