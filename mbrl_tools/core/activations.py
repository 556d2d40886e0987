"""The dynamics networks' activations by name, and ELU without torch's slow CPU path.

`ACTIVATIONS` are the names `train-model --activation` takes (recorded in a checkpoint's
architecture; checkpoints without the key are ELU, the paper's). `activation_fn(name)` is
the function the prepared (fused, compiled) steps call, `activation_module(name)` the
`nn.Module` the eager networks use: the same values (ELU within 6e-8, below). Measured on
[250, 1536] on one core (issue 25): F.elu 0.42 ms, F.silu 0.15, F.relu 0.036.

torch 2.13's CPU `F.elu` goes through a slow `expm1` (1.6 ms on [250, 1536] on one core
where `exp` takes 0.2-0.4 ms). `elu(x)` computes max(x, exp(min(x, 0)) - 1), equal to
F.elu up to 6e-8 in fp32; eagerly it works in place on one temporary (1.4-1.6x faster
than F.elu); under torch.compile it is where(x > 0, x, exp(x) - 1) (the same values: x or
exp(x) - 1 by sign), which inductor fuses into one generated loop.
"""

from __future__ import annotations

from typing import Callable

import torch
from torch import nn

from mbrl_tools.core.errors import MbrlError

ACTIVATIONS = ("elu", "silu", "relu", "gelu", "tanh")


def elu(x: torch.Tensor) -> torch.Tensor:
    """ELU(x) (alpha 1) as max(x, exp(min(x, 0)) - 1), in x's dtype."""
    if (
        torch.compiler.is_compiling()
    ):  # where(x > 0, x, exp(x) - 1): measured the fastest generated loop
        return torch.where(x > 0, x, torch.exp(x) - 1.0)
    e = x.clamp(max=0.0).exp_().sub_(1.0)
    return torch.maximum(e, x, out=e)


def _silu(x: torch.Tensor) -> torch.Tensor:
    return (
        torch.nn.functional.silu(x)
        if torch.compiler.is_compiling()
        else torch.nn.functional.silu(x, inplace=True)
    )


def _relu(x: torch.Tensor) -> torch.Tensor:
    return torch.relu(x) if torch.compiler.is_compiling() else x.relu_()


_FUNCTIONS: dict[str, Callable[[torch.Tensor], torch.Tensor]] = {
    "elu": elu,
    "silu": _silu,
    "relu": _relu,
    "gelu": torch.nn.functional.gelu,
    "tanh": torch.tanh,
}
_MODULES: dict[str, type[nn.Module]] = {
    "elu": nn.ELU,
    "silu": nn.SiLU,
    "relu": nn.ReLU,
    "gelu": nn.GELU,
    "tanh": nn.Tanh,
}


def check_activation(name: str) -> str:
    """`name` if it is a known activation, else a one-line MbrlError listing them."""
    if name not in ACTIVATIONS:
        raise MbrlError(f"activation must be one of {', '.join(ACTIVATIONS)}, got {name!r}")
    return name


def activation_fn(name: str) -> Callable[[torch.Tensor], torch.Tensor]:
    """The activation as a function of a fresh tensor (eagerly it may work in place: the
    prepared steps pass it the matmul's output, which nothing else holds)."""
    return _FUNCTIONS[check_activation(name)]


def activation_module(name: str) -> nn.Module:
    """A new `nn.Module` of the activation (the eager networks' and `separate()`'s)."""
    return _MODULES[check_activation(name)]()
