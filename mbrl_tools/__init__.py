"""mbrl-tools: model-based planning and planner amortization for continuous control."""

import os as _os

# Importing the package changes nothing in os.environ: the headless GL default (MUJOCO_GL=egl
# unless the user set it) is applied where dm_control is imported and in `mbrl video` (core/gl.py).

__version__ = "0.1.0"

# A pool worker that is still starting dies with its parent (core/lifeline.py); a no-op elsewhere.
if _os.environ.get("MBRL_WORKER_PARENT"):
    from mbrl_tools.core.lifeline import bind_early as _bind_early

    _bind_early()
