"""`--help` texts that rich would otherwise eat: the `[extra]` names of optional features."""

import pytest


@pytest.mark.parametrize("command,extra", [("plot", "[plot]"), ("report", "[plot]"), ("runs-table", "[plot]"),
                                           ("video", "[video]"), ("export", "[export]")])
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
