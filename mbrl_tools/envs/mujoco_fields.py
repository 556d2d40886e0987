"""MuJoCo's own derived fields (body poses, sites, subtree COM, sensors) for batches of states.

Planners score hundreds of simulated particles per control step, and their observations
and rewards need the body poses and sensor readings of each state. MuJoCo computes those
in C: `MujocoFields.compute` loads a batch of full physics states into a
`mujoco.batch.Batch` and runs the position and velocity stages of `mj_forward` on its
thread pool, then hands back MjData's fields with a leading batch axis (`FieldsBatch`).

Why it is exact: these stages (`mj_kinematics`, `mj_comPos`, `mj_comVel`, the position and
velocity sensors) are the same code an environment's step runs at its new state
(`mj_step1`), so the fields are bit-equal to what the environment's MjData holds after the
step; tests hold it. Why it is cheap: the batch runs a copy of the model with contacts,
constraints, actuation, passive forces and gravity disabled, which the kinematic fields do
not depend on, so the stages skip collision detection and the constraint set up: about
4 µs a state here against about 100 µs for an Ant control step of physics (4 substeps).

A task's observation, reward and termination functions read the fields of the same
states, so the last few results are remembered (keyed by the states' bytes), as
`BatchedKinematics` does: a planner model computes the fields of the states it has
stepped on its own threads (`compute(states, threads=...)`), and the task's functions
then find them.
"""

from __future__ import annotations

import copy
from typing import Any, Iterable

import mujoco
import numpy as np
from mujoco import batch as mj_batch

from mbrl_tools.envs.physics_state import FULL_PHYSICS, StateLayout

INTEGRATION = mujoco.mjtState.mjSTATE_INTEGRATION
# What observations and rewards read; each is (B, *MjData shape).
DEFAULT_FIELDS = ("xpos", "xquat", "xmat", "site_xpos", "subtree_com", "sensordata")
# Flags of the kinematics-only model: what the position/velocity fields do not depend on.
_DISABLED = (
    mujoco.mjtDisableBit.mjDSBL_CONTACT,
    mujoco.mjtDisableBit.mjDSBL_CONSTRAINT,
    mujoco.mjtDisableBit.mjDSBL_EQUALITY,
    mujoco.mjtDisableBit.mjDSBL_LIMIT,
    mujoco.mjtDisableBit.mjDSBL_FRICTIONLOSS,
    mujoco.mjtDisableBit.mjDSBL_SPRING,
    mujoco.mjtDisableBit.mjDSBL_DAMPER,
    mujoco.mjtDisableBit.mjDSBL_GRAVITY,
    mujoco.mjtDisableBit.mjDSBL_ACTUATION,
    mujoco.mjtDisableBit.mjDSBL_AUTORESET,
)  # a non-finite state gives non-finite fields


class FieldsBatch:
    """MjData fields of B states, each array with a leading batch axis.

    `qpos` and `qvel` are the states' own; the others are what MuJoCo computed for them
    (`xmat` is (B, nbody, 9) as in MjData). `of_data` wraps one live MjData as a batch of
    one, so an environment's step and a planner's batch share one formula.
    """

    def __init__(self, arrays: dict[str, np.ndarray]):
        self._arrays = arrays

    def __getattr__(self, name: str) -> np.ndarray:
        try:
            return self.__dict__["_arrays"][name]
        except KeyError:
            raise AttributeError(f"FieldsBatch has no field {name!r}") from None

    def __len__(self) -> int:
        return len(self._arrays["qpos"])

    @staticmethod
    def take(array: np.ndarray, index: np.ndarray) -> np.ndarray:
        """array[:, index] in C order (numpy's fancy indexing puts the index axis first in
        memory, and reductions and einsum then sum in another order than for one state)."""
        return np.take(array, index, axis=1)

    @classmethod
    def of_data(cls, data: mujoco.MjData, names: Iterable[str] = DEFAULT_FIELDS) -> "FieldsBatch":
        """A batch of one over a live MjData's arrays (views: read them before the next step)."""
        return cls({name: getattr(data, name)[None] for name in ("qpos", "qvel", *names)})


class MujocoFields:
    """MuJoCo's derived fields of one model for batches of full physics states."""

    def __init__(
        self,
        model: mujoco.MjModel,
        names: Iterable[str] = DEFAULT_FIELDS,
        sensors: Iterable[int] | None = None,
    ):
        """`names`: the MjData fields to hand back; `sensors`: the ids of the sensors whose
        data is read (None: all), the others are left uncomputed (zeros)."""
        self.model = copy.copy(model)
        for flag in _DISABLED:
            self.model.opt.disableflags |= int(flag)
        if sensors is not None:  # moved to the acceleration stage, which the forward never runs
            unread = np.setdiff1d(np.arange(model.nsensor), np.asarray(list(sensors), dtype=int))
            self.model.sensor_needstage[unread] = int(mujoco.mjtStage.mjSTAGE_ACC)
        self.names = tuple(names)
        self.layout = StateLayout.of(model)
        integration = StateLayout.of(model, int(INTEGRATION))
        full = StateLayout.of(model, int(FULL_PHYSICS))
        self._full_index = np.concatenate(
            [
                np.arange(integration.slices[name].start, integration.slices[name].stop)
                for name in full.slices
            ]
        )
        data = mujoco.MjData(model)  # defaults for the rest of the row (eq_active, mocap poses)
        self._default_row = np.empty(integration.size)
        mujoco.mj_getState(model, data, self._default_row, INTEGRATION)
        self._batches: dict[tuple[int, int], tuple[mj_batch.Batch, dict[str, np.ndarray]]] = {}
        self._qpos = np.arange(self.layout.slices["qpos"].start, self.layout.slices["qpos"].stop)
        self._qvel = np.arange(self.layout.slices["qvel"].start, self.layout.slices["qvel"].stop)
        self._memo: list[tuple[tuple, FieldsBatch]] = []

    def _batch(self, n: int, threads: int) -> tuple[mj_batch.Batch, dict[str, np.ndarray]]:
        key = (n, min(threads, n))
        if key not in self._batches:
            batch = mj_batch.Batch(self.model, n, nthread=key[1])
            batch.state[:] = self._default_row
            self._batches[key] = (batch, {name: batch.bind(name) for name in self.names})
        return self._batches[key]

    def compute(self, states: np.ndarray, threads: int = 1) -> FieldsBatch:
        """The fields of full physics states [B, physics_state_size] (arrays read-only)."""
        states = np.atleast_2d(np.asarray(states, dtype=np.float64))
        key = (states.shape, states.tobytes())
        for memo_key, result in self._memo:
            if memo_key == key:
                return result
        result = self._compute(states, threads)
        self._memo = [(key, result)] + self._memo[:2]
        return result

    def _compute(self, states: np.ndarray, threads: int) -> FieldsBatch:
        batch, bound = self._batch(states.shape[0], threads)
        batch.state[:, self._full_index] = states
        arrays: dict[str, Any] = {}
        try:
            batch.forward(stage=mujoco.mjtStage.mjSTAGE_VEL)
        except mj_batch.SimulationError as error:  # such a state's fields are NaN
            failed = np.asarray(error.ids, dtype=int)
        else:
            failed = np.zeros(0, dtype=int)
        for name, array in bound.items():
            arrays[name] = array.copy()
            if len(failed):
                arrays[name][failed] = np.nan
        arrays["qpos"] = FieldsBatch.take(states, self._qpos)
        arrays["qvel"] = FieldsBatch.take(states, self._qvel)
        for array in arrays.values():
            array.setflags(write=False)
        return FieldsBatch(arrays)
