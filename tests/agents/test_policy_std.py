"""The policy's std under MPO's decoupled KL constraint, on one-state bandits.

The std is constrained against the target policy, copied every P learner steps: for a
relative change δ of σ the KL is about δ², so the std can change by at most about √ε_Σ
per copy, and after N learner steps σ_N / σ_0 ≥ (1 - √ε_Σ)^(N/P), about: the constraint
is soft and holds the KL's mean over a copy period, so at the period's end the KL can be a
few times ε_Σ (measured here: about 1.3 √ε_Σ per copy). Where the optimum is narrow the
M-step pulls the std down, and a working dual lets it fall at close to that rate; where
every action is as good as any other it has no reason to move.
"""

import math

import numpy as np
import torch

from mbrl_tools.agents.mpo.config import MPOConfig
from mbrl_tools.agents.mpo.learner import MPOLearner
from mbrl_tools.core.spec import ObsGroup, TaskSpec
from mbrl_tools.data.sampler import SequenceBatch

STEPS, PERIOD, EPS_STD = 800, 10, 1e-3


def bandit_spec() -> TaskSpec:
    return TaskSpec(
        "bandit",
        "bandit",
        (ObsGroup("state", (1,), True),),
        (1,),
        (-1.0,),
        (1.0,),
        0.01,
        0.01,
        1,
        0,
        0,
    )


def run_bandit(reward, **changes) -> tuple[float, float]:
    """(σ at the start, σ after STEPS learner steps) of the target policy on a one-state bandit
    whose episodes are one action long (discount 0: Q(a) = r(a)), on-policy batches."""
    config = MPOConfig(
        **{
            "policy_hidden": (32,),
            "critic_hidden": (64, 64),
            "num_samples": 16,
            "target_update_period": PERIOD,
            "critic_bins": 51,
            "critic_v_min": 0.0,
            "critic_v_max": 100.0,
            "epsilon_std": EPS_STD,
            "critic_lr": 3e-3,
            **changes,
        }
    )
    learner = MPOLearner(bandit_spec(), config)
    rng = np.random.default_rng(0)
    b = 64
    obs = np.zeros((b, 2, 1), np.float32)

    def target_std() -> float:
        with torch.no_grad():
            return float(learner.target_policy({"state": torch.zeros(1, 1)})[1].mean())

    sigma0 = target_std()
    for _ in range(STEPS):
        with torch.no_grad():
            mean, std = (x.numpy()[0] for x in learner.target_policy({"state": torch.zeros(1, 1)}))
        actions = (mean + std * rng.standard_normal((b, 1, 1))).astype(np.float32)
        log_mu = (
            -0.5 * ((actions - mean) / std) ** 2 - np.log(std) - 0.5 * math.log(2 * math.pi)
        ).sum(-1)
        learner.step(
            SequenceBatch(
                observations={"state": obs},
                actions=actions,
                rewards=reward(actions[..., 0]).astype(np.float32),
                discounts=np.zeros((b, 1), np.float32),
                log_probs=log_mu.astype(np.float32),
            )
        )
    return sigma0, target_std()


def narrow(a: np.ndarray) -> np.ndarray:
    return 100.0 * np.exp(-0.5 * (a / 0.1) ** 2)


def test_std_falls_at_the_rate_the_constraint_allows_where_the_optimum_is_narrow():
    sigma0, sigma = run_bandit(narrow)
    copies = STEPS // PERIOD
    floor = (1 - math.sqrt(EPS_STD)) ** copies  # what the constraint lets it fall to (0.076 here)
    half_rate = (1 - 0.5 * math.sqrt(EPS_STD)) ** copies  # at half that rate per copy (0.28)
    ratio = sigma / sigma0
    assert ratio < half_rate, (
        f"std fell only to {ratio:.3f} of its start; the constraint allows {floor:.3f}"
    )
    assert ratio > floor**2, (
        f"std fell to {ratio:.4f}, at more than twice the rate the constraint allows"
    )


def test_std_stays_where_every_action_is_as_good():
    sigma0, sigma = run_bandit(lambda a: np.full(a.shape, 50.0))
    assert abs(sigma / sigma0 - 1) < 0.1


def test_a_dual_started_at_acmes_1000_freezes_the_std():
    """The diagnosis: from softplus(1000) the multiplier needs ~1e5 steps to come down, and
    meanwhile KL_Σ stays far below ε_Σ, so the std does not move in a short run."""
    sigma0, sigma = run_bandit(narrow, init_log_alpha_std=1000.0)
    assert sigma / sigma0 > 0.9
