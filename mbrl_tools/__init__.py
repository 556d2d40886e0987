"""mbrl-tools: model-based planning and planner amortization for continuous control."""

import os as _os

# dm_control picks a GL backend at import; without a display its default (GLFW) warns.
# EGL renders headless; users may still choose another backend (e.g. osmesa).
_os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"

# A pool worker that is still starting dies with its parent (core/lifeline.py); a no-op elsewhere.
if _os.environ.get("MBRL_WORKER_PARENT"):
    from mbrl_tools.core.lifeline import bind_early as _bind_early

    _bind_early()
