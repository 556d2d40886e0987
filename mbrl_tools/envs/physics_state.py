"""Layout of MuJoCo's full physics state vector (mjSTATE_FULLPHYSICS).

Logs store `mj_getState(..., mjSTATE_FULLPHYSICS)`; planners and the batched observation
functions need to slice qpos, qvel, mocap poses out of a batch of such vectors.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

FULL_PHYSICS = mujoco.mjtState.mjSTATE_FULLPHYSICS


@dataclass(frozen=True)
class StateLayout:
    """Slices of each state component inside a FULLPHYSICS state vector."""

    size: int
    slices: dict[str, slice]

    @classmethod
    def of(cls, model: mujoco.MjModel, spec: int = int(FULL_PHYSICS)) -> "StateLayout":
        slices: dict[str, slice] = {}
        offset = 0
        # Components appear in the vector in the order of their bits.
        for name, member in sorted(mujoco.mjtState.__members__.items(), key=lambda kv: int(kv[1])):
            bit = int(member)
            if bit & (bit - 1) or not (bit & spec) or name == "mjNSTATE":
                continue  # composite specs, absent components
            n = mujoco.mj_stateSize(model, bit)
            slices[name.removeprefix("mjSTATE_").lower()] = slice(offset, offset + n)
            offset += n
        assert offset == mujoco.mj_stateSize(model, spec)
        return cls(size=offset, slices=slices)

    def get(self, states: np.ndarray, component: str) -> np.ndarray:
        """The component (e.g. 'qpos', 'qvel', 'mocap_pos') of a batch [..., size]."""
        return states[..., self.slices[component]]


def get_state(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """The full physics state of `data` as a float64 vector."""
    out = np.empty(mujoco.mj_stateSize(model, FULL_PHYSICS))
    mujoco.mj_getState(model, data, out, FULL_PHYSICS)
    return out


def set_state(model: mujoco.MjModel, data: mujoco.MjData, state: np.ndarray) -> None:
    """Load a full physics state into `data` and recompute derived quantities."""
    mujoco.mj_setState(model, data, np.asarray(state, dtype=np.float64), FULL_PHYSICS)
    mujoco.mj_forward(model, data)
