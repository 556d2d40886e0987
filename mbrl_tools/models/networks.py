"""Per-group MLPs evaluated as one fused computation, and a plain MLP.

The structured model has one MLP per proprioceptive group, all fed the same input
(all proprioception and the action). `GroupMLP` stores the G networks so that a batch
is evaluated in one pass: the first layers of all groups are one matmul (their input is
shared), the hidden layers one batched matmul over groups (`baddbmm`), and the output
layers one batched matmul with outputs padded to the largest group. `separate()` builds
the equivalent G independent `nn.Sequential`s (same weights): the reference the fused
evaluation is tested and benchmarked against.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import nn

from mbrl_tools.core.activations import activation_module


def _uniform(shape: Sequence[int], fan_in: int, scale: float = 1.0) -> nn.Parameter:
    bound = scale / math.sqrt(fan_in)
    return nn.Parameter(torch.empty(*shape).uniform_(-bound, bound))


class GroupMLP(nn.Module):
    """G MLPs with a shared input [B, in]; outputs concatenated in group order [B, sum(out)];
    `activation` one of `core.activations.ACTIVATIONS` (ELU, the paper's, by default)."""

    def __init__(
        self,
        in_size: int,
        out_sizes: Sequence[int],
        hidden: Sequence[int],
        output_scale: float = 0.1,
        activation: str = "elu",
    ):
        super().__init__()
        if not hidden:
            raise ValueError("GroupMLP needs at least one hidden layer")
        self.in_size, self.out_sizes, self.hidden = (
            int(in_size),
            tuple(int(o) for o in out_sizes),
            tuple(hidden),
        )
        g, h0, width = len(self.out_sizes), self.hidden[0], max(self.out_sizes)
        self.num_groups, self._width = g, width
        self.first_w = _uniform((in_size, g * h0), in_size)
        self.first_b = _uniform((g * h0,), in_size)
        self.hidden_w = nn.ParameterList()
        self.hidden_b = nn.ParameterList()
        for a, b in zip(self.hidden[:-1], self.hidden[1:]):
            self.hidden_w.append(_uniform((g, a, b), a))
            self.hidden_b.append(_uniform((g, 1, b), a))
        last = self.hidden[-1]
        out_w = _uniform((g, last, width), last, output_scale)
        out_b = _uniform((g, 1, width), last, output_scale)
        mask = torch.zeros(g, 1, width)
        for i, o in enumerate(self.out_sizes):
            mask[i, :, :o] = 1.0
        self.out_w = nn.Parameter(out_w * mask)  # padding columns start (and stay unused) at 0
        self.out_b = nn.Parameter(out_b * mask)
        index = [i * width + j for i, o in enumerate(self.out_sizes) for j in range(o)]
        self.register_buffer("out_index", torch.tensor(index, dtype=torch.long), persistent=False)
        self.activation_name = activation
        self.activation = activation_module(activation)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        batch = x.shape[0]
        h = self.activation(torch.addmm(self.first_b, x, self.first_w))
        h = h.view(batch, self.num_groups, self.hidden[0]).transpose(0, 1)  # [G, B, h0]
        for w, b in zip(self.hidden_w, self.hidden_b):
            h = self.activation(torch.baddbmm(b, h, w))
        y = torch.baddbmm(self.out_b, h, self.out_w)  # [G, B, width]
        y = y.transpose(0, 1).reshape(batch, self.num_groups * self._width)
        return y.index_select(1, self.out_index)

    def flops_per_sample(self) -> int:
        """Multiply-adds x2 of one forward pass (padding included), for GFLOP/s figures."""
        g, sizes = self.num_groups, (self.in_size,) + self.hidden + (self._width,)
        return 2 * g * sum(a * b for a, b in zip(sizes[:-1], sizes[1:]))

    @torch.no_grad()
    def separate(self) -> "SeparateMLPs":
        """The same G networks as independent nn.Sequential modules (reference/benchmark)."""
        nets = []
        h0 = self.hidden[0]
        for i, o in enumerate(self.out_sizes):
            layers: list[nn.Module] = []
            first = nn.Linear(self.in_size, h0)
            first.weight.copy_(self.first_w[:, i * h0 : (i + 1) * h0].T)
            first.bias.copy_(self.first_b[i * h0 : (i + 1) * h0])
            layers += [first, activation_module(self.activation_name)]
            for w, b in zip(self.hidden_w, self.hidden_b):
                lin = nn.Linear(w.shape[1], w.shape[2])
                lin.weight.copy_(w[i].T)
                lin.bias.copy_(b[i, 0])
                layers += [lin, activation_module(self.activation_name)]
            out = nn.Linear(self.hidden[-1], o)
            out.weight.copy_(self.out_w[i, :, :o].T)
            out.bias.copy_(self.out_b[i, 0, :o])
            layers.append(out)
            nets.append(nn.Sequential(*layers))
        return SeparateMLPs(nets).to(self.first_w.device)


class SeparateMLPs(nn.Module):
    """G independent MLPs over one input, outputs concatenated (the unfused reference)."""

    def __init__(self, nets: Sequence[nn.Module]):
        super().__init__()
        self.nets = nn.ModuleList(nets)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.cat([net(x) for net in self.nets], dim=1)


def mlp(
    in_size: int, out_size: int, hidden: Sequence[int], output_scale: float = 0.1
) -> nn.Sequential:
    """A plain ELU MLP with a small-initialised output layer."""
    layers: list[nn.Module] = []
    for a, b in zip((in_size,) + tuple(hidden), tuple(hidden)):
        layers += [nn.Linear(a, b), nn.ELU()]
    out = nn.Linear(hidden[-1] if hidden else in_size, out_size)
    with torch.no_grad():
        out.weight.mul_(output_scale)
        out.bias.mul_(output_scale)
    layers.append(out)
    return nn.Sequential(*layers)
