"""The headless OpenGL default, applied where a GL backend is chosen and nowhere else.

dm_control picks its rendering backend when it is first imported (`dm_control._render`
reads `MUJOCO_GL`), and so does `mujoco.Renderer`'s GL context; without `MUJOCO_GL` and
without a display, dm_control's default (GLFW) warns on every import. EGL renders headless.
Importing the package therefore changes nothing in `os.environ`: the modules that import
dm_control, and the `video` stage where rendering starts, do it inside
`headless_gl_default()`, which sets `MUJOCO_GL=egl` only when the user has not set it,
and only for that import; a user's own `MUJOCO_GL` (e.g. osmesa) is always kept.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from typing import Iterator

DEFAULT_BACKEND = "egl"
_SET_WITH = (
    "MUJOCO_GL",
    "PYOPENGL_PLATFORM",
)  # dm_control's EGL module sets PYOPENGL_PLATFORM itself


@contextmanager
def headless_gl_default() -> Iterator[None]:
    """Within the block, `MUJOCO_GL` is the user's, else `egl`; afterwards `os.environ` is as before.

    Only what the block added is removed again (MUJOCO_GL, and PYOPENGL_PLATFORM when
    dm_control set it because of our default); nothing is touched when MUJOCO_GL was set.
    """
    if "MUJOCO_GL" in os.environ:
        yield
        return
    absent = [k for k in _SET_WITH if k not in os.environ]
    os.environ["MUJOCO_GL"] = DEFAULT_BACKEND
    try:
        yield
    finally:
        for key in absent:
            os.environ.pop(key, None)
