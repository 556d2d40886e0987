"""Task-agnostic proposal by behavioural cloning: recovers a known action distribution,
resumes, refuses logs of another embodiment; `checkpoint:PATH` collects with it."""

import numpy as np
import pytest
import torch

from mbrl_tools.core.artifacts import make_metadata
from mbrl_tools.data.episode import Episode
from mbrl_tools.data.logs import LogFile, LogWriter
from mbrl_tools.envs.registry import make_task
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.policies.bc_learner import ProposalConfig, load_proposal
from mbrl_tools.stages.train_proposal import train_proposal

MEAN, STD = np.linspace(-0.4, 0.4, 8), 0.1


def _log(path, task_name, episodes=6, length=200, seed=0):
    """A log whose actions are N(MEAN + 0.5 * joints_pos[0], STD²): a known conditional."""
    spec = make_task(task_name).spec
    rng = np.random.default_rng(seed)
    writer = LogWriter(path, make_metadata("log", task_name, spec.to_json(), policy="synthetic"))
    for i in range(episodes):
        obs = {
            g.name: np.zeros((length + 1,) + g.shape, np.float32) for g in spec.observation_groups
        }
        obs["joints_pos"][:, 0] = rng.normal(size=length + 1)
        actions = MEAN + 0.5 * obs["joints_pos"][:-1, :1] + STD * rng.normal(size=(length, 8))
        writer.write(
            Episode(
                i,
                i,
                obs,
                actions.astype(np.float32),
                np.zeros(length, np.float32),
                np.ones(length, np.float32),
                np.zeros(length, np.float32),
                np.zeros((length + 1, spec.physics_state_size)),
                np.zeros((length + 1, 3)),
            )
        )
    return path


def test_bc_recovers_the_logged_conditional_gaussian(tmp_path):
    data = _log(tmp_path / "fwd.h5", "ant-walk-forward", episodes=5, length=100)
    spec = make_task("ant-walk-backward").spec  # another task of the embodiment: accepted
    config = ProposalConfig(
        steps=800, eval_every=400, hidden=(32, 32), learning_rate=3e-3, batch_size=256
    )
    result = train_proposal(spec, [data], tmp_path / "p.pt", config)
    assert result.step == 800 and np.isfinite(result.best_validation_nll)
    proposal, meta = load_proposal(tmp_path / "p.pt", spec)
    assert meta["kind"] == "proposal" and set(proposal.groups) == {
        g.name for g in spec.proprio_groups
    }
    obs = {g.name: torch.zeros((1,) + g.shape) for g in spec.proprio_groups}
    obs["joints_pos"][0, 0] = 0.6
    mean, std = proposal(obs)
    np.testing.assert_allclose(mean[0].detach().numpy(), MEAN + 0.3, atol=0.06)
    np.testing.assert_allclose(std[0].detach().numpy(), STD, atol=0.04)
    # The analytic optimum of the NLL is the entropy of N(., STD²) in 8 dimensions.
    assert result.best_validation_nll == pytest.approx(
        8 * 0.5 * np.log(2 * np.pi * np.e * STD**2), abs=1.0
    )


def test_resume_keeps_the_step_counter_and_refuses_other_data(tmp_path):
    data = _log(tmp_path / "fwd.h5", "ant-walk-forward", episodes=3, length=50)
    spec = make_task("ant-walk-forward").spec
    out = tmp_path / "p.pt"
    config = ProposalConfig(steps=20, eval_every=10, hidden=(16,), patience=0)
    train_proposal(
        spec, [data], out, ProposalConfig(steps=10, eval_every=10, hidden=(16,), patience=0)
    )
    with pytest.raises(MbrlError, match="exists; pass --resume"):
        train_proposal(spec, [data], out, config)
    result = train_proposal(spec, [data], out, config, resume=True)
    assert result.step == 20 and [h["step"] for h in result.history] == [10, 20]
    other = _log(tmp_path / "other.h5", "ant-walk-forward", episodes=3, length=50, seed=1)
    with pytest.raises(MbrlError, match="different --data"):
        train_proposal(
            spec, [other], out, ProposalConfig(steps=30, eval_every=10, hidden=(16,)), resume=True
        )


def test_logs_and_checkpoints_of_another_embodiment_are_refused(tmp_path):
    data = _log(tmp_path / "fwd.h5", "ant-walk-forward", episodes=3, length=20)
    walker = make_task("walker-walk").spec
    with pytest.raises(MbrlError, match="does not fit a proposal for 'walker-walk'.*embodiment"):
        train_proposal(walker, [data], tmp_path / "p.pt", ProposalConfig(steps=1))
    ant = make_task("ant-walk-forward").spec
    train_proposal(
        ant, [data], tmp_path / "p.pt", ProposalConfig(steps=2, eval_every=1, hidden=(8,))
    )
    with pytest.raises(MbrlError, match="does not fit task 'walker-walk'"):
        load_proposal(tmp_path / "p.pt", walker)


def test_collect_with_a_checkpoint_policy(tmp_path, mbrl):
    data = _log(tmp_path / "fwd.h5", "ant-walk-forward", episodes=3, length=50)
    ckpt = tmp_path / "p.pt"
    code, _, err = mbrl(
        "train-proposal",
        "--task",
        "ant-walk-forward",
        "--data",
        data,
        "--out",
        ckpt,
        "--steps",
        "20",
        "--eval-every",
        "10",
        "--hidden",
        "16",
    )
    assert code == 0, err
    args = [
        "collect",
        "--task",
        "ant-walk-backward",
        "--policy",
        f"checkpoint:{ckpt}",
        "--episodes",
        "2",
        "--episode-steps",
        "20",
    ]
    assert mbrl(*args, "--out", tmp_path / "a.h5", "--workers", "2")[0] == 0
    assert mbrl(*args, "--out", tmp_path / "b.h5")[0] == 0
    a, b = LogFile(tmp_path / "a.h5").episode(1), LogFile(tmp_path / "b.h5").episode(1)
    np.testing.assert_array_equal(a.actions, b.actions)
    policy, _ = load_proposal(ckpt)
    obs = {g: torch.as_tensor(a.observations[g][:-1]) for g in policy.groups}
    with torch.no_grad():
        expected = policy.log_prob(obs, torch.as_tensor(a.actions)).numpy()
    np.testing.assert_allclose(a.log_probs, expected, rtol=1e-4, atol=1e-4)
    code, _, err = mbrl(
        "collect",
        "--task",
        "walker-walk",
        "--policy",
        f"checkpoint:{ckpt}",
        "--episodes",
        "1",
        "--out",
        tmp_path / "c.h5",
    )
    assert code == 2 and "does not fit task 'walker-walk'" in err


@pytest.mark.parametrize(
    "change, message",
    [
        ({"steps": 0}, "steps must be an integer of at least 1"),
        ({"batch_size": 2.5}, "batch_size must be an integer"),
        ({"learning_rate": float("inf")}, "learning_rate must be a finite number"),
        ({"validation_fraction": -0.1}, r"validation_fraction must be in \[0, 1\)"),
        ({"hidden": (16, 0)}, "hidden needs at least one positive"),
        ({"weight_decay": -1e-3}, r"weight_decay must be in \[0, inf\]"),
    ],
)
def test_proposal_config_refuses_bad_values(change, message):
    with pytest.raises(MbrlError, match=message):
        ProposalConfig(**change)


def test_weight_decay_shrinks_the_weights_and_is_fixed_on_resume(tmp_path):
    """--weight-decay uses decoupled decay (AdamW): the same data, seed and steps end with
    smaller weights than plain Adam; a resume with another decay is refused."""
    data = _log(tmp_path / "fwd.h5", "ant-walk-forward", episodes=3, length=50)
    spec = make_task("ant-walk-forward").spec
    norms = {}
    for decay in (0.0, 0.5):
        out = tmp_path / f"p{decay}.pt"
        train_proposal(
            spec,
            [data],
            out,
            ProposalConfig(
                steps=200,
                eval_every=100,
                hidden=(16,),
                patience=0,
                learning_rate=1e-2,
                weight_decay=decay,
            ),
        )
        proposal, meta = load_proposal(out, spec)
        assert meta["training"]["config"]["weight_decay"] == decay
        norms[decay] = float(sum(p.detach().pow(2).sum() for p in proposal.parameters()))
    assert norms[0.5] < 0.8 * norms[0.0]
    with pytest.raises(MbrlError, match="cannot resume with weight_decay=0.0"):
        train_proposal(
            spec,
            [data],
            tmp_path / "p0.5.pt",
            ProposalConfig(steps=300, eval_every=100, hidden=(16,), patience=0),
            resume=True,
        )


def test_a_checkpoint_from_before_weight_decay_resumes(tmp_path):
    """Checkpoints written before --weight-decay existed were trained with plain Adam: they
    resume with the default and are refused with another decay (no KeyError)."""
    from mbrl_tools.core.artifacts import load_checkpoint, save_checkpoint

    data = _log(tmp_path / "fwd.h5", "ant-walk-forward", episodes=3, length=50)
    spec = make_task("ant-walk-forward").spec
    out = tmp_path / "old.pt"
    train_proposal(
        spec, [data], out, ProposalConfig(steps=10, eval_every=10, hidden=(16,), patience=0)
    )
    blob = load_checkpoint(out, "proposal")
    del blob["metadata"]["training"]["config"]["weight_decay"]
    save_checkpoint(out, blob["metadata"], blob["state"])
    with pytest.raises(
        MbrlError, match="cannot resume with weight_decay=0.1; the checkpoint used 0.0"
    ):
        train_proposal(
            spec,
            [data],
            out,
            ProposalConfig(steps=20, eval_every=10, hidden=(16,), patience=0, weight_decay=0.1),
            resume=True,
        )
    result = train_proposal(
        spec,
        [data],
        out,
        ProposalConfig(steps=20, eval_every=10, hidden=(16,), patience=0),
        resume=True,
    )
    assert result.step == 20


def test_resume_refuses_another_learning_rate(tmp_path):
    """The optimiser's saved state carries its learning rate: a resume with another --lr would
    silently train with the old one while the metadata recorded the new one; it is refused."""
    data = _log(tmp_path / "fwd.h5", "ant-walk-forward", episodes=3, length=50)
    spec = make_task("ant-walk-forward").spec
    out = tmp_path / "p.pt"
    train_proposal(
        spec, [data], out, ProposalConfig(steps=10, eval_every=10, hidden=(16,), patience=0)
    )
    with pytest.raises(
        MbrlError, match="cannot resume with learning_rate=0.001; the checkpoint used 0.0001"
    ):
        train_proposal(
            spec,
            [data],
            out,
            ProposalConfig(steps=20, eval_every=10, hidden=(16,), patience=0, learning_rate=1e-3),
            resume=True,
        )
