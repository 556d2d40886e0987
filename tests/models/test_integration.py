"""Closed-form task-observation integrators: analytic cases and real logged transitions."""

import math

import numpy as np
import pytest
import torch

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.models.integration import (
    WalkingIntegrator,
    rotate_by_rate_inverse,
    task_integrators,
)

DT = 0.02


def test_zero_rate_leaves_vector_unchanged():
    v = torch.nn.functional.normalize(torch.randn(50, 3), dim=-1)
    out = rotate_by_rate_inverse(v, torch.zeros(50, 3), DT)
    assert torch.equal(out, v)


def test_constant_yaw_rate_rotates_target_backwards():
    # The torso yaws left at w rad/s: a fixed world direction drifts right in its frame.
    w = 1.5
    v = torch.tensor([[1.0, 0.0, 0.0]])
    out = rotate_by_rate_inverse(v, torch.tensor([[0.0, 0.0, w]]), DT)
    expected = torch.tensor([[math.cos(w * DT), -math.sin(w * DT), 0.0]])
    assert torch.allclose(out, expected, atol=1e-7)


def test_steps_compose_to_one_rotation_and_keep_norm():
    rate = torch.tensor([[0.3, -1.2, 2.0]], dtype=torch.float64)
    v = torch.tensor([[0.2, 0.9, -0.4]], dtype=torch.float64)
    out = v
    for _ in range(50):
        out = rotate_by_rate_inverse(out, rate, DT)
    assert torch.allclose(out, rotate_by_rate_inverse(v, rate, 50 * DT), atol=1e-12)
    assert torch.allclose(out.norm(), v.norm())


def test_tiny_rates_are_finite_and_differentiable():
    rate = torch.full((4, 3), 1e-7, requires_grad=True)
    out = rotate_by_rate_inverse(torch.ones(4, 3), rate, DT)
    out.sum().backward()
    assert torch.isfinite(rate.grad).all()


def test_midpoint_uses_both_gyro_readings():
    v = torch.tensor([[1.0, 0.0, 0.0]])
    cur = {"sensors_gyro": torch.tensor([[0.0, 0.0, 2.0]]), "target_direction": v}
    nxt = {"sensors_gyro": torch.tensor([[0.0, 0.0, 0.0]])}
    mid = WalkingIntegrator("sensors_gyro", scheme="midpoint")(cur, nxt, DT)["target_direction"]
    nex = WalkingIntegrator("sensors_gyro", scheme="next")(cur, nxt, DT)["target_direction"]
    assert torch.allclose(mid, torch.tensor([[math.cos(DT), -math.sin(DT), 0.0]]), atol=1e-7)
    assert torch.equal(nex, v)


@pytest.fixture(scope="module")
def ant_transitions():
    from mbrl_tools.envs.registry import make_task

    task = make_task("ant-walk-forward", episode_steps=300)
    rng = np.random.default_rng(0)
    frames = []
    for seed in range(2):
        env = task.make_env(seed)
        frames.append(env.reset().observation)
        for _ in range(150):
            frames.append(env.step(np.clip(rng.normal(0, 1, 8), -1, 1)).observation)
        frames.append(None)  # episode boundary
    cur, nxt = [], []
    for a, b in zip(frames[:-1], frames[1:]):
        if a is not None and b is not None:
            cur.append(a)
            nxt.append(b)
    stack = lambda rows: {k: torch.tensor(np.stack([r[k] for r in rows])) for k in rows[0]}
    return task.spec, stack(cur), stack(nxt)


@pytest.mark.parametrize("group", ["target_direction", "world_zaxis"])
def test_walking_integrator_matches_logged_transitions(ant_transitions, group):
    """True next gyro in, logged next direction out: the error is Euler integration's only.

    Stated bound (random-action Ant, dt 0.02): midpoint mean |error| < 0.005 and
    max < 0.03 (unit vectors; measured about 0.002 / 0.016); below a quarter of the
    no-change error; and better than the paper's next-gyro scheme.
    """
    spec, cur, nxt = ant_transitions
    errors = {}
    for scheme in ("midpoint", "next"):
        pred = WalkingIntegrator("sensors_gyro", group=group, scheme=scheme)(
            cur, nxt, spec.control_dt
        )[group]
        errors[scheme] = (pred - nxt[group]).norm(dim=-1)
    no_change = (cur[group] - nxt[group]).norm(dim=-1)
    assert errors["midpoint"].mean() < 0.005
    assert errors["midpoint"].max() < 0.03
    assert errors["midpoint"].mean() < 0.25 * no_change.mean()
    assert errors["midpoint"].mean() < errors["next"].mean()
    assert errors["next"].mean() < 0.5 * no_change.mean()


def test_task_integrators_cover_walking_and_name_unknown_groups(ant_transitions):
    import dataclasses

    from mbrl_tools.core.spec import ObsGroup

    spec = ant_transitions[0]
    assert [i.groups for i in task_integrators(spec)] == [("target_direction",)]
    odd = dataclasses.replace(
        spec, observation_groups=spec.observation_groups + (ObsGroup("mystery", (2,), False),)
    )
    with pytest.raises(MbrlError, match="mystery"):
        task_integrators(odd)
