"""The fused learned-model step against the eager one, and the bf16-vs-fp32 bound."""

import pytest
import torch

from mbrl_tools.envs.registry import make_task
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.models.fused_step import FusedStep, supports
from mbrl_tools.models.learned import LearnedModel
from mbrl_tools.agents.policy_specs import PlannerSpec
from mbrl_tools.core.precision import resolve_precision
from trajectories import walking_like_start

CKPT = "checkpoints/ant-walk/model.pt"


@pytest.fixture(scope="module")
def setup():
    task = make_task("ant-walk-forward")
    env, timestep = walking_like_start(task)
    model = LearnedModel(CKPT, task.spec)
    state = model.start(env, timestep.observation, 250)
    actions = (
        torch.rand(10, 250, task.spec.action_size, generator=torch.Generator().manual_seed(0)) * 2
        - 1
    )
    return task, model, state, actions


def _rollout(step, state, actions):
    rewards = []
    for a in actions:
        transition = step(state, a)
        state = transition.state
        rewards.append(transition.reward)
    return state.observation, torch.stack(rewards)


def test_fp32_fused_step_matches_the_eager_step(setup):
    _, model, state, actions = setup
    fused = FusedStep(model.net, model.reward_fn, "fp32")
    nxt, reward = fused(state.observation, actions[0])
    ref = model.step(state, actions[0])
    torch.testing.assert_close(nxt, ref.state.observation, rtol=0, atol=1e-5)
    torch.testing.assert_close(reward, ref.reward, rtol=0, atol=1e-5)


def test_bf16_rollout_stays_close_to_fp32_on_the_shipped_model(setup):
    task, model, state, actions = setup
    bf16 = LearnedModel(CKPT, task.spec, precision="bf16")
    assert bf16._fused is not None and bf16._fused.dtype == torch.bfloat16
    obs32, rew32 = _rollout(model.step, state, actions)
    obs16, rew16 = _rollout(bf16.step, state, actions)
    assert obs16.dtype == torch.float32 and rew16.dtype == torch.float32
    # measured on the shipped checkpoint (table1-round3, the second DAgger refit): max |d state|
    # 0.199 over 250 particles (mean |d| 0.010, mean |state| ~0.4), max |d reward| 0.0154, mean
    # |d 10-step return| 0.016 (10-step returns here about -2); round 2's model gave 0.149, 0.0053,
    # 0.0067 and 0.0096, the one before it (15.5k transitions, smoother) 0.039, 0.0043 and 0.0071:
    # a sharper model amplifies bf16's rounding over the 10 open-loop steps. A wrong scale or cast
    # in the bf16 path is off by O(1).
    assert (obs16 - obs32).abs().max() < 0.3
    assert (obs16 - obs32).abs().mean() < 0.02
    assert (rew16 - rew32).abs().max() < 0.03
    assert (rew16.sum(0) - rew32.sum(0)).abs().mean() < 0.05  # 10-step returns, mean over particles


def test_default_precision_is_the_exact_eager_path(setup):
    task, model, state, actions = setup
    assert model.precision == "fp32" and model._fused is None
    again = LearnedModel(CKPT, task.spec, precision="fp32")
    a, b = _rollout(model.step, state, actions), _rollout(again.step, state, actions)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])


@pytest.mark.parametrize(
    "flags, warns",
    [
        ({"avx2"}, True),
        ({"avx2", "avx512f"}, True),
        ({"avx512f", "avx512_bf16"}, False),
        ({"amx_bf16"}, False),
    ],
)
def test_bf16_on_a_cpu_without_native_bf16_is_warned_about(monkeypatch, tmp_path, flags, warns):
    """bf16 matmuls are emulated without AMX-BF16 / AVX512-BF16 (55x slower than fp32 on an
    AVX2 EPYC): asking for bf16 there gets a one-line warning; fp32 and CUDA never do."""
    from mbrl_tools.core import precision

    # `auto` is decided once per machine: start from no decision (this process's memo and the
    # cache may hold one an earlier test measured on the real, loaded CPU)
    monkeypatch.setenv("MBRL_TOOLS_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(precision, "_DECISIONS", {})

    monkeypatch.setattr(precision, "cpu_flags", lambda: frozenset(flags))
    monkeypatch.setattr(
        precision,
        "measure_rates",
        lambda dtypes=("fp32", "bf16"), **_: {"fp32": 70.0, "bf16": 140.0},
    )
    message = precision.bf16_warning("bf16", "cpu")
    assert (message is not None) == warns
    if warns:
        assert "\n" not in message and "fp32" in message and message.startswith("warning:")
    assert precision.bf16_warning("fp32", "cpu") is None
    assert precision.bf16_warning("bf16", "cuda") is None
    assert precision.resolve_precision("auto", "cpu") == (
        "fp32" if warns else "bf16"
    )  # bf16 2x faster, if native


def test_precision_is_validated_and_auto_resolves():
    assert resolve_precision("auto") in ("fp32", "bf16")
    assert resolve_precision("fp32") == "fp32"
    with pytest.raises(MbrlError, match="precision must be one of"):
        resolve_precision("fp16")
    with pytest.raises(MbrlError, match="planner precision"):
        PlannerSpec.parse("smc,precision=fp8")
    spec = PlannerSpec.parse("smc,precision=bf16")
    assert spec.precision == "bf16" and "precision=bf16" in str(spec)
    assert "precision" not in str(PlannerSpec.parse("smc"))  # the default (auto) is not written
    assert PlannerSpec.parse("smc").precision == "auto"
    fp32 = str(PlannerSpec.parse("smc,precision=fp32"))
    assert (
        "precision=fp32" in fp32
        and PlannerSpec.parse(fp32.removeprefix("planner:")).precision == "fp32"
    )


def test_fused_step_refuses_unsupported_models(setup):
    task, model, _, _ = setup
    from mbrl_tools.models.ensemble import Ensemble

    assert supports(model.net)
    ensemble = Ensemble(task.spec, _normalizer(model.net), 2, (16, 16))
    assert not supports(ensemble)
    with pytest.raises(ValueError):
        FusedStep(ensemble, model.reward_fn)


def _normalizer(net):
    from mbrl_tools.models.normalizer import Normalizer

    return Normalizer(
        *(
            getattr(net, n).numpy()
            for n in ("input_mean", "input_std", "output_mean", "output_std", "loss_std")
        )
    )


@pytest.mark.slow  # torch.compile warms up for 10-40 s on these machines
def test_compiled_fused_step_matches_eager_fused_step(setup):
    _, model, state, actions = setup
    eager = FusedStep(model.net, model.reward_fn, "fp32")
    compiled = FusedStep(model.net, model.reward_fn, "fp32", compile=True)
    for got, want in zip(
        compiled(state.observation, actions[0]), eager(state.observation, actions[0])
    ):
        torch.testing.assert_close(got, want, rtol=0, atol=1e-5)


def test_the_compiled_step_may_keep_a_graph_per_shape_and_dtype_of_a_sweep(setup):
    """Dynamo's default of 8 graphs per function ran a benchmark's later rows eagerly."""
    import torch._dynamo

    from mbrl_tools.models.fused_step import RECOMPILE_LIMIT

    _, model, _, _ = setup
    FusedStep(
        model.net, model.reward_fn, "bf16", compile=True
    )  # compiles lazily, on its first call
    assert torch._dynamo.config.recompile_limit >= RECOMPILE_LIMIT >= 32


def test_plan_eval_records_the_resolved_precision(mbrl, tmp_path):
    import json

    out = tmp_path / "r.json"
    code, _, err = mbrl(
        "plan-eval",
        "--task",
        "ant-walk-forward",
        "--model",
        CKPT,
        "--samples",
        "16",
        "--horizon",
        "3",
        "--episodes",
        "1",
        "--episode-steps",
        "3",
        "--precision",
        "auto",
        "--out",
        out,
    )
    assert code == 0, err
    row = json.loads(out.read_text())["rows"][0]
    assert (
        row["precision"] == "auto" and "precision=" not in row["policy_spec"]
    )  # auto: the spec default
    assert row["per_episode"][0]["precision"] == resolve_precision("auto")
    assert f"learned-model precision: {resolve_precision('auto')}" in err


@pytest.fixture(scope="module")
def gttp_model():
    """An untrained ant-gttp model (kinematics model and GTTP integrators: not FusedStep's)."""
    from mbrl_tools.agents.mpc.model_learning import placeholder_normalizer
    from mbrl_tools.models.loading import build_model
    from mbrl_tools.models.structure import ObsLayout

    spec = make_task("ant-gttp").spec
    layout = ObsLayout.from_spec(spec)
    arch = {
        "class": "StructuredDynamics",
        "hidden": [32, 32],
        "stochastic": False,
        "integration_scheme": "midpoint",
        "kinematics_hidden": [32],
    }
    torch.manual_seed(0)
    net = build_model(spec, placeholder_normalizer(layout, spec.action_size), arch).eval()
    g = torch.Generator().manual_seed(1)
    obs = torch.randn(16, layout.size, generator=g) * 0.3
    actions = torch.rand(16, spec.action_size, generator=g) * 2 - 1
    return spec, net, obs, actions


def _eager_next(net, obs, actions, precision):
    from mbrl_tools.core.precision import autocast

    with torch.no_grad(), autocast(precision):
        return net.step(obs, actions).float()


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_compile_on_a_gttp_model_steps_through_the_compiled_model_step(
    gttp_model, monkeypatch, precision
):
    """LearnedModel(compile=True) on a model FusedStep does not take: its own step, compiled
    (torch.compile stubbed to the identity here: the routing and the arithmetic, not inductor)."""
    from mbrl_tools.models import fused_step
    from mbrl_tools.models.learned import LearnedState

    spec, net, obs, actions = gttp_model
    assert not supports(net)
    monkeypatch.setattr(fused_step, "_COMPILED", {})
    monkeypatch.setattr(torch, "compile", lambda fn, **kw: fn)
    model = LearnedModel(net, spec, precision=precision, compile=True)
    assert model.fused is None and isinstance(model._compiled, fused_step.CompiledModelStep)
    assert model._compiled.compiled
    transition = model.step(LearnedState(obs, None), actions)
    want = _eager_next(net, obs, actions, precision)
    torch.testing.assert_close(transition.state.observation, want, rtol=0, atol=0)
    assert transition.reward.dtype == torch.float32 and transition.reward.shape == (16,)
    # without compile the fp32 model keeps the exact eager path
    assert LearnedModel(net, spec, precision=precision)._compiled is None


def test_compiled_model_step_falls_back_to_the_eager_step_with_a_warning(gttp_model, monkeypatch):
    from mbrl_tools.models import fused_step

    _, net, obs, actions = gttp_model

    def broken(*args):
        raise RuntimeError("no C++ compiler")

    monkeypatch.setattr(fused_step, "_COMPILED", {})
    monkeypatch.setattr(torch, "compile", lambda fn, **kw: broken)
    step = fused_step.CompiledModelStep(net, "fp32")
    with pytest.warns(
        UserWarning, match="torch.compile failed .*no C\\+\\+ compiler.*eager model step"
    ):
        got = step(obs, actions)
    torch.testing.assert_close(got, _eager_next(net, obs, actions, "fp32"), rtol=0, atol=0)
    with pytest.raises(ValueError, match="single StructuredDynamics"):
        fused_step.CompiledModelStep(torch.nn.Linear(2, 2))


@pytest.mark.slow  # torch.compile warms up for 10-60 s on these machines
def test_compiled_gttp_step_matches_eager_and_reads_new_weights(gttp_model):
    from mbrl_tools.models.fused_step import CompiledModelStep

    spec, net, obs, actions = gttp_model
    step = CompiledModelStep(net, "fp32")
    with torch.no_grad():
        torch.testing.assert_close(
            step(obs, actions), _eager_next(net, obs, actions, "fp32"), rtol=1e-4, atol=1e-4
        )
        for p in net.parameters():  # a learner update: the compiled graph reads the new weights
            p.mul_(1.1)
        torch.testing.assert_close(
            step(obs, actions), _eager_next(net, obs, actions, "fp32"), rtol=1e-4, atol=1e-4
        )
