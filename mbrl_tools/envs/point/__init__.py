"""envs/point: a point mass (a task with a known optimum, for agent tests)."""
