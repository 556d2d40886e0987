"""Task facts live on the registry entry, and no code outside `envs/` keys on a task's name."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.envs import registry
from mbrl_tools.envs.registry import (
    TASKS,
    default_steps_per_update,
    default_value_bootstrap,
    reward_bounds,
)

ROOT = Path(__file__).resolve().parents[2]
# Substrings that only a test of a task's name would put in a string literal.
TASK_NAME_PARTS = ("gttp", "ant-walk", "op3-walk", "walker-", "humanoid-", "point-mass")


def test_every_task_declares_its_facts():
    for name, entry in TASKS.items():
        lo, hi = reward_bounds(name)
        assert lo < hi, name
        assert entry.steps_per_update >= 1, name
        assert isinstance(entry.value_bootstrap, bool), name


def test_the_papers_per_task_defaults():
    # App. E.1: 16 actor steps per learner step on GTTP, 8 on walking; App. E.2: the critic
    # bootstrap on for walking, off for GTTP and the suite.
    assert {
        n: default_steps_per_update(n)
        for n in ("ant-gttp", "op3-gttp", "ant-walk-forward", "walker-walk")
    } == {"ant-gttp": 16, "op3-gttp": 16, "ant-walk-forward": 8, "walker-walk": 8}
    assert [
        default_value_bootstrap(n)
        for n in ("ant-walk-backward", "op3-walk-forward", "ant-gttp", "walker-walk")
    ] == [True, True, False, False]


def test_the_video_camera_distance_is_the_tasks_robots():
    from mbrl_tools.envs.registry import DEFAULT_CAMERA_DISTANCE, camera_distance

    assert [
        camera_distance(n)
        for n in (
            "ant-walk-forward",
            "ant-gttp",
            "op3-walk-backward",
            "op3-gttp",
            "point-mass-reach",
        )
    ] == [3.5, 3.5, 1.4, 1.4, 1.5]
    assert camera_distance("walker-walk") == camera_distance("nope") == DEFAULT_CAMERA_DISTANCE
    assert all(entry.camera_distance > 0 for entry in TASKS.values())


def test_critic_support_comes_from_the_registry():
    from mbrl_tools.agents.mpo.networks import critic_support
    from mbrl_tools.envs.registry import make_task

    support = critic_support(make_task("walker-walk").spec, discount=0.99)
    assert float(support[0]) == pytest.approx(0.0) and float(support[-1]) == pytest.approx(100.0)
    gttp = critic_support(make_task("ant-gttp").spec, discount=0.99)
    assert float(gttp[-1]) == pytest.approx(600.0)  # (1 + 50 / 10) / (1 - 0.99)


def test_a_task_without_bounds_is_refused_in_one_line(monkeypatch):
    entry = TASKS["walker-walk"]
    monkeypatch.setitem(
        TASKS, "walker-custom", registry.TaskEntry(entry.module, entry.factory, entry.kwargs)
    )
    with pytest.raises(
        MbrlError, match="no reward bounds known for task 'walker-custom': set critic_v_min"
    ):
        reward_bounds("walker-custom")
    with pytest.raises(MbrlError, match="unknown task 'nope'"):
        registry.task_entry("nope")


def _name_tests(path: Path, root: Path = ROOT) -> list[str]:
    """Places in `path` that compare a string holding a task name (==, in, startswith)."""
    tree = ast.parse(path.read_text(), filename=str(path))

    def names_task(node: ast.AST) -> bool:
        values = [node] if not isinstance(node, (ast.Tuple, ast.List, ast.Set)) else list(node.elts)
        return any(
            isinstance(v, ast.Constant)
            and isinstance(v.value, str)
            and any(part in v.value for part in TASK_NAME_PARTS)
            for v in values
        )

    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Compare) and (
            names_task(node.left) or any(names_task(c) for c in node.comparators)
        ):
            found.append(f"{path.relative_to(root)}:{node.lineno}")
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr in ("startswith", "endswith")
            and any(names_task(a) for a in node.args)
        ):
            found.append(f"{path.relative_to(root)}:{node.lineno}")
    return found


def test_no_code_outside_envs_tests_a_task_name():
    files = [
        p
        for p in sorted((ROOT / "mbrl_tools").rglob("*.py"))
        if "envs" not in p.relative_to(ROOT).parts
    ]
    files += sorted((ROOT / "cli").rglob("*.py"))
    found = [place for path in files for place in _name_tests(path)]
    assert not found, (
        f"task facts keyed by name outside envs/ (put them on the registry entry): {found}"
    )


def test_the_name_scan_finds_a_name_test(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text(
        'def f(task):\n    return 16 if "gttp" in task else 8\n\n'
        'def g(name):\n    return name.startswith(("ant-walk", "op3-walk"))\n'
    )
    assert sorted(_name_tests(probe, tmp_path)) == ["probe.py:2", "probe.py:5"]
