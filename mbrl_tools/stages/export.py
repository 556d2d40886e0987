"""`mbrl export`: a Gaussian policy as a self-contained TorchScript module or ONNX graph.

The exported function takes one flat float32 `observation` [B, D]: the policy's groups
concatenated in its own order (the layout below) and returns `mean` and `std` [B, nu]
(mean = centre + half_range · tanh(x), std = softplus(y) + 1e-4, exactly the torch
policy); with `sample=True` it also takes `noise` [B, nu] (standard normal) and returns
`sample` = mean + std · noise, unclipped. Actions must be clipped to the bounds by the
caller, as the environment expects actions inside them.

Beside the file, `F.json` holds the observation layout (group order, shapes, offsets),
the action bounds, the input/output names and the verification: the exported file is
loaded back (torch.jit.load / onnxruntime) and compared with the torch policy on random
observations; the maximum absolute difference is recorded and more than 1e-4 refuses.

ONNX uses torch's TorchScript-based exporter (`dynamo=False`): it needs only the `onnx`
package and takes well under a second, where the torch.export-based default needs
`onnxscript` and took about ten seconds here for the same two-layer MLP.
"""

from __future__ import annotations

import copy
import os
import warnings
from pathlib import Path
from typing import Any, Optional

import numpy as np
import torch
from torch import nn

from mbrl_tools.core.artifacts import make_metadata, parent_record
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.policies.gaussian import MIN_STD, GaussianPolicy
from mbrl_tools.core.outputs import check_not_inputs, require, sidecar_path, write_sidecar, writing
from mbrl_tools.policies.files import load_gaussian

FORMATS = ("torchscript", "onnx")
TOLERANCE = 1e-4
ONNX_OPSET = 17


class _MeanStd(nn.Module):
    def __init__(self, policy: GaussianPolicy):
        super().__init__()
        self.torso = copy.deepcopy(policy.torso)
        self.head = copy.deepcopy(policy.head)
        self.register_buffer("center", policy.center.clone())
        self.register_buffer("half_range", policy.half_range.clone())
        self.min_std = float(MIN_STD)

    def mean_std(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.head(self.torso(observation))
        loc, scale = out.chunk(2, dim=-1)
        return self.center + self.half_range * torch.tanh(loc), nn.functional.softplus(
            scale
        ) + self.min_std

    def forward(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.mean_std(observation)


class _Sampler(_MeanStd):
    def forward(
        self,
        observation: torch.Tensor,  # type: ignore[override]
        noise: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        mean, std = self.mean_std(observation)
        return mean, std, mean + std * noise


def observation_layout(policy: GaussianPolicy) -> dict[str, Any]:
    """Group order, shapes, sizes and offsets of the flat observation; action bounds."""
    groups, offset = [], 0
    for name in policy.groups:
        group = policy.spec.group(name)
        groups.append(
            {
                "name": name,
                "shape": list(group.shape),
                "size": group.size,
                "offset": offset,
                "proprioceptive": group.proprioceptive,
            }
        )
        offset += group.size
    spec = policy.spec
    return {
        "observation_size": offset,
        "groups": groups,
        "action_size": spec.action_size,
        "action_minimum": list(spec.action_minimum),
        "action_maximum": list(spec.action_maximum),
        "control_dt": spec.control_dt,
        "task": spec.name,
        "embodiment": spec.embodiment,
    }


def _split(policy: GaussianPolicy, flat: torch.Tensor) -> dict[str, torch.Tensor]:
    out, offset = {}, 0
    for name in policy.groups:
        group = policy.spec.group(name)
        out[name] = flat[:, offset : offset + group.size].reshape(-1, *group.shape)
        offset += group.size
    return out


def _reference(
    policy: GaussianPolicy, obs: np.ndarray, noise: np.ndarray, sample: bool
) -> list[np.ndarray]:
    with torch.no_grad():
        mean, std = policy(_split(policy, torch.from_numpy(obs)))
    outs = [mean.numpy(), std.numpy()]
    if sample:
        outs.append((mean + std * torch.from_numpy(noise)).numpy())
    return outs


def _max_diff(got: list[np.ndarray], want: list[np.ndarray], names: list[str]) -> dict[str, float]:
    return {
        n: float(np.max(np.abs(np.asarray(g, dtype=np.float64) - w)))
        for n, g, w in zip(names, got, want)
    }


def export_policy(
    checkpoint: str | Path,
    fmt: str,
    out: str | Path,
    *,
    sample: bool = False,
    checks: int = 100,
    seed: int = 0,
) -> dict[str, Any]:
    """Export, load back, compare with torch on `checks` random observations; write F.json."""
    if fmt not in FORMATS:
        raise MbrlError(f"unknown --format {fmt!r}; choose {' or '.join(FORMATS)}")
    if checks < 1:
        raise MbrlError(f"--checks must be at least 1, got {checks}")
    if fmt == "onnx":
        require("onnx", "export", "--format onnx")
        require("onnxruntime", "export", "--format onnx")
    given = Path(checkpoint)  # a run directory stands for its policy.pt
    given = given / "policy.pt" if given.is_dir() else given
    check_not_inputs(
        {"--out": [out, sidecar_path(out)]}, {"--policy": [given, sidecar_path(given)]}
    )
    policy, meta, path = load_gaussian(checkpoint)
    policy = policy.float().cpu().eval()
    layout = observation_layout(policy)
    module = (_Sampler if sample else _MeanStd)(policy).eval()
    inputs = ["observation"] + (["noise"] if sample else [])
    outputs = ["mean", "std"] + (["sample"] if sample else [])
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(checks, layout["observation_size"])).astype(np.float32)
    noise = rng.normal(size=(checks, layout["action_size"])).astype(np.float32)
    want = _reference(policy, obs, noise, sample)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    example = (torch.from_numpy(obs),) + ((torch.from_numpy(noise),) if sample else ())
    try:
        with writing(out):  # a full disk: one line, no .tmp left (the finally)
            if fmt == "torchscript":
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    with open(
                        tmp, "wb"
                    ) as fh:  # a file object: a full disk is Python's OSError(ENOSPC)
                        torch.jit.save(torch.jit.script(module), fh)
                    loaded = torch.jit.load(str(tmp))
                with torch.no_grad():
                    got = [t.numpy() for t in loaded(*example)]
                runtime = f"torch.jit.load (torch {torch.__version__})"
            else:
                import onnx
                import onnxruntime

                axes = {name: {0: "batch"} for name in inputs + outputs}
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    torch.onnx.export(
                        module,
                        example,
                        str(tmp),
                        dynamo=False,
                        input_names=inputs,
                        output_names=outputs,
                        dynamic_axes=axes,
                        opset_version=ONNX_OPSET,
                    )
                onnx.checker.check_model(onnx.load(str(tmp)))
                session = onnxruntime.InferenceSession(str(tmp), providers=["CPUExecutionProvider"])
                feed = {"observation": obs, **({"noise": noise} if sample else {})}
                got = session.run(outputs, feed)
                runtime = f"onnxruntime {onnxruntime.__version__}"
            diffs = _max_diff(got, want, outputs)
            worst = max(diffs.values())
            if not worst <= TOLERANCE:  # NaN fails too
                raise MbrlError(
                    f"exported {fmt} policy differs from torch by {worst:.3g} (> {TOLERANCE:g}) "
                    f"on {checks} random observations"
                )
            os.replace(tmp, out)
    finally:
        if tmp.exists():
            tmp.unlink()
    verification = {
        "observations": checks,
        "seed": seed,
        "runtime": runtime,
        "max_abs_diff": diffs,
        "tolerance": TOLERANCE,
    }
    metadata = make_metadata(
        "exported policy",
        meta.get("task", layout["task"]),
        policy.spec.to_json(),
        parents=[parent_record(path, str(meta.get("kind", "checkpoint")))],
        file=str(out),
        format=fmt,
        opset=ONNX_OPSET if fmt == "onnx" else None,
        inputs=inputs,
        outputs=outputs,
        layout=layout,
        policy=policy.config(),
        source_kind=meta.get("kind"),
        verification=verification,
        note="observation: the groups concatenated in layout order (float32); actions: clip to the bounds",
    )
    write_sidecar(out, metadata)
    return metadata


def flatten_observation(
    layout: dict[str, Any], observation: dict[str, np.ndarray], dtype: Optional[type] = np.float32
) -> np.ndarray:
    """A dict of groups -> the flat [D] vector an exported policy takes."""
    return np.concatenate(
        [np.asarray(observation[g["name"]], dtype=dtype).reshape(-1) for g in layout["groups"]]
    )
