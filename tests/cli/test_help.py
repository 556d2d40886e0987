"""`--help` texts that rich would otherwise eat: the `[extra]` names of optional features."""

import pytest


@pytest.mark.parametrize(
    "command,extra",
    [
        ("plot", "[plot]"),
        ("report", "[plot]"),
        ("runs-table", "[plot]"),
        ("video", "[video]"),
        ("export", "[export]"),
    ],
)
def test_help_names_the_extra_it_needs(mbrl, monkeypatch, command, extra):
    monkeypatch.setenv("COLUMNS", "300")
    code, out, err = mbrl(command, "--help")
    assert code == 0, err
    assert f"the {extra} extra" in " ".join(out.split())


def test_version_names_the_package_and_its_dependencies(mbrl):
    from importlib.metadata import version

    code, out, _ = mbrl("--version")
    assert code == 0
    assert out.startswith(f"mbrl-tools {version('mbrl-tools')} (torch {version('torch')}, mujoco ")
    assert out.count("\n") == 1


def test_training_progress_shows_no_nan_before_the_first_evaluation(monkeypatch):
    """The train-model bar: the validation loss is said to come, never shown as nan."""
    import cli.common as common

    statuses = []

    class Bar:
        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

        def add_task(self, *args, **kwargs):
            return 0

        def update(self, handle, **fields):
            statuses.append(fields["status"])

    monkeypatch.setattr(common, "progress", lambda *a, **k: Bar())
    with common.training_progress("t", 10, "train_loss", "validation_loss") as callback:
        callback("step", {"step": 1, "train_loss": 0.5})
        callback("eval", {"step": 2, "train_loss": 0.4, "validation_loss": 0.25})
        callback("step", {"step": 3, "train_loss": 0.3})
    assert "nan" not in statuses[0] and "validation_loss (at the first evaluation)" in statuses[0]
    assert statuses[1].endswith("validation_loss 0.2500") and statuses[2].endswith(
        "validation_loss 0.2500"
    )


def test_reflow_joins_a_paragraphs_lines_and_keeps_list_items_and_indented_lines():
    from mbrl_tools_cli.main import reflow_help

    text = """First line
    goes on.

    Second paragraph
    wraps here.
    - an item
      continued
    1. a numbered item

        an indented block
        of two lines"""
    assert reflow_help(text) == (
        "First line goes on.\n\nSecond paragraph wraps here.\n- an item continued\n"
        "1. a numbered item\n\n    an indented block\n    of two lines"
    )
    assert reflow_help(None) is None


def test_later_paragraphs_of_a_commands_help_are_not_broken_at_source_lines():
    from mbrl_tools_cli.main import load_command

    help_text = load_command("transfer-compare").help
    second = help_text.split("\n\n")[1]
    assert second.startswith("A study accumulates over sittings") and "\n" not in second
