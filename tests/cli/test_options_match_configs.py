"""Each setting is defined once: the commands' options checked against the config classes they feed.

plan-eval's planner options are generated from the planners' registry (`SWEPT_PARAMETERS`),
the `planner:NAME,key=value` grammar of `collect --policy` / plan-eval rows is read by
`PlannerSpec` from the same registry, and each value is validated by the config class that
declares it. These tests hold that in place for every registered planner parameter, so a
new planner field is on the command line (with its default and help), in spec strings, in
results rows (JSON) and validated, from its one `param(...)` declaration. train-model's
options are a hand copy of `TrainConfig`: checked here field by field, defaults and the
values passed through.
"""

from __future__ import annotations

import json
from dataclasses import fields

import pytest

from mbrl_tools.agents.policy_specs import PlannerSpec
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.planners import registry
from mbrl_tools.planners.config import PARAMETERS, PlannerConfig, parameter_field
from mbrl_tools.planners.params import kind_of
from mbrl_tools.stages.plan_eval import BUDGET_PARAMETERS

PLANNER_PARAMETERS = PARAMETERS[1:]  # every registered planner's parameters ("planner" is the name)


def _options(command_name: str) -> dict[str, object]:
    """The click options of `mbrl COMMAND` by their --long name."""
    from cli.main import load_command

    command = load_command(command_name)
    return {opt: p for p in command.params for opt in p.opts if opt.startswith("--")}


def _owner(name: str) -> str:
    """The first registered planner that declares parameter `name`."""
    return next(e.name for e in registry.entries() if name in {f.name for f in fields(e.config)})


def _bad(name: str) -> str:
    """A value of parameter `name` that its config class must refuse."""
    kind = kind_of(parameter_field(name))
    return {int: "0", float: "nan", str: "bogus"}[kind]


@pytest.mark.parametrize("name", PLANNER_PARAMETERS)
def test_plan_eval_has_each_planner_parameter_as_an_option_with_its_default_and_help(name):
    options = _options("plan-eval")
    option = options["--" + name.replace("_", "-")]
    f = parameter_field(name)
    if name in BUDGET_PARAMETERS:  # defaulted by --budget, so no default of the option's own
        assert option.default is None
        return
    assert option.default == str(f.default)
    assert f.metadata["help"] in " ".join(option.help.split())
    if kind_of(f) is str:
        assert option.metavar == "|".join(f.metadata["choices"])


def test_plan_eval_planner_default_and_lists_come_from_the_registry():
    options = _options("plan-eval")
    assert options["--planner"].default == PlannerConfig().planner == registry.names()[0]
    for name in registry.names():
        assert name in options["--planner"].help
    for name in registry.names(uses_model=True):
        assert name in options["--table-planners"].help


@pytest.mark.parametrize("name", PLANNER_PARAMETERS)
def test_plan_eval_refuses_a_bad_value_of_each_planner_parameter_in_one_line(name, mbrl, tmp_path):
    out = tmp_path / "r.json"
    code, _, err = mbrl(
        "plan-eval",
        "--task",
        "point-mass-reach",
        "--planner",
        _owner(name),
        "--episodes",
        "1",
        "--" + name.replace("_", "-"),
        _bad(name),
        "--out",
        out,
    )
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("error: ") and name in lines[0], (
        err
    )
    assert not out.exists()


@pytest.mark.parametrize("name", PLANNER_PARAMETERS)
def test_the_planner_spec_grammar_reads_validates_and_serialises_each_parameter(name):
    planner, f = _owner(name), parameter_field(name)
    kind = kind_of(f)
    value = {
        int: "3",
        float: "0.25",
        str: next((c for c in f.metadata["choices"] if c != f.default), f.default),
    }[kind]
    spec = PlannerSpec.parse(f"{planner},samples=8,horizon=2,{name}={value}")
    assert getattr(spec.config, name) == kind(value)
    assert f"{name}={kind(value)}" in str(spec)  # a value off its default is in the spec string
    again = PlannerSpec.parse(str(spec).removeprefix("planner:"))
    assert (
        str(again) == str(spec) and again.config.own() == spec.config.own()
    )  # all that the planner reads
    assert spec.describe()[name] == kind(value)  # and in every results row (JSON)
    json.dumps(spec.describe())
    with pytest.raises(MbrlError, match=name):
        PlannerSpec.parse(f"{planner},{name}={_bad(name)}")


def test_collect_policy_help_lists_every_planner_and_every_planner_spec_key():
    text = " ".join(_options("collect")["--policy"].help.split())
    for name in registry.names():
        assert name in text
    for key in PLANNER_PARAMETERS + ("model", "proposal", "reward"):
        assert key in text, key


def test_results_rows_carry_every_planner_parameter():
    assert set(PARAMETERS) <= set(PlannerSpec().describe())


# -- train-model: a hand copy of TrainConfig -------------------------------------------------

# TrainConfig fields that have no train-model option, and why; every other field must have one
NOT_ON_THE_COMMAND_LINE = {
    "validation_windows": "a fixed evaluation size",
    "kinematics_learning_rate": "GTTP's kinematics model keeps the library's default",
}
OPTION_NAMES = {"learning_rate": "--lr", "integration_scheme": "--integration"}
# CLI defaults that differ from the config field on purpose: auto precision; activation None = the
# config default on a fresh run, the recorded one on --resume (tests/stages/test_train_model.py)
CLI_DEFAULTS = {"precision": "auto", "activation": None}


def test_train_model_options_match_train_config_defaults():
    from cli.common import parse_hidden
    from mbrl_tools.stages.train_model import TrainConfig

    options = _options("train-model")
    for f in fields(TrainConfig):
        if f.name in NOT_ON_THE_COMMAND_LINE:
            assert OPTION_NAMES.get(f.name, "--" + f.name.replace("_", "-")) not in options
            continue
        option = options[OPTION_NAMES.get(f.name, "--" + f.name.replace("_", "-"))]
        default = parse_hidden(option.default) if f.name == "hidden" else option.default
        assert default == CLI_DEFAULTS.get(f.name, f.default), f.name


def test_train_model_passes_every_option_into_its_config(mbrl, tmp_path, monkeypatch):
    import cli.train_model
    from mbrl_tools.stages.train_model import TrainConfig

    seen = {}

    def fake_train_model(spec, paths, out, config, **kwargs):
        seen["config"] = config
        raise MbrlError("stopped before training")

    monkeypatch.setattr(cli.train_model, "train_model", fake_train_model)
    log = tmp_path / "log.h5"
    log.write_bytes(b"")  # never read: the stand-in stops first
    values = {
        "steps": 7,
        "seq_len": 3,
        "batch_size": 5,
        "hidden": (8, 4),
        "learning_rate": 0.003,
        "ensemble": 2,
        "stochastic": True,
        "validation_fraction": 0.25,
        "eval_every": 6,
        "patience": 2,
        "seed": 4,
        "integration_scheme": "next",
        "precision": "bf16",
        "compile": True,
        "activation": "tanh",
    }
    assert set(values) == {f.name for f in fields(TrainConfig)} - set(NOT_ON_THE_COMMAND_LINE)
    args = []
    for name, value in values.items():
        option = OPTION_NAMES.get(name, "--" + name.replace("_", "-"))
        if isinstance(value, bool):
            args.append(option)
        else:
            args += [option, ",".join(map(str, value)) if isinstance(value, tuple) else str(value)]
    code, _, err = mbrl(
        "train-model",
        "--task",
        "point-mass-reach",
        "--data",
        log,
        "--out",
        tmp_path / "m.pt",
        "--device",
        "cpu",
        *args,
    )
    assert code == 2 and "stopped before training" in err
    config = seen["config"]
    for name, value in values.items():
        assert getattr(config, name) == value, name
