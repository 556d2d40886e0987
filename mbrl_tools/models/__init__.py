"""Learned models (appendix C): structured per-group dynamics MLPs, closed-form
integration of task observations, the GTTP kinematics model, PETS-style ensembles,
their losses, trainer, evaluation and checkpoints."""
