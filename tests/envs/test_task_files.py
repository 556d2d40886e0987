"""Pose files in recorded task configs: a checkout-independent name, matched by content.

A GTTP log, model or run made in one checkout (or install) must resume and load in
another, whose built-in pose library lies at another absolute path; a different pose file
must still be refused.
"""

from __future__ import annotations

import json
import shutil

import h5py
import pytest

from mbrl_tools.core.artifacts import file_sha256
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.envs import task_files
from mbrl_tools.envs.poses import default_pose_path
from mbrl_tools.envs.registry import make_task
from mbrl_tools.stages.collect import collect

BUILTIN = "mbrl_tools/envs/data/ant_poses.h5"
ELSEWHERE = "/work/runs/another-checkout/wt/mbrl_tools/envs/data/ant_poses.h5"  # no such file here


def test_gttp_records_the_builtin_library_by_name_and_hash():
    task = make_task("ant-gttp", episode_steps=5)
    sha = file_sha256(default_pose_path("ant"))
    assert task.spec.config["poses"] == BUILTIN and task.spec.config["poses_sha256"] == sha
    # the built-in file given by its absolute path, or by its recorded name from any directory
    by_path = make_task("ant-gttp", episode_steps=5, poses=str(default_pose_path("ant")))
    by_name = make_task("ant-gttp", episode_steps=5, poses=BUILTIN)
    assert by_path.spec.config == by_name.spec.config == task.spec.config
    assert len(by_name.library) == len(task.library)


def test_config_differences_match_pose_files_by_content(tmp_path):
    sha = file_sha256(default_pose_path("ant"))
    new = {"episode_steps": 5, "poses": BUILTIN, "poses_sha256": sha, "curriculum_offset": 1}
    old = {"episode_steps": 5, "poses": ELSEWHERE, "curriculum_offset": 1}  # before the hashes
    assert task_files.config_differences(old, new) == []
    assert task_files.config_differences({**old, "poses_sha256": sha}, new) == []
    copy = tmp_path / "copy.h5"
    shutil.copy(default_pose_path("ant"), copy)  # the same content at a user's path
    assert (
        task_files.config_differences({**new, "poses": str(copy), "poses_sha256": sha}, new) == []
    )
    assert task_files.config_differences({**old, "poses": str(copy)}, new) == []
    # another library: by its hash, by the file that an old record names, or by name when unreadable
    assert task_files.config_differences({**new, "poses_sha256": "0" * 64}, new) == ["poses"]
    op3 = str(default_pose_path("op3"))
    assert task_files.config_differences({**old, "poses": op3}, new) == ["poses"]
    assert task_files.config_differences({**old, "poses": "/gone/my_poses.h5"}, new) == ["poses"]
    assert task_files.config_differences(
        {**old, "poses": ELSEWHERE.replace("ant_", "my_")}, new
    ) == ["poses"]
    # the other options still compare by equality; a missing one differs
    assert task_files.config_differences({**new, "episode_steps": 6}, new) == ["episode_steps"]
    assert task_files.config_differences(
        {k: v for k, v in new.items() if k != "curriculum_offset"}, new
    ) == ["curriculum_offset"]


def _move_log_to_another_checkout(path, sha: bool) -> None:
    """Rewrite a log's recorded pose file as another checkout's absolute path (older logs: no hash)."""
    with h5py.File(path, "r+") as f:
        meta = json.loads(f.attrs["metadata"])
        for config in (meta["task_config"], meta["task_spec"]["config"]):
            config["poses"] = ELSEWHERE
            if not sha:
                config.pop("poses_sha256", None)
        f.attrs["metadata"] = json.dumps(meta)


@pytest.mark.parametrize("sha", [True, False], ids=["with-hash", "old-log-without-hash"])
def test_a_log_from_another_checkout_resumes_and_another_library_is_refused(tmp_path, sha):
    log = tmp_path / "log.h5"
    collect("ant-gttp", "uniform", 1, log, task_config={"episode_steps": 3})
    _move_log_to_another_checkout(log, sha)
    collect("ant-gttp", "uniform", 2, log, resume=True, task_config={"episode_steps": 3})
    with h5py.File(log, "r") as f:
        assert sorted(f["episodes"]) == ["000000", "000001"]
    other = tmp_path / "other_poses.h5"
    with h5py.File(default_pose_path("ant"), "r") as src, h5py.File(other, "w") as dst:
        for key, value in src.attrs.items():
            dst.attrs[key] = value
        for key in src:
            dst[key] = src[key][()][:-1]  # one pose fewer: another library
    with pytest.raises(MbrlError, match=r"cannot resume, its task_config differs in poses"):
        collect(
            "ant-gttp",
            "uniform",
            3,
            log,
            resume=True,
            task_config={"episode_steps": 3, "poses": str(other)},
        )


FINETUNE = [
    "finetune",
    "--task",
    "ant-gttp",
    "--variant",
    "mpo",
    "--episode-steps",
    "10",
    "--critic-hidden",
    "8,8",
    "--policy-hidden",
    "8,8",
    "--batch-size",
    "4",
    "--sequence-length",
    "3",
    "--min-replay",
    "10",
    "--eval-every",
    "20",
    "--eval-episodes",
    "1",
    "--seed",
    "3",
    "--precision",
    "fp32",
]


@pytest.mark.slow
def test_a_finetune_run_from_another_checkout_resumes(tmp_path, mbrl):
    run = tmp_path / "run"
    code, _, err = mbrl(*FINETUNE, "--steps", "20", "--out", run)
    assert code == 0, err
    _move_log_to_another_checkout(run / "episodes.h5", sha=False)  # as a run made before the hashes
    code, out, err = mbrl(*FINETUNE, "--steps", "40", "--out", run, "--resume")
    assert code == 0 and "40 env steps" in out, err
    with h5py.File(run / "episodes.h5", "r") as f:
        assert len(f["episodes"]) == 4


def test_another_checkouts_path_gets_the_builtin_name_only_with_the_builtin_content(tmp_path):
    """A file at `.../mbrl_tools/envs/data/ant_poses.h5` of another tree is recorded by the
    built-in name only when it holds the built-in library; else by its path, so that no record
    pairs the built-in name with another file's hash."""
    data = tmp_path / "other-checkout" / "mbrl_tools" / "envs" / "data"
    data.mkdir(parents=True)
    same, edited = data / "ant_poses.h5", tmp_path / "edited" / "mbrl_tools/envs/data/ant_poses.h5"
    shutil.copy(default_pose_path("ant"), same)
    edited.parent.mkdir(parents=True)
    shutil.copy(default_pose_path("op3"), edited)  # another library under the built-in's name
    builtin_sha, other_sha = file_sha256(default_pose_path("ant")), file_sha256(edited)
    assert task_files.record("poses", same) == {"poses": BUILTIN, "poses_sha256": builtin_sha}
    assert task_files.record("poses", edited) == {"poses": str(edited), "poses_sha256": other_sha}
    assert task_files.record("poses", BUILTIN) == {"poses": BUILTIN, "poses_sha256": builtin_sha}
