"""`RunDirectory.check` on --resume: a file option matches by the file it names, not by its text."""

from __future__ import annotations

import json
import os
import shutil

import pytest

from mbrl_tools.core.artifacts import parent_record
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.runs.directory import RunDirectory, same_file

FILES = ("run.json", "agent.pt", "episodes.h5", "metrics.jsonl")


def _run(tmp_path, model):
    """A run directory whose run.json used checkpoint `model` (recorded as run.json records it:
    the path as given in the config, its sha256 among the parents), killed before its first
    checkpoint, so that a resume that passes the checks returns {}."""
    run = RunDirectory(tmp_path / "run", FILES)
    run.path.mkdir()
    config = {"seed": 0, "model": str(model)}
    (run.path / "run.json").write_text(
        json.dumps(
            {
                "task": "t",
                "variant": "v",
                "config": config,
                "parents": [parent_record(model, "model")],
            }
        )
    )
    return run


def _resume(run, model):
    return run.check(True, False, "t", "v", {"seed": 0, "model": model}, (), ("model",))


def test_a_resume_naming_the_same_checkpoint_by_another_path_is_accepted(tmp_path, monkeypatch):
    model = tmp_path / "models" / "m.pt"
    model.parent.mkdir()
    model.write_bytes(b"weights")
    run = _run(tmp_path, model.resolve())  # recorded absolute
    monkeypatch.chdir(tmp_path)
    assert _resume(run, os.path.join("models", "m.pt")) == {}  # given relative
    # the run moved: its checkpoint now lives elsewhere, the recorded path is gone
    moved = tmp_path / "elsewhere" / "m.pt"
    moved.parent.mkdir()
    shutil.move(model, moved)
    assert not model.exists() and _resume(run, str(moved)) == {}


def test_a_resume_naming_another_file_is_refused_in_one_line(tmp_path):
    model = tmp_path / "m.pt"
    model.write_bytes(b"weights")
    other = tmp_path / "other.pt"
    other.write_bytes(b"other weights")
    run = _run(tmp_path, model)
    with pytest.raises(MbrlError) as refused:
        _resume(run, str(other))
    message = str(refused.value)
    assert "\n" not in message and message == (
        f"{run.path}: cannot resume with model={str(other)!r}; the run used {str(model)!r}, "
        "and that is not the same file"
    )
    with pytest.raises(MbrlError, match="cannot resume with model=None"):
        _resume(run, None)
    with pytest.raises(MbrlError, match="not the same file"):
        _resume(run, str(tmp_path / "missing.pt"))


def test_non_file_keys_still_compare_by_value(tmp_path):
    model = tmp_path / "m.pt"
    model.write_bytes(b"weights")
    run = _run(tmp_path, model)
    with pytest.raises(MbrlError, match="cannot resume with seed=1; the run used 0$"):
        run.check(True, False, "t", "v", {"seed": 1, "model": str(model)}, (), ("model",))


def test_same_file_without_a_recorded_hash_reads_the_recorded_path(tmp_path):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    a.write_bytes(b"x")
    b.write_bytes(b"x")
    c.write_bytes(b"y")
    assert same_file(str(a), str(b)) and not same_file(str(a), str(c))
    assert same_file(None, None) and not same_file(str(a), None)
    assert not same_file(str(tmp_path / "gone"), str(a))  # nothing to compare with


def test_a_task_option_file_matches_by_content_too(tmp_path, monkeypatch):
    from mbrl_tools.envs import task_files

    poses = tmp_path / "poses.h5"
    poses.write_bytes(b"poses")
    given = {"poses": str(poses), "curriculum_offset": 1}
    run = RunDirectory(tmp_path / "run", FILES)
    run.path.mkdir()
    (run.path / "run.json").write_text(
        json.dumps(
            {
                "task": "t",
                "variant": "v",
                "config": {"task_config": given},
                "task_config": {**given, **task_files.record("poses", poses)},  # the task's record
            }
        )
    )

    def resume(options):
        return run.check(True, False, "t", "v", {"task_config": options}, (), (), "task_config")

    monkeypatch.chdir(tmp_path)
    assert resume({**given, "poses": "poses.h5"}) == {}
    moved = tmp_path / "moved.h5"
    shutil.move(poses, moved)
    assert resume({**given, "poses": str(moved)}) == {}
    other = tmp_path / "other.h5"
    other.write_bytes(b"other poses")
    for options in (
        {**given, "poses": str(other)},
        {**given, "poses": str(moved), "curriculum_offset": 0},
    ):
        with pytest.raises(MbrlError, match="cannot resume with task_config=") as refused:
            resume(options)
        assert "\n" not in str(refused.value)
