"""Learned-model support for GTTP (and the OP3): integrator on real logged transitions,
torch planner reward, kinematics model trained beside the dynamics, LearnedModel, model-eval."""

import json

import numpy as np
import pytest
import torch

from mbrl_tools.core.artifacts import load_checkpoint
from mbrl_tools.envs import geometry as geo
from mbrl_tools.envs.embodiments import get_embodiment
from mbrl_tools.envs.gttp import planner_reward_from_obs
from mbrl_tools.envs.registry import make_task
from mbrl_tools.models.gttp_integration import (
    GTTP_GROUPS,
    GttpIntegrator,
    integrate_gttp,
    torso_motion,
)
from mbrl_tools.models.kinematics_model import KinematicsModel, kinematics_loss, torso_frame_poses
from mbrl_tools.envs.gttp import planner_reward_torch as gttp_planner_reward
from mbrl_tools.models.learned import LearnedModel
from mbrl_tools.models.structure import EMBODIMENT_GROUPS

TINY = [
    "--hidden",
    "16",
    "--batch-size",
    "16",
    "--seq-len",
    "4",
    "--eval-every",
    "10",
    "--lr",
    "3e-3",
]


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    from mbrl_tools.stages.collect import collect

    root = tmp_path_factory.mktemp("gttp")
    paths = {"ant": root / "ant.h5", "op3": root / "op3.h5"}
    collect("ant-gttp", "gaussian:0.5", 3, paths["ant"], seed=0, task_config={"episode_steps": 40})
    collect("op3-gttp", "gaussian:0.5", 6, paths["op3"], seed=0, task_config={"episode_steps": 40})
    return paths


def transitions(path, body):
    """Stacked (obs_t, obs_t+1, poses_t, poses_t+1, physics_t, physics_t+1) of same-target steps."""
    from mbrl_tools.data.logs import LogFile

    cur, nxt, p0, p1, s0, s1 = [], [], [], [], [], []
    for e in LogFile(path).episodes():
        ts = e.task_states
        same = np.all(ts[:-1, :-2] == ts[1:, :-2], axis=1)  # target unchanged (counters excluded)
        pos, quat = torso_frame_poses(body, e.physics_states)
        cur.append({k: v[:-1][same] for k, v in e.observations.items()})
        nxt.append({k: v[1:][same] for k, v in e.observations.items()})
        p0.append((pos[:-1][same], quat[:-1][same]))
        p1.append((pos[1:][same], quat[1:][same]))
        s0.append(e.physics_states[:-1][same])
        s1.append(e.physics_states[1:][same])

    def cat(dicts):
        return {
            k: torch.as_tensor(np.concatenate([d[k] for d in dicts]), dtype=torch.float64)
            for k in dicts[0]
        }

    def cat_poses(ps):
        return tuple(torch.as_tensor(np.concatenate([p[i] for p in ps])) for i in range(2))

    return cat(cur), cat(nxt), cat_poses(p0), cat_poses(p1), np.concatenate(s0), np.concatenate(s1)


def group_error(name, a, b):
    """Max abs error per sample; quaternion groups up to sign (q and -q are one rotation)."""
    if "quat" in name:
        a, b = a.reshape(a.shape[0], -1, 4), b.reshape(b.shape[0], -1, 4)
        return torch.minimum((a - b).abs().amax(-1), (a + b).abs().amax(-1)).amax(-1)
    return (a - b).abs().amax(-1)


@pytest.mark.parametrize("embodiment", ["ant", "op3"])
def test_integrator_is_exact_given_true_motion_and_poses(logs, embodiment):
    body, roles = get_embodiment(embodiment), EMBODIMENT_GROUPS[embodiment]
    cur, nxt, p0, p1, s0, s1 = transitions(logs[embodiment], body)
    assert cur["joints_pos"].shape[0] > 20
    k0, k1 = body.kin.compute(s0, velocities=False), body.kin.compute(s1, velocities=False)
    q0, q1 = k0.xquat[:, body.torso], k1.xquat[:, body.torso]
    dq = torch.as_tensor(geo.quat_mul(geo.quat_conj(q0), q1))
    d = torch.as_tensor(
        geo.rotate_inverse(geo.quat_to_mat(q0), k1.xpos[:, body.torso] - k0.xpos[:, body.torso])
    )
    out = integrate_gttp(cur, nxt, roles, dq, d, p0, p1)
    for g in GTTP_GROUPS:  # float32 observations: exact to their rounding
        assert float(group_error(g, out[g], nxt[g]).max()) < 1e-6, g


@pytest.mark.parametrize("embodiment", ["ant", "op3"])
def test_euler_integrated_motion_is_close_given_true_next_proprio(logs, embodiment):
    """With the true next proprioception and poses, only the Euler/trapezoidal integration of
    gyro and velocimeter errs: far below the one-step change (the no-change predictor's error)."""
    body, roles = get_embodiment(embodiment), EMBODIMENT_GROUPS[embodiment]
    cur, nxt, p0, p1, *_ = transitions(logs[embodiment], body)
    dt = make_task(f"{embodiment}-gttp").spec.control_dt
    for scheme, bound in (("midpoint", 0.3), ("next", 0.5)):
        dq, d = torso_motion(cur, nxt, dt, roles, scheme)
        out = integrate_gttp(cur, nxt, roles, dq, d, p0, p1)
        for g in GTTP_GROUPS:
            err = float(group_error(g, out[g], nxt[g]).mean())
            change = float(group_error(g, cur[g], nxt[g]).mean())
            assert err < bound * change, (scheme, g, err, change)
    # the integrator object reads poses from its kinematics function: same result
    both = tuple(torch.stack([a, b]) for a, b in zip(p0, p1))
    direct = integrate_gttp(cur, nxt, roles, *torso_motion(cur, nxt, dt, roles), p0, p1)
    via = GttpIntegrator(roles, lambda q: both)(cur, nxt, dt)
    for g in GTTP_GROUPS:
        torch.testing.assert_close(via[g], direct[g])


def test_integrator_with_learned_kinematics(logs):
    """A briefly trained kinematics model already beats an untrained one inside the integrator."""
    body, roles = get_embodiment("ant"), EMBODIMENT_GROUPS["ant"]
    cur, nxt, p0, p1, *_ = transitions(logs["ant"], body)
    q = torch.cat([cur["joints_pos"], nxt["joints_pos"]]).float()
    pos, quat = (torch.cat([a, b]).float() for a, b in zip(p0, p1))
    torch.manual_seed(0)
    model = KinematicsModel(q.shape[1], len(body.bodies), (64,), q.mean(0), q.std(0))

    def integrator_error() -> dict:
        with torch.no_grad():
            f = GttpIntegrator(roles, lambda j: tuple(x.double() for x in model(j.float())))
            out = f(cur, nxt, make_task("ant-gttp").spec.control_dt)
        return {
            g: float(group_error(g, out[g], nxt[g]).mean())
            for g in ("target_bodies_pos", "target_bodies_quat")
        }

    before, loss0 = integrator_error(), float(kinematics_loss(model, q, pos, quat).detach())
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    for _ in range(300):
        opt.zero_grad()
        loss = kinematics_loss(model, q, pos, quat)
        loss.backward()
        opt.step()
    after = integrator_error()
    assert float(loss.detach()) < 0.2 * loss0
    for g in after:
        assert after[g] < 0.5 * before[g], (g, before[g], after[g])


@pytest.mark.parametrize("embodiment", ["ant", "op3"])
def test_torch_planner_reward_matches_task(logs, embodiment):
    from mbrl_tools.data.logs import LogFile

    task = make_task(f"{embodiment}-gttp")
    e = next(LogFile(logs[embodiment]).episodes())
    expected = task.planner_reward(e.physics_states, e.task_states, None)
    np.testing.assert_allclose(
        planner_reward_from_obs(embodiment, e.observations), expected, rtol=1e-5, atol=1e-6
    )
    got = gttp_planner_reward(embodiment)(
        {k: torch.as_tensor(v) for k, v in e.observations.items()}
    )
    np.testing.assert_allclose(got.numpy(), expected, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("embodiment", ["ant", "op3"])
def test_train_model_holds_kinematics_and_learned_model_steps(mbrl, logs, tmp_path, embodiment):
    task, out = f"{embodiment}-gttp", tmp_path / "m.pt"
    code, _, err = mbrl(
        "train-model",
        "--task",
        task,
        "--data",
        logs[embodiment],
        "--out",
        out,
        "--steps",
        "30",
        "--validation-fraction",
        "0.34",
        *TINY,
    )
    assert code == 0, err
    blob = load_checkpoint(out, "dynamics-model")
    assert any(k.startswith("kinematics.") for k in blob["state"]["model"])
    assert "kinematics_optimizer" in blob["state"]["resume"]
    history = blob["metadata"]["training"]["history"]
    for key in (
        "kinematics_train_loss",
        "kinematics_validation_loss",
        "kinematics_validation_position_rmse",
        "kinematics_validation_rotation_error_deg",
    ):
        assert all(np.isfinite(h[key]) for h in history), key
    assert history[-1]["kinematics_validation_loss"] < history[0]["kinematics_validation_loss"]

    spec = make_task(task).spec
    from mbrl_tools.data.logs import LogFile

    e = next(LogFile(logs[embodiment]).episodes())
    model = LearnedModel(out, spec)
    state = model.start(None, {k: v[0] for k, v in e.observations.items()}, 7)
    tr = model.step(state, torch.zeros(7, spec.action_size))
    obs = model.observe(tr.state)
    assert tr.reward.shape == (7,) and torch.isfinite(tr.reward).all()
    torch.testing.assert_close(tr.reward, gttp_planner_reward(embodiment)(obs))
    quat = obs["target_bodies_quat"].reshape(7, -1, 4)
    torch.testing.assert_close(quat.norm(dim=-1), torch.ones(quat.shape[:2]), atol=1e-4, rtol=0)
    assert (quat[..., 0] >= 0).all()


def test_resume_restores_kinematics_optimizer(mbrl, logs, tmp_path):
    a, b = tmp_path / "a.pt", tmp_path / "b.pt"
    base = ["train-model", "--task", "ant-gttp", "--data", logs["ant"], *TINY]
    assert mbrl(*base, "--out", a, "--steps", "10")[0] == 0
    assert mbrl(*base, "--out", a, "--steps", "20", "--resume")[0] == 0
    assert mbrl(*base, "--out", b, "--steps", "20")[0] == 0
    ra, rb = load_checkpoint(a)["state"]["resume"], load_checkpoint(b)["state"]["resume"]
    for k in ra["model"]:
        torch.testing.assert_close(ra["model"][k], rb["model"][k])


def test_gttp_ensemble_shares_one_kinematics_model(mbrl, logs, tmp_path):
    out = tmp_path / "e.pt"
    assert (
        mbrl(
            "train-model",
            "--task",
            "ant-gttp",
            "--data",
            logs["ant"],
            "--out",
            out,
            "--steps",
            "10",
            "--ensemble",
            "2",
            "--stochastic",
            *TINY,
        )[0]
        == 0
    )
    spec = make_task("ant-gttp").spec
    model = LearnedModel(out, spec)
    assert (
        model.net.members[0].kinematics is model.net.members[1].kinematics is model.net.kinematics
    )
    from mbrl_tools.data.logs import LogFile

    e = next(LogFile(logs["ant"]).episodes())
    tr = model.step(
        model.start(None, {k: v[0] for k, v in e.observations.items()}, 4), torch.zeros(4, 8)
    )
    assert torch.isfinite(tr.reward).all()


def test_model_eval_on_gttp_reports_task_groups_and_kinematics(mbrl, logs, tmp_path):
    out = tmp_path / "m.pt"
    assert (
        mbrl(
            "train-model",
            "--task",
            "op3-gttp",
            "--data",
            logs["op3"],
            "--out",
            out,
            "--steps",
            "10",
            *TINY,
        )[0]
        == 0
    )
    code, stdout, err = mbrl(
        "model-eval",
        "--model",
        out,
        "--data",
        logs["op3"],
        "--horizon",
        "3",
        "--json",
        "--baseline-steps",
        "0",
    )
    assert code == 0, err
    r = json.loads(stdout)["models"]["structured"]
    assert set(r["rmse"]) >= set(GTTP_GROUPS) and r["nmse_task"] is not None
    assert r["kinematics"]["position_rmse"] > 0 and r["kinematics"]["rotation_error_deg"] > 0
    code, stdout, _ = mbrl(
        "model-eval",
        "--model",
        out,
        "--data",
        logs["op3"],
        "--horizon",
        "3",
        "--baseline-steps",
        "0",
    )
    assert code == 0 and "kinematics model" in stdout


@pytest.mark.parametrize("task", ["op3-walk-forward", "op3-walk-backward"])
def test_learned_model_on_op3_walking(mbrl, tmp_path, task):
    from mbrl_tools.stages.collect import collect
    from mbrl_tools.data.logs import LogFile
    from mbrl_tools.envs.op3.walk import walk_reward

    log, out = tmp_path / "w.h5", tmp_path / "w.pt"
    collect(task, "gaussian:0.5", 4, log, seed=0, task_config={"episode_steps": 20})
    assert (
        mbrl("train-model", "--task", task, "--data", log, "--out", out, "--steps", "10", *TINY)[0]
        == 0
    )
    spec = make_task(task).spec
    model = LearnedModel(out, spec)
    e = next(LogFile(log).episodes())
    tr = model.step(
        model.start(None, {k: v[0] for k, v in e.observations.items()}, 5), torch.zeros(5, 20)
    )
    obs = {k: v.numpy() for k, v in model.observe(tr.state).items()}
    expected = walk_reward(obs["sensors_velocimeter"], obs["target_direction"], obs["joints_pos"])
    np.testing.assert_allclose(tr.reward.numpy(), expected, rtol=1e-4, atol=1e-5)
