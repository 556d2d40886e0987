"""MPO with a distributional (two-hot) critic and Retrace targets (paper section 4.3, appendix D.3).

config    -- `MPOConfig`, the learner's validated hyper-parameters
networks  -- the distributional critic, the task's critic support, the policy factory
losses    -- two-hot, categorical TD, MPO E-step/M-step/dual losses, BC (pure functions)
retrace   -- Retrace targets over [B, T-1] sequences
learner   -- `MPOLearner`: one update per `step(batch)`
actor     -- `Actor`: episodes with π, evaluation with its mean
builder   -- `MPOBuilder`: an MPO variant's agent for `mbrl finetune` (learner factory, actor)
"""

from mbrl_tools.agents.mpo.config import MPOConfig

__all__ = ["MPOConfig"]
