"""The MPC agent of Alg. 1: an SMC planner over a model learned while acting, amortized into π.

schedule        -- schedulable scalars (the proposal-mixture weight as a function of learner steps)
model_learning  -- the dynamics model learned from replay batches, its open-loop validation errors
learner         -- `MPCLearner`: MPO(+BC), the model and the task-agnostic proposal, one step each
actor           -- `MPCActor`: planner with probability p_plan, else π; behaviour log-probs for Retrace
builder         -- `MPCBuilder`: an MPC variant's agent for `mbrl finetune` (checkpoints, learner, actor)
"""
