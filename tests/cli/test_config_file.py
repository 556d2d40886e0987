"""`--config-file FILE` (cli/config_file.py): a command's options from YAML or JSON, the command
line winning, unknown keys refused in one line, the file recorded in the artifact's metadata."""

import json

import pytest

from cli.main import CONFIG_FILE_COMMANDS, load_command
from mbrl_tools.core.artifacts import load_checkpoint

TINY = {"hidden": "16", "batch-size": 16, "seq-len": 4, "eval-every": 10, "lr": 3e-3}


@pytest.fixture(scope="module")
def tiny_log(tmp_path_factory):
    from mbrl_tools.stages.collect import collect

    path = tmp_path_factory.mktemp("logs") / "ant.h5"
    collect("ant-walk-forward", "gaussian:1.0", 4, path, seed=0, task_config={"episode_steps": 20})
    return path


def test_the_four_commands_take_it_as_their_first_option():
    for name in ("finetune", "transfer", "train-model", "plan-eval"):
        assert name in CONFIG_FILE_COMMANDS
        command = load_command(name)
        assert command.params[0].opts == ["--config-file"]
        assert sum(p.name == "config_file" for p in command.params) == 1
    assert all(p.name != "config_file" for p in load_command("collect").params)


def test_yaml_options_apply_the_command_line_wins_and_the_file_is_recorded(
    mbrl, tiny_log, tmp_path, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    text = (
        "# a tiny model\ntask: ant-walk-forward\nsteps: 30\nvalidation_fraction: 0.5\n"
        + "".join(f"{k}: {json.dumps(v)}\n" for k, v in TINY.items())
    )
    (tmp_path / "tiny.yaml").write_text(text)
    code, out, err = mbrl(
        "train-model",
        "--config-file",
        "tiny.yaml",
        "--data",
        tiny_log,
        "--out",
        "m.pt",
        "--steps",
        "20",
    )
    assert code == 0, err
    meta = load_checkpoint(tmp_path / "m.pt", "dynamics-model")["metadata"]
    assert [h["step"] for h in meta["training"]["history"]] == [
        10,
        20,
    ]  # --steps 20 beat the file's 30
    assert (
        meta["architecture"]["hidden"] == [16] and meta["task"] == "ant-walk-forward"
    )  # from the file
    assert (
        meta["training"]["config"]["batch_size"] == 16
        and meta["training"]["config"]["seq_len"] == 4
    )
    assert meta["config_file"] == {
        "path": "tiny.yaml",
        "format": "yaml",
        "text": text,
        "options": {"task": "ant-walk-forward", "steps": 30, "validation_fraction": 0.5, **TINY},
    }
    assert (
        meta["command"]
        == f"mbrl train-model --config-file tiny.yaml --data {tiny_log} --out m.pt --steps 20"
    )

    # the same options as JSON make the same model; a file naming a boolean flag sets it
    (tmp_path / "tiny.json").write_text(
        json.dumps(
            {
                "--task": "ant-walk-forward",
                "steps": 20,
                "validation-fraction": 0.5,
                "force": True,
                **TINY,
            }
        )
    )
    code, _, err = mbrl(
        "train-model", "--config-file", "tiny.json", "--data", tiny_log, "--out", "m.pt"
    )
    assert code == 0, err  # force: true replaced m.pt
    again = load_checkpoint(tmp_path / "m.pt", "dynamics-model")
    assert again["metadata"]["config_file"]["format"] == "json"
    assert again["metadata"]["training"]["history"] == meta["training"]["history"]


@pytest.mark.parametrize("command", ["finetune", "transfer", "train-model", "plan-eval"])
def test_an_unknown_key_is_one_line_naming_the_key_and_the_nearest_option(mbrl, tmp_path, command):
    path = tmp_path / "c.yaml"
    path.write_text(
        "seed: 1\nbatch_sise: 64\n" if command != "plan-eval" else "seed: 1\nepisodez: 3\n"
    )
    code, out, err = mbrl(command, "--config-file", path)
    assert code == 2 and out == ""
    near = "--batch-size" if command != "plan-eval" else "--episodes"
    key = "batch_sise" if command != "plan-eval" else "episodez"
    assert err == (
        f"error: --config-file {path}: key {key!r} is not an option of this command "
        f"(nearest option: {near}) (see `mbrl {command} --help`)\n"
    )


@pytest.mark.parametrize(
    "name, text, message",
    [
        ("c.toml", "steps = 3", "give a .json, .yaml or .yml file"),
        (
            "c.yaml",
            "- steps\n- 3\n",
            "must hold one mapping of option names to values, found a list",
        ),
        ("c.yaml", "steps: [1\n", "not valid YAML (line 2"),
        ("c.json", '{"steps": 3,}', "not valid JSON (line 1"),
        ("c.yaml", "config-file: other.yaml\n", "key 'config-file' names another config file"),
        (
            "c.yaml",
            "steps: {a: 1}\n",
            "key 'steps': give a number, a string, a boolean or a list of them, not a dict",
        ),
        (
            "c.yaml",
            "zzzz: 1\n",
            "key 'zzzz' is not an option of this command (see `train-model --help`",
        ),
        ("c.yaml", "task: ant-walk-forward\nsteps: many\n", "Invalid value for '--steps'"),
    ],
)
def test_bad_files_are_refused_in_one_line_before_any_work(mbrl, tmp_path, name, text, message):
    path = tmp_path / name
    path.write_text(text)
    code, out, err = mbrl(
        "train-model",
        "--config-file",
        path,
        "--data",
        tmp_path / "none.h5",
        "--out",
        tmp_path / "m.pt",
    )
    assert code == 2 and out == "" and err.count("\n") == 1, err
    assert err.startswith("error: ") and message in err, err
    assert not (tmp_path / "m.pt").exists()


def test_a_missing_file_is_refused(mbrl, tmp_path):
    code, _, err = mbrl("plan-eval", "--config-file", tmp_path / "absent.yaml")
    assert code == 2 and "absent.yaml' does not exist" in err and err.count("\n") == 1


@pytest.mark.parametrize(
    "name, text",
    [
        ("off.yaml", "task: walker-walk\nno-value-bootstrap: true\n"),
        ("off.json", '{"task": "walker-walk", "no_value_bootstrap": true}'),
        ("on.yaml", "task: walker-walk\nno-value-bootstrap: false\n"),
    ],
)
def test_a_no_flag_key_is_the_flag_inverted_as_on_the_command_line(
    mbrl, tmp_path, monkeypatch, name, text
):
    """`no-value-bootstrap: true` in a file gives the config `--no-value-bootstrap` gives (the
    flag's secondary name: click's default_map takes the flag's own value, so it is inverted)."""
    import cli.finetune
    from mbrl_tools.core.errors import MbrlError

    configs = []

    def stage(config, *args, **kwargs):
        configs.append(config)
        raise MbrlError("stopped before the run")

    monkeypatch.setattr(cli.finetune, "finetune", stage)
    monkeypatch.chdir(tmp_path)
    (tmp_path / name).write_text(text)
    common = ["--precision", "fp32", "--out", "run"]
    flag = "--no-value-bootstrap" if name.startswith("off") else "--value-bootstrap"
    for args in (["--config-file", name], ["--task", "walker-walk", flag]):
        code, _, err = mbrl("finetune", *args, *common)
        assert code == 2 and "stopped before the run" in err, err
    from_file, from_line = configs
    assert from_file.value_bootstrap is (not name.startswith("off"))
    assert from_file == from_line
