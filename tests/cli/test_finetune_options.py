"""finetune's and transfer's settings are defined once: each option of the commands is one
field of `FinetuneConfig` (the stage's config), with the field's default, and reaches it."""

from __future__ import annotations

from dataclasses import fields

import typer

from cli import finetune as cli_finetune
from cli import transfer as cli_transfer
from mbrl_tools.stages.finetune import FinetuneConfig

# an option whose default is the CLI's own, not the stage's: precision "auto" is decided by the
# CLI from this machine's measurement (the stage runs what it is given)
CLI_DEFAULTS = {"precision": "auto"}


def _params(module, name):
    holder = typer.Typer(add_completion=False)
    module.register(holder)
    command = typer.main.get_group(holder).commands[name]
    return {p.name: p for p in command.params}


def _field_option(name):
    return cli_finetune.OPTION_OF.get(name, name)


def test_each_finetune_option_is_one_config_field_and_each_field_one_option():
    options = set(_params(cli_finetune, "finetune")) - set(cli_finetune.COMMAND_ONLY)
    assert options == {_field_option(f.name) for f in fields(FinetuneConfig)}


def test_each_finetune_option_default_is_the_config_default():
    params = _params(cli_finetune, "finetune")
    options = {
        name: p.default for name, p in params.items() if name not in cli_finetune.COMMAND_ONLY
    }
    for name, default in CLI_DEFAULTS.items():
        assert options[name] == default
    options.update(task="point-mass-reach", precision="fp32")
    assert cli_finetune.config_from_options(options) == FinetuneConfig(
        task="point-mass-reach", precision="fp32"
    )


def test_each_option_value_reaches_its_field():
    params = _params(cli_finetune, "finetune")
    options = {
        name: p.default for name, p in params.items() if name not in cli_finetune.COMMAND_ONLY
    }
    given = dict(
        task="walker-walk",
        variant="mpc-mpo-bc",
        steps=123,
        seed=4,
        episode_steps=77,
        config=["a=1"],
        epsilon=0.2,
        epsilon_mean=0.003,
        epsilon_std=2e-5,
        bc_weight=0.1,
        batch_size=9,
        sequence_length=5,
        steps_per_update=3,
        replay_size=5000,
        min_replay=60,
        eval_every=200,
        eval_episodes=2,
        snapshot_every=400,
        metrics_every=7,
        checkpoint_every=5.0,
        precision="bf16",
        critic_hidden="8,9",
        policy_hidden="10",
        actors=2,
        policy="p.pt",
        device="cpu",
        compile=True,
        ray="auto",
        actor_cpus=0.5,
        mpo=["discount=0.9"],
        p_plan=0.3,
        planner="cem",
        planner_samples=11,
        planner_horizon=4,
        planner_temperature=0.2,
        value_bootstrap=True,
        model="m.pt",
        freeze_model=True,
        model_hidden="12,13",
        model_lr=0.01,
        model_eval_every=50,
        model_eval_data="d.h5",
        train_proposal=True,
        proposal="q.pt",
        proposal_weight="0.3",
    )
    assert set(given) == set(options)  # a new option needs a value here
    config = cli_finetune.config_from_options(given)
    expected = {
        **given,
        "config": {"a": 1},
        "critic_hidden": (8, 9),
        "policy_hidden": (10,),
        "model_hidden": (12, 13),
        "mpo": {"discount": 0.9},
    }
    for f in fields(FinetuneConfig):
        assert getattr(config, f.name) == expected[_field_option(f.name)], f.name


def test_transfer_has_finetunes_options_less_those_it_sets():
    transfer = _params(cli_transfer, "transfer")
    finetune = _params(cli_finetune, "finetune")
    own = {
        "source_run",
        "model",
        "proposal",
        "no_proposal",
        "frozen",
        "finetune_model",
        "anneal_steps",
        "variant",
    }
    assert set(transfer) == own | (set(finetune) - cli_transfer._OWN)
    # transfer's own words: --task (the target), --out (required) and --precision (its own help)
    for name in set(finetune) - cli_transfer._OWN - {"task", "out", "precision"}:
        assert transfer[name].default == finetune[name].default, name
        assert transfer[name].help == finetune[name].help, name


def test_resume_help_names_the_resumable_options():
    help_text = _params(cli_finetune, "finetune")["resume"].help
    assert (
        "only --steps, --actors, --device, --compile, --ray, --actor-cpus and --checkpoint-every may change"
        in help_text
    )
    assert FinetuneConfig.RESUMABLE == (
        "steps",
        "actors",
        "device",
        "compile",
        "ray",
        "actor_cpus",
        "checkpoint_every",
    )
