"""Go-to-target-pose (GTTP) for the Ant and the OP3 (paper appendix A.2).

A target pose (from a pose library, see `poses.py`) is placed relative to the agent;
the agent is rewarded for matching it and gets a sparse bonus when it has; a new target
is then sampled.

Reward of step t (task state of step t, physics after the step):
  r_dense = 0.6 exp(-(m d / 0.3)^2) r_pose + 0.4 exp(-(m d / 2)^2), d = |COM - COM_ref|
  r = r_dense + S * [r_dense > threshold for N consecutive steps, this one included]
  Ant (m 1, threshold 0.8, N 10, S 50):
    r_pose = 0.5 exp(-d_root) (0.4 r_pos + 0.6 r_quat) + 0.5 exp(-0.1 d_root)
    r_pos = exp(-0.85 sum_b |p_b - p_root - (p_b_ref - p_root_ref)|^2)
    r_quat = exp(-4 sum_b angle(q_b, q_b_ref)^2)
  OP3 (m 4, threshold 0.65, N 1, S 50):
    r_pose = 0.1 r_com + 0.1 r_vel + 0.15 r_app + 0.65 r_quat  (the paper omits r_vel's
    weight; 0.1 makes the weights sum to 1)
    r_com = exp(-40 |COM - COM_ref|^2), r_vel = exp(-0.1 |qvel_j - qvel_j_ref|^2),
    r_app = exp(-160 sum_e |p_e - p_root - (p_e_ref - p_root_ref)|^2) over hands, feet, head,
    r_quat = exp(-2 sum_b angle(q_b, q_b_ref)^2)
  Body positions are relative to the root (torso) so that they measure the posture, not
  the place; body orientations are world-frame, so the target's heading counts. The root
  is the torso body; the bodies b are the torso and every robot body below it.

Planner reward (from observations only; d_root = |target_root_pos|, dq = target_joints):
  OP3: 0.5 (0.9 e^{-d_root} + 0.1 e^{-d_root/10}) 0.6 e^{-2|dq|^2/J} + 0.5 e^{-d_root/10}
  Ant: the same with d_root / 4 and d_root / 40.

Task observations (egocentric, the agent's torso frame; `target_` groups):
  target_joints (J)           target joint angles minus current ones
  target_root_pos (3)         target torso position relative to the torso
  target_root_quat (4)        target torso orientation relative to the torso
  target_bodies_pos (nb x 3)  target minus current position of each non-torso body
  target_bodies_quat (nb x 4) rotation from each body to its target (body frame)
  Ant: 8 + 3 + 4 + 36 + 48 = 99 (paper: 107); OP3: 20 + 3 + 4 + 60 + 80 = 167 (paper: 163).
  Quaternions have w >= 0.

Target sampling (in the environment only): a library pose, heading = agent heading +
U(-120, 120) deg, placed at distance U[k a, k b] with k = min((m + c) / M, 1) (m targets
reached so far, M = 4 phases) in the direction agent heading + U(-120, 120) deg from the
agent's root. Episodes start in a random library pose at the origin.

The curriculum offset c (task option `curriculum_offset`, 0..M) is the reading of the
paper's curriculum. c = 0 is the appendix's formula read literally: the first target lies
under the robot, and a motionless Ant then earns r_dense >= 0.7 per step, more than the
paper's near-optimal agent (see README, "GTTP calibration"). c = 1 (the default) starts the
curriculum at its first phase, so the first target is U[a/4, b/4] away and the paper's
Table 1 rows hold. Artifacts record c in their task config; ones made before the option
existed lack the key and read as c = 0 (`LEGACY_CURRICULUM_OFFSET`).

Task state (vector; `TaskStateLayout`): the target's features (root pos/quat, joints,
joint velocities, COM, body positions and quats, appendages), the target's root qpos
(free joint, for the ghost), the counter of consecutive steps above threshold and the
number of targets reached. `next_task_state` updates the two counters; on success it
keeps the target (a new one is random and sampled by the environment only), so it equals
the environment's task state except on steps that reach a target.

Computation: the batched functions read MuJoCo's own fields of the states
(`envs/mujoco_fields.py`) and evaluate the reward and task observation in numpy
(`gttp_reward.dense_reward`, `task_observation`); the environment's step reads the same
fields from its MjData (all of a step's inputs in one call, `data_gather.DataGather`) and
evaluates them for its one state in Python floats (`gttp_reward.OneState`,
`Embodiment.proprio_one`), with the same bits: the planners see exactly what the
environment gives (tests/envs/test_gttp.py, tests/models/test_simulator_model.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import dm_env
import mujoco
import numpy as np

from mbrl_tools.envs import geometry as geo
from mbrl_tools.envs.base import Environment, Observation, Task
from mbrl_tools.envs.data_gather import DataGather
from mbrl_tools.envs.embodiment import Embodiment
from mbrl_tools.envs.embodiments import get_embodiment
from mbrl_tools.envs.gttp_reward import (
    OneState,
    PoseFeatures,
    dense_reward,
    relative_quats,
    task_observation,
)
from mbrl_tools.envs.mujoco_fields import FieldsBatch, MujocoFields
from mbrl_tools.envs.physics_env import PhysicsEnv, make_physics
from mbrl_tools.envs import task_files
from mbrl_tools.envs.poses import PoseLibrary, default_pose_path, load_pose_library
from mbrl_tools.core.spec import ObsGroup, TaskSpec
from mbrl_tools.core.errors import MbrlError


@dataclass(frozen=True)
class GttpConstants:
    mass_multiplier: float
    threshold: float
    steps: int  # N
    sparse: float  # S
    dist_min: float  # a
    dist_max: float  # b
    planner_scale: float  # d_root length scale of the planner reward
    episode_steps: (
        int  # default episode length (control steps), calibrated with the curriculum (README)
    )
    phases: int = 4  # M
    max_turn: float = np.deg2rad(120.0)


DEFAULT_CURRICULUM_OFFSET = 1  # c of k = min((m + c) / M, 1): the calibrated reading (README)
LEGACY_CURRICULUM_OFFSET = 0  # the reading of artifacts that do not record one


CONSTANTS = {
    "ant": GttpConstants(1.0, 0.8, 10, 50.0, 0.5, 5.0, 4.0, episode_steps=500),
    "op3": GttpConstants(4.0, 0.65, 1, 50.0, 0.05, 1.0, 1.0, episode_steps=1000),
}


class TaskStateLayout:
    """Slices of the GTTP task-state vector."""

    def __init__(self, body: Embodiment):
        nb, ne, nj = len(body.bodies) + 1, len(body.end_effectors), body.num_joints
        sizes = [
            ("root_pos", 3),
            ("body_pos", nb * 3),
            ("body_quat", nb * 4),
            ("com", 3),
            ("app", ne * 3),
            ("joints", nj),
            ("joints_vel", nj),
            ("root_qpos", 7),
            ("counter", 1),
            ("reached", 1),
        ]
        self.slices: dict[str, slice] = {}
        offset = 0
        for name, n in sizes:
            self.slices[name] = slice(offset, offset + n)
            offset += n
        self.size = offset
        self._shapes = {"body_pos": (nb, 3), "body_quat": (nb, 4), "app": (ne, 3)}

    def target(self, states: np.ndarray) -> PoseFeatures:
        states = np.atleast_2d(states)
        get = {
            k: states[:, s].reshape((states.shape[0],) + self._shapes.get(k, (s.stop - s.start,)))
            for k, s in self.slices.items()
            if k in PoseFeatures.__dataclass_fields__
        }
        return PoseFeatures(**get)

    def pack(
        self, target: PoseFeatures, root_qpos: np.ndarray, counter: float, reached: float
    ) -> np.ndarray:
        out = np.zeros(self.size)
        for name in PoseFeatures.__dataclass_fields__:
            out[self.slices[name]] = np.asarray(getattr(target, name))[0].reshape(-1)
        out[self.slices["root_qpos"]] = root_qpos
        out[self.slices["counter"]] = counter
        out[self.slices["reached"]] = reached
        return out


def _pose_bodies(body: Embodiment) -> np.ndarray:
    """Torso then `body.bodies` (cached on the embodiment: the env asks every step)."""
    cached = body.__dict__.get("_pose_bodies")
    if cached is None:
        cached = body.__dict__["_pose_bodies"] = np.concatenate([[body.torso], body.bodies]).astype(
            int
        )
    return cached


def _norm(x: np.ndarray) -> np.ndarray:
    """np.linalg.norm(x, axis=-1), bit for bit, without its per-call overhead."""
    return np.sqrt(np.add.reduce(x * x, axis=-1))


def features_from_fields(
    body: Embodiment, fields: FieldsBatch, joints_vel: np.ndarray | None = None
) -> PoseFeatures:
    """Features [B, ...] of a batch of MuJoCo fields (a live MjData, or states' `MujocoFields`)."""
    bodies, take = _pose_bodies(body), FieldsBatch.take
    return PoseFeatures(
        root_pos=fields.xpos[:, body.torso],
        body_pos=take(fields.xpos, bodies),
        body_quat=take(fields.xquat, bodies),
        com=fields.subtree_com[:, body.root_body],
        app=take(fields.site_xpos, body.end_effectors),
        joints=take(fields.qpos, body.joint_qpos),
        joints_vel=take(fields.qvel, body.joint_dof)
        if joints_vel is None
        else np.asarray(joints_vel, np.float64)[None],
    )


def planner_reward_from_obs(embodiment: str, obs: Observation) -> np.ndarray:
    """The appendix-A.2 planner reward [B], from observation groups only."""
    s = CONSTANTS[embodiment].planner_scale
    d_root = _norm(obs["target_root_pos"])
    dq = obs["target_joints"]
    joints = 0.6 * np.exp(-2.0 * np.sum(dq**2, axis=-1) / dq.shape[-1])
    near = 0.9 * np.exp(-d_root / s) + 0.1 * np.exp(-d_root / (10 * s))
    return 0.5 * near * joints + 0.5 * np.exp(-d_root / (10 * s))


def planner_reward_torch(embodiment: str) -> Callable[[dict[str, Any]], Any]:
    """Torch twin of `planner_reward_from_obs` (batched [B]), for learned-model planning.

    Held equal to the numpy original by tests/envs/test_reward_twins.py.
    """
    import torch

    s = CONSTANTS[embodiment].planner_scale

    def reward(obs: dict[str, torch.Tensor]) -> torch.Tensor:
        d_root = obs["target_root_pos"].norm(dim=-1)
        dq = obs["target_joints"]
        joints = 0.6 * torch.exp(-2.0 * dq.pow(2).sum(-1) / dq.shape[-1])
        near = 0.9 * torch.exp(-d_root / s) + 0.1 * torch.exp(-d_root / (10 * s))
        return 0.5 * near * joints + 0.5 * torch.exp(-d_root / (10 * s))

    return reward


def observation_reward(spec: TaskSpec) -> Callable[[dict[str, Any]], Any]:
    """The planner reward (not the task's: that needs simulator state) of a step from its
    post-step observation groups (torch, batched [B])."""
    return planner_reward_torch(spec.embodiment)


def counter_update(
    embodiment: str, dense: np.ndarray, counter: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(steps above threshold including this one, success flag) [B]."""
    c = CONSTANTS[embodiment]
    above = np.where(dense > c.threshold, counter + 1.0, 0.0)
    return above, above >= c.steps


class _GttpHooks:
    """Episode logic inside `PhysicsEnv`: targets, counters, ghost."""

    def __init__(self, task: "GttpTask"):
        self.task = task
        self.body = task.body
        self.state = np.zeros(task.layout.size)
        self._scratch = mujoco.MjData(self.body.model)
        self._gather: DataGather | None = None  # of the env's MjData, made at the first reset
        self._ctrl: np.ndarray | None = None  # its ctrl
        self._read: list[float] | None = None  # the post-step physics, read once a step
        self._cuts: tuple[
            int, ...
        ] = ()  # offsets in `_read` of OneState.step's and proprio_one's inputs
        self._values: tuple[OneState, float, list[float]] | None = None
        stops = np.cumsum([g.size for g in task.spec.observation_groups]).tolist()
        self._groups = [
            (g.name, slice(stop - g.size, stop))
            for g, stop in zip(task.spec.observation_groups, stops)
        ]
        self._constants = task.constants
        self._target: PoseFeatures | None = None
        self._one: OneState | None = None  # the current target's single-state functions
        self._counter_index = task.layout.slices["counter"].start

    def _bind(self, data: mujoco.MjData) -> None:
        """Read a step's inputs from `data` in one call: `OneState.step`'s, then `proprio_one`'s.

        Each entry is read once: `OneState.step`'s joints, joint velocities and torso xmat
        are those of `proprio_one`'s entries (the same MjData values) where these have them."""
        body, pose_bodies = self.body, _pose_bodies(self.body).tolist()
        proprio = body.proprio_entries()
        wanted = [("qpos", body.joint_qpos), ("qvel", body.joint_dof), ("xmat", [body.torso])]

        def same(a: tuple, b: tuple) -> bool:
            return a[0] == b[0] and list(a[1]) == list(b[1])

        entries = [entry for b in pose_bodies for entry in (("xpos", [b]), ("xquat", [b]))]
        entries += [("subtree_com", [body.root_body]), ("site_xpos", body.end_effectors)]
        entries += [w for w in wanted if not any(same(w, e) for e in proprio)]
        first = len(entries)  # proprio_one's entries: the rest
        entries += proprio
        self._gather, self._ctrl = DataGather(data, entries), data.ctrl
        starts = np.cumsum([0] + self._gather.sizes).tolist()
        where = [
            next(i for i in range(2 * len(pose_bodies) + 2, len(entries)) if same(w, entries[i]))
            for w in wanted
        ]
        # starts of com, sites, the sites' end and proprio_one's start; (start, stop) of joints, joints_vel, xmat
        n = 2 * len(pose_bodies)
        self._cuts = (
            starts[n],
            starts[n + 1],
            starts[n + 2],
            starts[first],
            *(k for i in where for k in (starts[i], starts[i + 1])),
        )

    # -- target poses --------------------------------------------------------------------
    def _library_qpos(
        self, index: int, xy: np.ndarray, yaw: float
    ) -> tuple[np.ndarray, np.ndarray]:
        lib, body = self.task.library, self.body
        qpos = self.body.model.qpos0.copy()
        rq = body.root_qpos
        qpos[rq : rq + 2] = xy
        qpos[rq + 2] = lib.root_height[index]
        turn = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
        qpos[rq + 3 : rq + 7] = geo.quat_normalize(geo.quat_mul(turn, lib.root_quat[index]))
        qpos[body.joint_qpos] = lib.joints[index]
        return qpos, lib.joints_vel[index]

    def _sample_target(self, physics: Any, rng: np.random.RandomState, reached: int) -> None:
        c, body, data = self.task.constants, self.body, physics.data.ptr
        rq = body.root_qpos
        xaxis = data.xmat[body.torso].reshape(3, 3)[:, 0]
        heading = np.arctan2(xaxis[1], xaxis[0])
        k = min((reached + self.task.curriculum_offset) / c.phases, 1.0)
        distance = rng.uniform(k * c.dist_min, k * c.dist_max)
        direction = heading + rng.uniform(-c.max_turn, c.max_turn)
        xy = data.qpos[rq : rq + 2] + distance * np.array([np.cos(direction), np.sin(direction)])
        index = int(rng.randint(len(self.task.library)))
        qpos, joints_vel = self._library_qpos(
            index, xy, heading + rng.uniform(-c.max_turn, c.max_turn)
        )
        scratch = self._scratch
        scratch.qpos[:] = qpos
        mujoco.mj_kinematics(body.model, scratch)
        mujoco.mj_comPos(body.model, scratch)
        target = features_from_fields(body, FieldsBatch.of_data(scratch), joints_vel)
        self.state = self.task.layout.pack(target, qpos[rq : rq + 7], 0.0, float(reached))
        self._target = self.task.layout.target(self.state)
        self._one = OneState(body.name, c.mass_multiplier, self._target)
        physics.ghost_qpos = qpos

    # -- episode hooks -------------------------------------------------------------------
    def initialize_episode(self, physics: Any, rng: np.random.RandomState) -> None:
        data = physics.data.ptr
        if self._gather is None or self._gather.data is not data:
            self._bind(data)
        index = int(rng.randint(len(self.task.library)))
        qpos, _ = self._library_qpos(index, np.zeros(2), rng.uniform(-np.pi, np.pi))
        data.qpos[:] = qpos
        data.ctrl[:] = (
            self.body.hold_ctrl(data, qpos[self.body.joint_qpos])
            if self.body.name == "op3"
            else 0.0
        )
        mujoco.mj_kinematics(self.body.model, data)
        self._read = None
        self._sample_target(physics, rng, reached=0)

    def before_step(self, physics: Any, action: np.ndarray) -> None:
        self.body.action_to_ctrl(action, out=self._ctrl)
        self._read = None

    def _evaluate(self) -> tuple[OneState, float, list[float]]:
        """(target's OneState, r_dense, task observation) of the post-step physics.

        One state: Python floats (`gttp_reward.OneState`), the batched functions' bits.
        Reward and observation of a step read the same physics, so its fields are read
        once a step, and evaluated again only when the step reached a target."""
        v = self._read
        if v is None:
            v = self._read = self._gather.read()
            self._values = None
        values, one = self._values, self._one
        if values is None or values[0] is not one:
            b, c, s, _, j0, j1, jv0, jv1, m0, m1 = self._cuts
            rows = iter(
                v
            )  # consecutive 7s from the start: each body's position and quaternion (the
            # zip with the target's bodies, first, stops after the last body)
            sites = iter(v[c:s])
            values = self._values = (
                one,
                *one.step(
                    v[:3],
                    zip(rows, rows, rows, rows, rows, rows, rows),
                    v[b:c],
                    zip(sites, sites, sites),
                    v[j0:j1],
                    v[jv0:jv1],
                    v[m0:m1],
                ),
            )
        return values

    def observation(self, physics: Any) -> dict[str, np.ndarray]:
        """Proprioception and task groups as views of one array (one conversion a step)."""
        task = self._evaluate()[2]  # reads the physics
        values = self.body.proprio_one(self._read, self._cuts[3])
        values += task
        values = np.fromiter(
            values, np.float64, len(values)
        )  # np.array's bits, less per-element work
        return {name: values[group] for name, group in self._groups}

    def reward(self, physics: Any) -> float:
        dense = self._evaluate()[1]
        c = self._constants  # counter_update, for one state
        self._counter = float(self.state[self._counter_index]) + 1.0 if dense > c.threshold else 0.0
        self._success = self._counter >= c.steps
        return dense + c.sparse * self._success

    def terminated(self, physics: Any) -> bool:
        if not self.body.can_fall:
            return False
        self._evaluate()  # reads the torso's pose
        return bool(self.body.fallen(self._read[2], self._read[self._cuts[-1] - 1]))  # z, xmat[8]

    def after_step(self, physics: Any, rng: np.random.RandomState) -> None:
        if self._success:
            self._sample_target(
                physics, rng, reached=int(self.state[self.task.layout.slices["reached"]][0]) + 1
            )
        else:
            self.state[self._counter_index] = self._counter


class GttpTask(Task):
    """`ant-gttp` / `op3-gttp`."""

    def __init__(
        self,
        name: str,
        embodiment: str,
        episode_steps: int | None = None,
        poses: str | None = None,
        model_path: str | None = None,
        curriculum_offset: int = DEFAULT_CURRICULUM_OFFSET,
    ):
        if embodiment not in CONSTANTS:
            raise MbrlError(f"unknown GTTP embodiment {embodiment!r}; choose ant or op3")
        self.constants = CONSTANTS[embodiment]
        if episode_steps is None:
            episode_steps = self.constants.episode_steps
        phases = self.constants.phases
        if (
            isinstance(curriculum_offset, bool)
            or not isinstance(curriculum_offset, int)
            or not 0 <= curriculum_offset <= phases
        ):
            raise MbrlError(
                f"task option curriculum_offset must be an integer in 0..{phases} "
                f"(k = min((m + offset) / {phases}, 1)), got {curriculum_offset!r}"
            )
        if (
            isinstance(episode_steps, bool)
            or not isinstance(episode_steps, int)
            or episode_steps < 1
        ):
            raise MbrlError(
                f"task option episode_steps must be a positive integer, got {episode_steps!r}"
            )
        self.curriculum_offset = int(curriculum_offset)
        self.body = get_embodiment(embodiment, model_path)
        pose_path = (
            task_files.resolve(poses) if poses is not None else default_pose_path(embodiment)
        )
        self.library: PoseLibrary = load_pose_library(pose_path, embodiment, self.body)
        self.layout = TaskStateLayout(self.body)
        self._terms_memo: list[dict[str, Any]] = []
        nj, nb = self.body.num_joints, len(self.body.bodies)
        task_groups = (
            ObsGroup("target_joints", (nj,), False),
            ObsGroup("target_root_pos", (3,), False),
            ObsGroup("target_root_quat", (4,), False),
            ObsGroup("target_bodies_pos", (nb * 3,), False),
            ObsGroup("target_bodies_quat", (nb * 4,), False),
        )
        # the pose file by a checkout-independent name and its content hash (`task_files`)
        config: dict[str, Any] = {
            "episode_steps": int(episode_steps),
            **task_files.record("poses", poses if poses is not None else pose_path),
            "curriculum_offset": self.curriculum_offset,
        }
        if model_path is not None:
            config["model_path"] = str(model_path)
        nu = self.body.model.nu
        self.spec = TaskSpec(
            name=name,
            embodiment=embodiment,
            observation_groups=self.body.proprio_groups + task_groups,
            action_shape=(nu,),
            action_minimum=tuple(self.body.action_min.tolist()),
            action_maximum=tuple(self.body.action_max.tolist()),
            control_dt=self.body.control_dt,
            physics_dt=self.body.physics_dt,
            episode_steps=int(episode_steps),
            task_state_size=self.layout.size,
            physics_state_size=self.body.kin.layout.size,
            config=config,
        )

    @property
    def model(self) -> mujoco.MjModel:
        return self.body.model

    def make_env(self, seed: int) -> Environment:
        physics = make_physics(self.body.model)
        action_spec = dm_env.specs.BoundedArray(
            self.spec.action_shape,
            np.float64,
            self.spec.action_minimum,
            self.spec.action_maximum,
            name="action",
        )
        env = PhysicsEnv(
            physics, _GttpHooks(self), self.physics_steps_per_control, seed, action_spec
        )
        return Environment(self, env)  # the hooks return the groups as the spec shapes them

    # -- environment hooks ---------------------------------------------------------------
    def current_task_state(self, env: Environment) -> np.ndarray:
        return env.raw.hooks.state.copy()

    def episode_info(self, env: Environment) -> dict[str, Any]:
        state = env.raw.hooks.state
        return {"targets_reached": int(state[self.layout.slices["reached"]][0])}

    # -- batched functions ---------------------------------------------------------------
    @property
    def fields(self) -> MujocoFields:
        return self.body.fields

    def controls(self, actions: np.ndarray) -> np.ndarray:
        return self.body.action_to_ctrl(actions)

    def observe_fields(
        self, fields: FieldsBatch, agent: PoseFeatures, target: PoseFeatures, rel: np.ndarray
    ) -> Observation:
        """The observation [B, ...] of fields whose features are `agent` (the env's formula too)."""
        obs = self.body.proprio_fields(fields)
        obs.update(task_observation(agent, target, fields.xmat[:, self.body.torso], rel))
        return obs

    def _pose_terms(self, physics_states: np.ndarray, task_states: np.ndarray) -> dict[str, Any]:
        """Fields, agent and target features, relative quaternions (and, once asked for,
        r_dense) of a batch. A planner step asks next_task_state, reward and observe about
        the same states and targets, so the last two batches are remembered (keyed by the
        fields object, which `MujocoFields` remembers by the states, and the targets' bytes)."""
        fields = self.body.fields.compute(physics_states)
        task_states = np.atleast_2d(task_states)
        targets = task_states[
            :, : self.layout.slices["root_qpos"].start
        ].tobytes()  # not the counters
        for terms in self._terms_memo:
            if terms["fields"] is fields and terms["targets"] == targets:
                return terms
        # a copy: the features are views, and the caller's array may change after the call
        agent, target = (
            features_from_fields(self.body, fields),
            self.layout.target(task_states.copy()),
        )
        terms = {
            "fields": fields,
            "targets": targets,
            "agent": agent,
            "target": target,
            "rel": relative_quats(agent, target),
        }
        self._terms_memo = [terms] + self._terms_memo[:1]
        return terms

    def observe(self, physics_states: np.ndarray, task_states: np.ndarray) -> Observation:
        t = self._pose_terms(physics_states, task_states)
        return self.observe_fields(t["fields"], t["agent"], t["target"], t["rel"])

    def dense_reward(self, physics_states: np.ndarray, task_states: np.ndarray) -> np.ndarray:
        t = self._pose_terms(physics_states, task_states)
        if "dense" not in t:
            t["dense"] = dense_reward(
                self.body.name, self.constants.mass_multiplier, t["agent"], t["target"], t["rel"]
            )
            t["dense"].setflags(write=False)
        return t["dense"]

    def reward(
        self, physics_states: np.ndarray, task_states: np.ndarray, actions: np.ndarray
    ) -> np.ndarray:
        task_states = np.atleast_2d(task_states)
        dense = self.dense_reward(physics_states, task_states)
        _, success = counter_update(
            self.body.name, dense, task_states[:, self.layout.slices["counter"]][:, 0]
        )
        return dense + self.constants.sparse * success

    def planner_reward(
        self, physics_states: np.ndarray, task_states: np.ndarray, actions: np.ndarray
    ) -> np.ndarray:
        return planner_reward_from_obs(self.body.name, self.observe(physics_states, task_states))

    def next_task_state(self, physics_states: np.ndarray, task_states: np.ndarray) -> np.ndarray:
        task_states = np.atleast_2d(task_states)
        sl = self.layout.slices
        dense = self.dense_reward(physics_states, task_states)
        above, success = counter_update(self.body.name, dense, task_states[:, sl["counter"]][:, 0])
        out = task_states.copy()
        out[:, sl["counter"]] = np.where(success, 0.0, above)[:, None]
        out[:, sl["reached"]] += success[:, None]
        return out

    def terminated(self, physics_states: np.ndarray, task_states: np.ndarray) -> np.ndarray:
        fields = self.body.fields.compute(physics_states)
        torso = self.body.torso
        return self.body.fallen(fields.xpos[:, torso, 2], fields.xmat[:, torso, 8])


def make_gttp_task(name: str, embodiment: str, **config: Any) -> GttpTask:
    """Registry factory of `ant-gttp` and `op3-gttp`."""
    return GttpTask(name=name, embodiment=embodiment, **config)
