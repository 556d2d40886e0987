"""The ground-truth model: the task's own MuJoCo physics behind the `Model` interface.

Particles are rows of MuJoCo's integration state (mjSTATE_INTEGRATION: the full physics
state plus controls and `qacc_warmstart`), stepped on a thread pool by
`mujoco.batch.Batch` for `task.physics_steps_per_control` substeps with the control
held constant (`step`; `rollout` runs H open-loop steps in one call, for CEM), the
actions mapped to controls as the environment maps them (`task.controls`).
Observations, rewards, task-state transitions and termination come from the task's
batched functions, so the planner sees exactly what the environment would give. Where
the task reads MuJoCo's fields (`task.fields`: body poses, sensors), the model computes
those of each step's new states on its own threads first (`envs/mujoco_fields.py`: the
position/velocity stages of a contact-free copy of the model, a few per cent of the
physics), and the task's functions find them there.

Why the warm start is carried: MuJoCo's constraint solver starts from the previous
step's accelerations (`qacc_warmstart`); a rollout that starts from zeros drifts from
`env.step` by ~1e-9 after a few steps and ~1e-7 after twenty. `mujoco.rollout.rollout`
accepts an initial warm start but returns only FULLPHYSICS states, so it cannot hand
the warm start on to the next control step; `Batch` keeps it in each row, which makes a
planner rollout bit-identical to stepping the environment (dm_control's legacy step,
mj_step2 then mj_step1, computes the same thing as mj_step: tests hold this).
"""

from __future__ import annotations

import copy
import os
import time
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
import torch
from mujoco import batch as mj_batch

from mbrl_tools.envs.base import Environment, Task
from mbrl_tools.envs.physics_state import FULL_PHYSICS, StateLayout
from mbrl_tools.models.interface import TensorObservation, Transition

INTEGRATION = mujoco.mjtState.mjSTATE_INTEGRATION
# Warnings after which MuJoCo resets a simulation: its particle is no longer valid.
_FATAL_WARNINGS = [
    int(w)
    for w in (
        mujoco.mjtWarning.mjWARN_BADQACC,
        mujoco.mjtWarning.mjWARN_BADQPOS,
        mujoco.mjtWarning.mjWARN_BADQVEL,
        mujoco.mjtWarning.mjWARN_BADCTRL,
    )
]

_NUMPY_DTYPES = {torch.float32: np.float32, torch.float64: np.float64}


@dataclass
class SimulatorState:
    """S particles: MuJoCo integration-state rows and the task's state."""

    rows: np.ndarray  # [S, nstate] mjSTATE_INTEGRATION, float64
    task_states: np.ndarray  # [S, task_state_size]
    terminated: np.ndarray  # [S] bool
    failed: np.ndarray  # [S] bool: MuJoCo raised or reset the simulation
    observation: TensorObservation | None = None  # cached observe()

    def __len__(self) -> int:
        return self.rows.shape[0]


def _default_threads() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


class SimulatorModel:
    """Ground truth for planning: MuJoCo stepped in batches, task functions on top.

    `reward="planner"` scores particles with `task.planner_reward` instead of the task
    reward. `dtype` is the dtype of returned observations/rewards (float64 for tests
    that compare against the environment).
    """

    def __init__(
        self,
        task: Task,
        *,
        reward: str = "task",
        threads: int | None = None,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str = "cpu",
        mj_model: mujoco.MjModel | None = None,
    ):
        if reward not in ("task", "planner"):
            raise ValueError(f"reward must be 'task' or 'planner', got {reward!r}")
        self.task = task
        self.spec = task.spec
        self.device = torch.device(device)
        self.dtype = dtype
        self.threads = threads or _default_threads()
        self._reward = task.reward if reward == "task" else task.planner_reward
        self._nsub = task.physics_steps_per_control
        self._batches: dict[int, tuple[mj_batch.Batch, np.ndarray]] = {}
        # Cumulative milliseconds stepping MuJoCo, computing the task's MuJoCo fields of the
        # new states, and in the task's batched functions (benchmarks).
        self.timings = {"physics_ms": 0.0, "fields_ms": 0.0, "task_ms": 0.0}
        self._set_model(mj_model if mj_model is not None else getattr(task, "model"))

    def _set_model(self, mj_model: mujoco.MjModel) -> None:
        self._mj_model = mj_model
        # The batch steps a copy without sensors: nothing here reads the stepped batch's
        # sensordata (observations come from the task's functions), and sensors do not act
        # back on the dynamics (no sensor history in these models: the state layout says so),
        # so the states are the same bits (tests hold it) for less work per substep.
        self._physics_model = copy.copy(mj_model)
        if mujoco.mj_stateSize(mj_model, int(mujoco.mjtState.mjSTATE_HISTORY)) == 0:
            self._physics_model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
        self._batches.clear()
        layout = StateLayout.of(mj_model, int(INTEGRATION))
        full = StateLayout.of(mj_model, int(FULL_PHYSICS))
        self._full_index = np.concatenate(
            [np.arange(layout.slices[name].start, layout.slices[name].stop) for name in full.slices]
        )
        self._nstate = layout.size

    def _batch(self, n: int) -> tuple[mj_batch.Batch, np.ndarray]:
        """A batch of n simulations and its controls (a view of the state rows)."""
        if n not in self._batches:
            batch = mj_batch.Batch(self._physics_model, n, nthread=min(self.threads, n))
            self._batches[n] = (batch, batch.bind("ctrl"))
        return self._batches[n]

    # -- Model interface ----------------------------------------------------------------
    def start(
        self, env: Environment | None, observation: Any, num_particles: int
    ) -> SimulatorState:
        """S copies of the environment's current integration state (observation unused)."""
        if env is None:
            raise ValueError("the simulator model plans from an environment's state; got env=None")
        if env.model is not self._mj_model:
            self._set_model(env.model)
        row = np.empty(self._nstate)
        mujoco.mj_getState(env.model, env.data, row, INTEGRATION)
        return self.start_from_states(row, env.task_state(), num_particles, integration=True)

    def start_from_states(
        self,
        physics_state: np.ndarray,
        task_state: np.ndarray,
        num_particles: int,
        warmstart: np.ndarray | None = None,
        integration: bool = False,
    ) -> SimulatorState:
        """S particles from a logged FULLPHYSICS state (optionally with its warm start),
        or from an mjSTATE_INTEGRATION row when `integration` is true."""
        physics_state = np.asarray(physics_state, dtype=np.float64)
        if integration:
            row = physics_state
        else:
            row = np.zeros(self._nstate)
            row[self._full_index] = physics_state
            if warmstart is not None:
                layout = StateLayout.of(self._mj_model, int(INTEGRATION))
                row[layout.slices["warmstart"]] = warmstart
        s = int(num_particles)
        one = SimulatorState(
            rows=row[None],
            task_states=np.asarray(task_state, dtype=np.float64).reshape(1, -1),
            terminated=np.zeros(1, dtype=bool),
            failed=np.zeros(1, dtype=bool),
        )
        # S copies of one state: its observation once (the task's functions, not S times)
        observation = {
            k: v.expand(s, *v.shape[1:]).contiguous() for k, v in self.observe(one).items()
        }
        return SimulatorState(
            np.repeat(one.rows, s, axis=0),
            np.repeat(one.task_states, s, axis=0),
            np.zeros(s, dtype=bool),
            np.zeros(s, dtype=bool),
            observation,
        )

    def observe(self, state: SimulatorState) -> TensorObservation:
        if state.observation is None:
            state.observation = self._to_torch(
                self.task.observe(self.physics_states(state), state.task_states)
            )
        return state.observation

    def step(self, state: SimulatorState, actions: torch.Tensor) -> Transition:
        return self._advance(state, actions.reshape(len(state), 1, -1), squeeze=True)

    def rollout(self, state: SimulatorState, actions: torch.Tensor) -> Transition:
        """Open-loop H steps with actions [S, H, action_size] in one batched call.

        Equal to H calls of `step` (tests hold it); rewards and terminated are [S, H], the
        observation is the last step's. CEM uses it when a model has it: the task's
        functions then run once on S·H states instead of H times on S.
        """
        return self._advance(state, actions, squeeze=False)

    def _advance(self, state: SimulatorState, actions: torch.Tensor, squeeze: bool) -> Transition:
        num, horizon = actions.shape[0], actions.shape[1]
        act = actions.detach().to("cpu", torch.float64).numpy()  # [S, H, nu]
        failed = state.failed | ~np.isfinite(act).all(axis=(1, 2))
        act = np.where(failed[:, None, None], 0.0, act)
        controls = np.asarray(self.task.controls(act), np.float64)  # as the environment maps them
        b, ctrl = self._batch(num)
        b.state[:] = state.rows
        warnings_before = b.warning[:, _FATAL_WARNINGS, 1].copy()
        fields = self.task.fields
        task_states, ended = state.task_states, state.terminated
        rewards, terminated = [], []
        for t in range(horizon):
            tic = time.perf_counter()
            ctrl[:] = controls[:, t]  # held constant over the substeps
            try:
                b.step(nstep=self._nsub)
            except mj_batch.SimulationError as error:  # those rows kept their old state
                failed[np.asarray(error.ids, dtype=int)] = True
            rows = b.state.copy()
            physics = np.take(rows, self._full_index, axis=1)
            toc = time.perf_counter()
            if (
                fields is not None
            ):  # MuJoCo's fields of the new states, on our threads, for the task
                fields.compute(physics, threads=self.threads)
            tac = time.perf_counter()
            after = np.asarray(self.task.next_task_state(physics, task_states), np.float64)
            reward = np.asarray(self._reward(physics, task_states, act[:, t]), np.float64)
            rewards.append(np.where(ended, 0.0, reward))  # no reward after the episode has ended
            ended = ended | np.asarray(self.task.terminated(physics, after), bool)
            terminated.append(ended)
            task_states = after
            self.timings["physics_ms"] += (toc - tic) * 1e3
            self.timings["fields_ms"] += (tac - toc) * 1e3
            self.timings["task_ms"] += (time.perf_counter() - tac) * 1e3
        tic = time.perf_counter()
        failed |= (b.warning[:, _FATAL_WARNINGS, 1] > warnings_before).any(axis=1)
        observation = self._to_torch(self.task.observe(physics, task_states))
        self.timings["task_ms"] += (time.perf_counter() - tic) * 1e3
        reward = np.where(failed[:, None], np.nan, np.stack(rewards, axis=1))
        new = SimulatorState(rows, task_states.copy(), ended.copy(), failed, observation)
        reward_t = torch.as_tensor(reward, dtype=self.dtype, device=self.device)
        terminated_t = torch.as_tensor(np.stack(terminated, axis=1), device=self.device)
        if squeeze:
            reward_t, terminated_t = reward_t[:, 0], terminated_t[:, 0]
        return Transition(new, observation, reward_t, terminated_t)

    def reorder(self, state: SimulatorState, indices: torch.Tensor) -> SimulatorState:
        idx = indices.detach().cpu().numpy()
        obs = None
        if state.observation is not None:  # index_select, not v[indices]: see planners/base.py
            obs = {k: v.index_select(0, indices) for k, v in state.observation.items()}
        return SimulatorState(
            state.rows[idx], state.task_states[idx], state.terminated[idx], state.failed[idx], obs
        )

    # -- helpers ------------------------------------------------------------------------
    def physics_states(self, state: SimulatorState) -> np.ndarray:
        """The particles' FULLPHYSICS states [S, physics_state_size] (float64)."""
        return state.rows[:, self._full_index]

    def _to_torch(self, observation: dict[str, np.ndarray]) -> TensorObservation:
        # np.array copies: the task's arrays may be read-only views of memoised fields.
        dtype = _NUMPY_DTYPES.get(self.dtype, np.float64)
        return {
            k: torch.from_numpy(np.array(v, dtype=dtype)).to(self.device, self.dtype)
            for k, v in observation.items()
        }
