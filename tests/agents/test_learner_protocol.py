"""Both learners implement `agents.learner.Learner` themselves, and answer its questions as their agent does."""

import inspect

import pytest
import torch

from mbrl_tools.agents.learner import Learner
from mbrl_tools.agents.mpc.learner import MPCLearner
from mbrl_tools.agents.mpo.config import MPOConfig
from mbrl_tools.agents.mpo.learner import MPOLearner
from mbrl_tools.envs.registry import make_task

SMALL = MPOConfig.small(policy_hidden=(8,), critic_hidden=(8,), seed=2)
MEMBERS = [name for name in dir(Learner) if not name.startswith("_")]


@pytest.fixture(scope="module")
def spec():
    return make_task("point-mass-reach", episode_steps=10).spec


def test_the_protocol_names_what_the_stage_asks():
    assert set(MEMBERS) >= {
        "steps",
        "policy",
        "target_policy",
        "step",
        "observe_episode",
        "actor_weights",
        "published",
        "dynamics",
        "proposal_weights",
        "enable_compile",
        "state_dict",
        "load_state_dict",
    }


@pytest.mark.parametrize("cls", [MPOLearner, MPCLearner])
def test_each_learner_defines_every_member_itself(cls, spec):
    learner = cls(spec, SMALL)
    assert isinstance(learner, Learner)
    for name in MEMBERS + ["spec"]:  # in its own class or instance, not inherited from a default
        assert name in vars(cls) or name in vars(learner), f"{cls.__name__} lacks {name}"
    for name in MEMBERS:
        if inspect.isfunction(getattr(Learner, name, None)) and name in vars(cls):
            assert inspect.isfunction(vars(cls)[name]), name


def test_mpo_publishes_its_actor_weights_and_has_no_model_or_proposal(spec):
    learner = MPOLearner(spec, SMALL)
    published, weights = learner.published(), learner.actor_weights()
    assert published.keys() == weights.keys()
    assert all(torch.equal(published[k], weights[k]) for k in weights)
    assert learner.dynamics() is None and learner.proposal_weights() is None


def test_mpc_publishes_the_policy_and_its_model_learner(spec):
    learner = MPCLearner(spec, SMALL, model_hidden=(8,), train_proposal=True, proposal_hidden=(8,))
    assert learner.dynamics() is learner.models
    published = learner.published()
    assert all(torch.equal(published["policy"][k], v) for k, v in learner.actor_weights().items())
    assert published["proposal"].keys() == learner.proposal_weights().keys()
    assert MPCLearner(spec, SMALL, model_hidden=(8,)).proposal_weights() is None
