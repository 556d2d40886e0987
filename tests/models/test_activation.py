"""The dynamics model's activation as an option (`train-model --activation`): the same values
through the eager, separate, fused (fp32/bf16) and compiled steps; checkpoints without the
key load as ELU; unknown names are refused in one line."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mbrl_tools.core.activations import (
    ACTIVATIONS,
    activation_fn,
    activation_module,
    check_activation,
)
from mbrl_tools.core.artifacts import load_checkpoint, save_checkpoint
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.envs.registry import make_task
from mbrl_tools.models.dynamics import StructuredDynamics
from mbrl_tools.models.dynamics_learner import TrainConfig
from mbrl_tools.models.fused_step import FusedStep
from mbrl_tools.envs.registry import observation_reward
from mbrl_tools.models.loading import build_model, load_model
from mbrl_tools.models.normalizer import Normalizer

SPEC = make_task("ant-walk-forward").spec


def _model(activation: str, hidden=(32, 32)) -> StructuredDynamics:
    p, nu, d = SPEC.proprio_size, SPEC.action_size, SPEC.proprio_size + 3
    rng = np.random.default_rng(0)
    norm = Normalizer(
        rng.normal(size=p + nu).astype(np.float32),
        np.ones(p + nu, np.float32),
        np.zeros(p, np.float32),
        np.ones(p, np.float32),
        np.ones(d, np.float32),
    )
    torch.manual_seed(0)  # the same weights for every activation
    return StructuredDynamics(SPEC, norm, hidden, activation=activation).eval()


def _inputs(s: int = 64):
    gen = torch.Generator().manual_seed(1)
    obs = (
        torch.randn(s, SPEC.proprio_size + 3, generator=gen) * 2
    )  # spread: both signs at every unit
    obs[:, -3:] = torch.nn.functional.normalize(obs[:, -3:], dim=-1)
    return obs, torch.rand(s, SPEC.action_size, generator=gen) * 2 - 1


@pytest.mark.parametrize("name", ACTIVATIONS)
def test_the_prepared_function_equals_the_module(name):
    x = torch.randn(64, 96, generator=torch.Generator().manual_seed(0)) * 3
    torch.testing.assert_close(
        activation_fn(name)(x.clone()), activation_module(name)(x), rtol=0, atol=1e-6
    )


@pytest.mark.parametrize("name", ACTIVATIONS)
def test_every_path_of_a_model_uses_its_activation(name):
    model = _model(name)
    obs, act = _inputs()
    with torch.no_grad():
        ref = model.step(obs, act)
        separate = model.net.separate()
        x = (torch.cat([obs[:, : SPEC.proprio_size], act], 1) - model.input_mean) / model.input_std
        torch.testing.assert_close(separate(x), model.net(x), rtol=0, atol=1e-5)
        fused, _ = FusedStep(model, observation_reward(SPEC), "fp32")(obs, act)
        torch.testing.assert_close(fused, ref, rtol=0, atol=1e-5)
        bf16, _ = FusedStep(model, observation_reward(SPEC), "bf16")(obs, act)
        assert (
            bf16 - ref
        ).abs().max() < 0.05  # bf16 rounding of the activations, not another function
    assert model.architecture()["activation"] == name
    if name != "elu":  # the option takes effect: the same weights under ELU step elsewhere
        with torch.no_grad():
            assert (model.step(obs, act) - _model("elu").step(obs, act)).abs().max() > 1e-3


def test_the_compiled_fused_step_uses_the_activation():
    model = _model("silu")
    obs, act = _inputs()
    with torch.no_grad():
        compiled = FusedStep(model, observation_reward(SPEC), "fp32", compile=True)
        out, _ = compiled(obs, act)
        torch.testing.assert_close(out, model.step(obs, act), rtol=0, atol=1e-5)
    assert compiled.compiled


def test_unknown_activations_are_refused_in_one_line():
    with pytest.raises(
        MbrlError, match=r"activation must be one of elu, silu, relu, gelu, tanh, got 'swish'"
    ):
        check_activation("swish")
    with pytest.raises(MbrlError, match="activation must be one of"):
        TrainConfig(activation="swish")
    with pytest.raises(MbrlError, match="activation must be one of"):
        _model("Swish")
    assert (
        TrainConfig().activation == "silu"
        and TrainConfig(activation="relu").architecture()["activation"] == "relu"
    )


def test_checkpoints_record_the_activation_and_old_ones_load_as_elu(tmp_path):
    model = _model("relu")
    arch = model.architecture()
    assert (
        build_model(SPEC, Normalizer.from_json(_norm_json(model)), arch).net.activation_name
        == "relu"
    )
    old = dict(arch)
    del old["activation"]  # a checkpoint made before the option
    assert (
        build_model(SPEC, Normalizer.from_json(_norm_json(model)), old).net.activation_name == "elu"
    )
    blob = load_checkpoint("checkpoints/ant-walk/model.pt", "dynamics-model")
    blob["metadata"]["architecture"].pop("activation", None)
    save_checkpoint(tmp_path / "old.pt", blob["metadata"], blob["state"])
    loaded, meta = load_model(tmp_path / "old.pt", SPEC)
    assert loaded.net.activation_name == "elu" and loaded.architecture()["activation"] == "elu"
    blob["metadata"]["architecture"]["activation"] = (
        "swish"  # a damaged (or future) checkpoint: one line
    )
    save_checkpoint(tmp_path / "bad.pt", blob["metadata"], blob["state"])
    with pytest.raises(MbrlError, match="activation must be one of"):
        load_model(tmp_path / "bad.pt", SPEC)


def _norm_json(model: StructuredDynamics) -> dict:
    return {
        k: getattr(model, k).tolist()
        for k in ("input_mean", "input_std", "output_mean", "output_std", "loss_std")
    }
