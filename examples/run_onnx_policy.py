"""Run an exported ONNX policy on the dm_control Ant, with onnxruntime, numpy and dm-control only.

    mbrl export --policy checkpoints/ant-walk/proposal-forward.pt --format onnx --out policy.onnx
    python examples/run_onnx_policy.py policy.onnx --steps 250

Reads the observation layout from `policy.onnx.json` (written by `mbrl export`), builds the
Ant in a corridor as `ant-walk-forward` does (dm_control's locomotion Ant, 0.005 s physics,
0.02 s control), feeds the layout's groups in their order to the graph and acts with the
policy mean clipped to the action bounds. Prints the return: r = v . e_target, the torso
velocity along the walking direction, as in mbrl-tools. No mbrl-tools import anywhere.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import onnxruntime
from dm_control import composer
from dm_control.composer.observation import observable
from dm_control.locomotion.arenas import corridors
from dm_control.locomotion.walkers import ant


class AntWalk(composer.Task):
    """The Ant in the middle of a 400 m corridor, rewarded for velocity along `direction`."""

    def __init__(self, direction: float, groups: list[str]):
        self._arena = corridors.EmptyCorridor(
            corridor_width=4.0, corridor_length=400.0, visible_side_planes=False
        )
        self._walker = ant.Ant()
        self._walker.create_root_joints(self._arena.attach(self._walker))
        self._direction = np.array([direction, 0.0, 0.0])
        for name in groups:
            if hasattr(self._walker.observables, name):
                getattr(self._walker.observables, name).enabled = True
        self._target = observable.Generic(self._egocentric_target)
        self._target.enabled = True
        self.set_timesteps(physics_timestep=0.005, control_timestep=0.02)

    @property
    def root_entity(self):
        return self._arena

    @property
    def task_observables(self):
        return {"target_direction": self._target}

    def _egocentric_target(self, physics) -> np.ndarray:
        return physics.bind(self._walker.root_body).xmat.reshape(3, 3).T @ self._direction

    def initialize_episode_mjcf(self, random_state):
        self._arena.regenerate(random_state)  # lays out the corridor's floor

    def initialize_episode(self, physics, random_state):
        self._walker.reinitialize_pose(physics, random_state)
        self._walker.shift_pose(physics, position=(200.0, 0.0, 0.0))

    def get_reward(self, physics) -> float:
        velocity = physics.bind(self._walker.mjcf_model.sensor.velocimeter[0]).sensordata
        return float(np.dot(velocity, self._egocentric_target(physics)))


def flat_observation(layout: dict, observation: dict) -> np.ndarray:
    parts = []
    for group in layout["groups"]:
        key = group["name"] if group["name"] == "target_direction" else f"walker/{group['name']}"
        parts.append(np.asarray(observation[key], dtype=np.float32).reshape(-1))
    return np.concatenate(parts)[None]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "policy", help="ONNX file from `mbrl export --format onnx` (its .json beside it)"
    )
    parser.add_argument("--steps", type=int, default=250, help="control steps (0.02 s each)")
    parser.add_argument("--direction", type=float, default=1.0, help="+1 forward, -1 backward")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    with open(args.policy + ".json") as f:
        layout = json.load(f)["layout"]
    if layout["embodiment"] != "ant":
        raise SystemExit(
            f"error: this example drives the Ant; {args.policy} is a {layout['embodiment']} policy"
        )
    session = onnxruntime.InferenceSession(args.policy, providers=["CPUExecutionProvider"])
    low, high = np.array(layout["action_minimum"]), np.array(layout["action_maximum"])
    env = composer.Environment(
        AntWalk(args.direction, [g["name"] for g in layout["groups"]]),
        random_state=args.seed,
        strip_singleton_obs_buffer_dim=True,
    )
    timestep = env.reset()
    total = 0.0
    for _ in range(args.steps):
        (mean,) = session.run(
            ["mean"], {"observation": flat_observation(layout, timestep.observation)}
        )
        timestep = env.step(np.clip(mean[0], low, high))
        total += timestep.reward or 0.0
    print(f"return over {args.steps} steps ({args.steps * 0.02:.1f} s): {total:.2f}")


if __name__ == "__main__":
    main()
