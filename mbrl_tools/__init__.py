"""mbrl-tools: model-based planning and planner amortization for continuous control."""

import os as _os

# dm_control picks a GL backend at import; without a display its default (GLFW) warns.
# EGL renders headless; users may still choose another backend (e.g. osmesa).
_os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
