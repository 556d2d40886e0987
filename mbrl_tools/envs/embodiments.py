"""The embodiment registry: `get_embodiment("ant" | "op3")`, cached and shared."""

from __future__ import annotations

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.envs.ant.embodiment import ant_embodiment
from mbrl_tools.envs.embodiment import Embodiment
from mbrl_tools.envs.op3.embodiment import op3_embodiment

EMBODIMENTS = ("ant", "op3")


def check_embodiment(name: str) -> str:
    """`name` if it is a registered embodiment, else a one-line error naming the choices."""
    if name not in EMBODIMENTS:
        raise MbrlError(f"unknown embodiment {name!r}; choose {' or '.join(EMBODIMENTS)}")
    return name


def get_embodiment(name: str, model_path: str | None = None) -> Embodiment:
    """The (cached, shared, read-only) embodiment `ant` or `op3`."""
    check_embodiment(name)
    return ant_embodiment() if name == "ant" else op3_embodiment(model_path)
