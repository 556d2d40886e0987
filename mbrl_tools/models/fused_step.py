"""The learned model's planning step as one prepared computation (fp32 or bf16).

`FusedStep(model, precision, compile)` takes a deterministic `StructuredDynamics` and
returns `step(obs [S, D], actions [S, nu]) -> (next_obs [S, D], reward [S])`: input
normalisation, the per-group MLPs (one matmul + batched matmuls), the rate
de-normalisation and integration, the task-observation integrators and the reward, with
no dicts of views and no `nn.Module` dispatch on the hot path.

* Weights are copied once per weights version into the compute dtype (bf16 weights are
  not re-cast per call): every call compares the model's tensors' storage and in-place
  version counters (bumped by `load_state_dict`, optimiser steps, `copy_`) with the last
  copy's and refreshes when one changed (`refresh()` forces it).
* bf16: inputs are normalised in fp32 and only then rounded (raw observations near their
  mean would lose everything to bf16 cancellation); the matmuls run in bf16 with fp32
  accumulation; the network output is converted to fp32 before it is de-normalised, so
  state integration, task observations and rewards are fp32.
* fp32: the same operations as `StructuredDynamics.step` (within 1e-5, not bit-equal:
  the output bias is folded into the fp32 de-normalisation).
* The activation is the model's (`train-model --activation`, ELU by default), by name.
* `compile=True` wraps the step in `torch.compile` (inductor fuses the activations and the
  elementwise tail into generated loops); it is lazy (the first call of each batch shape
  compiles, seconds) and falls back to eager with a warning where compiling fails.

`supports(model)` says whether a model can use this path (ensembles, stochastic members
and GTTP kinematics keep the eager `model.step`). `CompiledModelStep` is the compiled
route for the single structured models it does not take (GTTP's kinematics model and
integrators, stochastic means): `model.step` itself under torch.compile (and bf16 autocast).
"""

from __future__ import annotations

import warnings
from typing import Callable

import torch

from mbrl_tools.models.dynamics import StructuredDynamics
from mbrl_tools.models.integration import WalkingIntegrator
from mbrl_tools.core.activations import activation_fn, elu  # noqa: F401 (elu re-exported: the default activation)
from mbrl_tools.core.precision import compute_dtype
from mbrl_tools.core.torch_compile import torch_compile

RewardFn = Callable[[dict[str, torch.Tensor]], torch.Tensor]


def supports(model: torch.nn.Module) -> bool:
    """Deterministic single structured models whose task groups are walking's (or none)."""
    return (
        isinstance(model, StructuredDynamics)
        and not model.stochastic
        and model.kinematics is None
        and all(isinstance(i, WalkingIntegrator) for i in model.integrators)
    )


class FusedStep:
    """`step(obs, actions) -> (next_obs, reward)` for a prepared `StructuredDynamics`."""

    def __init__(
        self,
        model: StructuredDynamics,
        reward: RewardFn,
        precision: str = "fp32",
        compile: bool = False,
    ):
        if not supports(model):
            raise ValueError(
                "FusedStep needs a deterministic StructuredDynamics with walking (or no) task groups"
            )
        if precision not in ("fp32", "bf16"):
            raise ValueError(
                f"FusedStep precision must be fp32 or bf16 (resolve auto first), not {precision!r}"
            )
        self.model, self.reward_fn, self.precision = model, reward, precision
        self.dtype = compute_dtype(precision)
        self.compiled = False
        self.compile_requested = bool(compile)
        self._key: tuple = ()
        self._watched: list[torch.Tensor] = []
        self.refresh()
        self._fn: Callable = _step_core
        if compile:
            self._fn = self._compiled()

    @torch.no_grad()
    def refresh(self) -> None:
        """(Re)copy the model's weights and statistics into the prepared tensors."""
        m, net, dt = self.model, self.model.net, self.model.dt
        cdt = self.dtype
        self.p, self.dt = m.layout.proprio_size, dt
        self.groups, self.h0, self.width = net.num_groups, net.hidden[0], net._width
        self.in_mean, self.in_std = m.input_mean.float().clone(), m.input_std.float().clone()
        self.w0, self.b0 = (
            net.first_w.detach().to(cdt).clone(),
            net.first_b.detach().to(cdt).clone(),
        )
        self.hidden = [
            (w.detach().to(cdt).clone(), b.detach().to(cdt).clone())
            for w, b in zip(net.hidden_w, net.hidden_b)
        ]
        self.out_w = net.out_w.detach().to(cdt).clone()
        self.out_index = net.out_index.clone()
        out_b = net.out_b.detach().float().reshape(-1).index_select(0, self.out_index)
        std, mean = m.output_std.float(), m.output_mean.float()
        self.scale = (std * dt).clone()  # rate = (y + b) * std + mean; delta = rate * dt
        self.offset = ((out_b * std + mean) * dt).clone()
        self.q_index, self.qd_index = m.q_index.clone(), m.qd_index.clone()
        self.task = []  # (slice of the group, slice of the gyro, midpoint?) per walking integrator
        for integ in m.integrators:
            self.task.append(
                (
                    m.layout.slices[integ.group],
                    m.layout.slices[integ.gyro],
                    integ.scheme == "midpoint",
                )
            )
        self.layout = m.layout
        self.activation = net.activation_name
        self._watched = list(m.parameters()) + list(m.buffers())
        self._key = self._weights_key()

    def _weights_key(self) -> tuple:
        return tuple((t.data_ptr(), t._version) for t in self._watched)

    def params(self) -> tuple:
        """The prepared tensors and static sizes `_step_core` takes (the same for every
        model of one architecture, so compiled code is shared and not re-guarded per object);
        refreshed first if the model's weights changed since the last copy (by storage and
        in-place version counter: `p.data.copy_()`, `Adam(fused=True)` and
        `load_state_dict(assign=True)` are not seen; call `refresh()` after those)."""
        if self._weights_key() != self._key:
            self.refresh()
        return (
            self.in_mean,
            self.in_std,
            self.w0,
            self.b0,
            tuple(w for w, _ in self.hidden),
            tuple(b for _, b in self.hidden),
            self.out_w,
            self.out_index,
            self.scale,
            self.offset,
            self.q_index,
            self.qd_index,
            self.dt,
            self.p,
            self.groups,
            self.h0,
            self.width,
            tuple((g.start, g.stop, y.start, y.stop, mid) for g, y, mid in self.task),
            self.activation,
        )

    def __call__(
        self, obs: torch.Tensor, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        out = self._fn(obs, actions, *self.params())
        return out, self.reward_fn(self.layout.unflatten(out))

    def _compiled(self) -> Callable:
        # CUDA: "reduce-overhead" replays the step as a CUDA graph (untested here: no GPU)
        mode = "reduce-overhead" if self.in_mean.device.type == "cuda" else None
        fn = compile_with_fallback(_step_core, mode, "the eager fused step")
        self.compiled = fn is not _step_core
        return fn


class CompiledModelStep:
    """`model.step(obs, actions)` (the mean step) under torch.compile, in `precision`
    (bf16: under autocast, the output in fp32), for the structured models `FusedStep` does
    not take. ant-gttp at S 250, 1 thread: 2.1-2.9x over the eager bf16 step
    (`benchmarks/models.py --gttp`, under load). The parameters are graph inputs, so the
    compiled step reads the current weights at every call: learner updates need no refresh."""

    def __init__(self, model: StructuredDynamics, precision: str = "fp32"):
        if not isinstance(model, StructuredDynamics):
            raise ValueError(
                "CompiledModelStep needs a single StructuredDynamics (ensembles stay eager)"
            )
        if precision not in ("fp32", "bf16"):
            raise ValueError(
                f"CompiledModelStep precision must be fp32 or bf16 (resolve auto first), not {precision!r}"
            )
        self.model, self.bf16 = model, precision == "bf16"
        self._fn = compile_with_fallback(_model_step_core, None, "the eager model step")
        self.compiled = self._fn is not _model_step_core

    def __call__(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return self._fn(self.model, obs, actions, self.bf16)


def _model_step_core(
    model: StructuredDynamics, obs: torch.Tensor, actions: torch.Tensor, bf16: bool
) -> torch.Tensor:
    """The model's mean step (fp32 out), under bf16 autocast when `bf16`."""
    if bf16:
        with torch.autocast(obs.device.type, dtype=torch.bfloat16):
            return model.step(obs, actions).float()
    return model.step(obs, actions)


_COMPILED: dict[
    tuple, Callable
] = {}  # one compiled function per (core, mode) per process (a graph per shape/dtype)


def compile_with_fallback(core: Callable, mode: str | None, eager_name: str) -> Callable:
    """`core` under torch.compile (shared per process), falling back to `core` itself with a
    warning where compiling is unavailable or fails (e.g. no C++ compiler): planning or
    training goes on. Used by the fused step, the fused plan step, `CompiledModelStep` and
    the compiled multi-step loss (`train-model --compile`, the MPC model learner)."""
    try:
        if (core, mode) not in _COMPILED:
            import torch._dynamo

            config = torch._dynamo.config
            config.recompile_limit = max(config.recompile_limit, RECOMPILE_LIMIT)
            _COMPILED[core, mode] = torch_compile(core, dynamic=False, mode=mode)
        fn = _COMPILED[core, mode]
    except Exception as exc:  # no compiler backend on this platform
        warnings.warn(f"torch.compile unavailable ({exc}); using {eager_name}")
        return core
    state = {"failed": False}

    def call(*args):
        if not state["failed"]:
            try:
                return fn(*args)
            except Exception as exc:
                state["failed"] = True
                warnings.warn(
                    f"torch.compile failed ({type(exc).__name__}: {exc}); using {eager_name}"
                )
        return core(*args)

    return call


# Graphs of `_step_core` per process: one per (batch shape, dtype). Dynamo's default of 8 was
# reached by one benchmark process (S 250 and 2000, SMC and CEM, fp32 and bf16), after which
# the step ran eager with only a log line (CEM bf16+compile at S 2000 H 30: 1164 ms, eager speed).
RECOMPILE_LIMIT = 64


def _bias_act(y: torch.Tensor, b: torch.Tensor, act) -> torch.Tensor:
    """act(y + b) in fp32, back in y's dtype (traced code: one generated loop)."""
    return act(y.float() + b.float()).to(y.dtype)


def _step_core(
    obs,
    actions,
    in_mean,
    in_std,
    w0,
    b0,
    hidden_w,
    hidden_b,
    out_w,
    out_index,
    scale,
    offset,
    q_index,
    qd_index,
    dt: float,
    p: int,
    groups: int,
    h0: int,
    width: int,
    task: tuple,
    activation: str = "elu",
) -> torch.Tensor:
    """Next flat observation [B, D] (fp32) of the prepared model; no reward (a cheap eager op).
    `activation` (a name: a constant of the compiled graph) is the model's (`GroupMLP.activation_name`)."""
    from mbrl_tools.models.integration import rotate_by_rate_inverse

    batch = obs.shape[0]
    act = activation_fn(activation)
    proprio = obs[:, :p]
    x = (torch.cat([proprio, actions], dim=1) - in_mean) / in_std
    if torch.compiler.is_compiling():
        # traced: bias + activation (in fp32) + cast become one loop after each library matmul,
        # and the first one writes the [G, B, h0] layout the bmm reads contiguously
        h = _bias_act(torch.mm(x.to(w0.dtype), w0), b0, act)
        h = h.view(batch, groups, h0).transpose(0, 1).contiguous()
        for w, b in zip(hidden_w, hidden_b):
            h = _bias_act(torch.bmm(h, w), b, act)
        y = torch.bmm(h, out_w).transpose(0, 1).reshape(batch, groups * width)
    else:
        h = act(torch.addmm(b0, x.to(w0.dtype), w0))
        h = h.view(batch, groups, h0).transpose(0, 1)  # [G, B, h0], no copy
        for w, b in zip(
            hidden_w, hidden_b
        ):  # bmm + bias: bf16 baddbmm measured ~1.5x slower than bmm
            h = act(torch.bmm(h, w).add_(b))
        y = torch.bmm(h, out_w).transpose(0, 1).reshape(batch, groups * width)
    y = y.index_select(1, out_index).float()
    nxt = proprio + (y * scale + offset)
    nxt = nxt.index_add(1, q_index, nxt[:, qd_index] * dt)
    parts = [nxt]
    for g0, g1, y0, y1, midpoint in task:
        rate = nxt[:, y0:y1]
        if midpoint:
            rate = 0.5 * (obs[:, y0:y1] + rate)
        parts.append(rotate_by_rate_inverse(obs[:, g0:g1], rate, dt))
    return torch.cat(parts, dim=1) if len(parts) > 1 else nxt
