"""The planners' registry: every registered planner is built, acts, serialises and is listed;
a malformed entry is refused when the registry is read. New planners are tested here without
editing this file."""

from __future__ import annotations

import pickle
from dataclasses import dataclass, fields

import numpy as np
import pytest

from mbrl_tools.planners import make_planner, registry
from mbrl_tools.planners.config import PARAMETERS, PlannerConfig, table_parameters
from mbrl_tools.planners.params import PlannerParams, SampledParams, param
from mbrl_tools.planners.registry import PlannerEntry
from test_planners import PROPOSAL, PointMass, obs

NAMES = registry.names()


def test_the_four_planners_and_the_proposal_alone_are_registered_in_rank_order():
    assert NAMES == ("smc", "cem", "mppi", "random-shooting", "none")
    assert registry.names(uses_model=True) == ("smc", "cem", "mppi", "random-shooting")
    assert registry.names(uses_model=False) == ("none",)


@pytest.mark.parametrize("name", NAMES)
def test_every_planner_builds_from_its_config_and_acts_within_the_bounds(name):
    config = PlannerConfig(name, samples=16, horizon=3)
    planner = make_planner(PROPOSAL, config)
    assert isinstance(planner.__class__, type) and hasattr(planner, "reset")
    own = config.own()
    assert isinstance(own, registry.entry(name).config) and own.keys() == config.keys()
    planner.reset()
    action, info = planner.act(PointMass(), None, obs(0.0, 0.0), 3)
    assert action.shape == (1,) and np.isfinite(action).all() and -1 <= action[0] <= 1
    assert info["plan_ms"] >= 0 and not info["fallback"]
    if registry.entry(name).uses_model:
        assert hasattr(planner, "value")  # the MPC actor gives it the critic's value


@pytest.mark.parametrize("name", NAMES)
def test_every_planner_round_trips_through_a_spec_string_and_renders_in_a_table(name):
    from mbrl_tools.agents.policy_specs import PlannerSpec

    spec = PlannerSpec.parse(name).with_(samples=12, horizon=2)
    again = PlannerSpec.parse(str(spec).partition(":")[2])
    assert (
        str(again) == str(spec) and again.config.own() == spec.config.own()
    )  # all that the planner reads
    parts = table_parameters(spec.config)
    assert len(parts) == len(spec.config.keys()) and all(p for p in parts)
    if registry.entry(name).uses_model:
        assert parts[:2] == ["S=12", "H=2"]


def test_the_flat_config_has_every_registered_parameter_once():
    declared = {f.name for e in registry.entries() for f in fields(e.config)}
    assert set(PARAMETERS) == declared | {"planner"} and len(PARAMETERS) == len(set(PARAMETERS))
    config = PlannerConfig("cem", samples=8, horizon=2, discount=1)
    assert (
        isinstance(config.discount, float) and pickle.loads(pickle.dumps(config)) == config
    )  # actors get it


def test_every_planner_parameter_has_a_plan_eval_option(mbrl):
    code, out, _ = mbrl("plan-eval", "--help")
    text = " ".join(out.replace("│", " ").split())
    assert code == 0
    for name in PARAMETERS[1:]:
        assert "--" + name.replace("_", "-") in text, name
    for name in NAMES:
        assert name in text


def test_an_unknown_planner_is_refused_in_one_line_listing_them():
    from mbrl_tools.core.errors import MbrlError

    with pytest.raises(
        MbrlError, match="planner must be one of smc, cem, mppi, random-shooting, none, got 'pets'"
    ):
        PlannerConfig("pets")


def _entry(name: str, config: type, **kw) -> PlannerEntry:
    return PlannerEntry(
        name=name, title=name, config=config, build=lambda p, c, v: None, rank=50, **kw
    )


def test_malformed_entries_are_refused():
    @dataclass(frozen=True)
    class NoSymbol(SampledParams):
        depth: int = param(3)

    @dataclass(frozen=True)
    class OtherDefault(SampledParams):
        pass

    @dataclass(frozen=True)
    class NoChoices(PlannerParams):
        mode: str = param("a")

    @dataclass(frozen=True)
    class LongerHorizon(SampledParams):
        horizon: int = param(30, "H")

    cases = [
        ([_entry("x", NoSymbol)], "depth has no table symbol"),
        ([_entry("x", OtherDefault), _entry("x", OtherDefault)], "the same name"),
        ([_entry("x", NoChoices)], "lists no choices"),
        (
            [_entry("x", OtherDefault), _entry("y", LongerHorizon)],
            "parameter horizon: default 30 in y",
        ),
        ([_entry("x", OtherDefault, temperature="tau")], "temperature names no parameter"),
        ([_entry("x", OtherDefault, task_temperature=True)], "task_temperature set but it names"),
    ]
    for found, message in cases:
        with pytest.raises(TypeError, match=message):
            registry._checked(found)


def test_the_default_planner_and_which_temperature_defaults_to_the_tasks():
    assert registry.DEFAULT_PLANNER in registry.names(uses_model=True)
    # SMC's τ is the task's (the paper's 0.1 on the Ant walking tasks, 0.01 elsewhere);
    # every other planner keeps its config's own default
    assert registry.default_temperature("smc", "ant-walk-forward") == 0.1
    assert registry.default_temperature("smc", "op3-gttp") == 0.01
    for name in registry.names():
        if name != "smc":
            assert registry.default_temperature(name, "ant-walk-forward") is None, name


def _planner_name_uses(path, names):
    """Lines of `path` that compare with a planner's name or take one as a default value."""
    import ast

    def is_name(node):
        return isinstance(node, ast.Constant) and node.value in names

    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        used = (
            (isinstance(node, ast.Compare) and any(map(is_name, [node.left, *node.comparators])))
            or (isinstance(node, ast.AnnAssign) and node.value is not None and is_name(node.value))
            or (
                isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
                and any(map(is_name, [*node.args.defaults, *node.args.kw_defaults]))
            )
            or (
                isinstance(node, ast.Call)
                and getattr(node.func, "id", None) == "getattr"
                and len(node.args) == 3
                and is_name(node.args[2])
            )
        )
        if used:
            found.append(f"{path}:{node.lineno}")
    return found


def test_no_code_outside_the_planners_package_tests_or_defaults_a_planner_name(tmp_path):
    from pathlib import Path

    names = {n for n in NAMES if n != "none"}  # "none" is also an ordinary word in options
    root = Path(__file__).resolve().parents[2]
    files = [p for p in sorted((root / "mbrl_tools").rglob("*.py")) if "planners" not in p.parts]
    files += sorted((root / "cli").rglob("*.py"))
    found = [place for path in files for place in _planner_name_uses(path, names)]
    assert not found, f"planner names outside planners/ (ask planners.registry): {found}"
    probe = tmp_path / "probe.py"
    probe.write_text(
        'def f(c, planner="smc"):\n    return c.planner == "cem" or getattr(c, "p", "mppi")\n'
        'class C:\n    planner: str = "smc"\n'
    )
    assert len(_planner_name_uses(probe, names)) == 4
