"""`--precision` says the same about auto, fp32 and bf16 on every command that has it."""

from cli.common import precision_help
from cli.main import load_command

COMMANDS = ("finetune", "transfer", "plan-eval", "train-model")


def _precision_help(name: str) -> str:
    (option,) = [p for p in load_command(name).params if p.name == "precision"]
    assert option.default == "auto"
    return option.help


def test_precision_help_is_one_definition_on_every_command():
    template = precision_help("\0", "\0", "\0")
    auto = template.split("\0")[0].split("measurement")[0] + "measurement"
    fp32_bf16 = template.split("\0")[1:-1]  # "), fp32 (reproduces ", " bit for bit) or bf16 ("
    emulated = template.split("\0")[-1]
    helps = {name: _precision_help(name) for name in COMMANDS}
    for name, text in helps.items():
        assert auto in text and emulated in text and all(p in text for p in fp32_bf16), name
    assert helps["transfer"] == helps["finetune"]  # transfer runs finetune's options
