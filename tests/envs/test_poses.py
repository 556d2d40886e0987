"""Pose libraries: building, shipped defaults, loading a user's file, validation errors."""

from __future__ import annotations

import json

import h5py
import mujoco
import numpy as np
import pytest

from mbrl_tools.envs import poses
from mbrl_tools.envs.embodiments import get_embodiment
from mbrl_tools.core.errors import MbrlError


@pytest.mark.parametrize("embodiment", ["ant", "op3"])
def test_build_poses_are_plausible(embodiment, tmp_path):
    lib = poses.build_pose_library(embodiment, 3, seed=1)
    assert len(lib) == 3
    body = get_embodiment(embodiment)
    path = tmp_path / "p.h5"
    lib.save(path, poses.joint_names(body))
    back = poses.load_pose_library(path, embodiment)
    np.testing.assert_allclose(back.joints, lib.joints, atol=1e-6)
    # Placed at those heights and held, the poses stay upright and barely move.
    data = mujoco.MjData(body.model)
    for i in range(len(back)):
        mujoco.mj_resetData(body.model, data)
        rq = body.root_qpos
        data.qpos[rq + 2] = back.root_height[i]
        data.qpos[rq + 3 : rq + 7] = back.root_quat[i]
        data.qpos[body.joint_qpos] = back.joints[i]
        for _ in range(100):
            data.ctrl[:] = body.hold_ctrl(data, back.joints[i])
            mujoco.mj_step(body.model, data)
        assert data.xmat[body.root_body, 8] > 0.8
        assert abs(data.qpos[rq + 2] - back.root_height[i]) < 0.02


@pytest.mark.parametrize("embodiment", ["ant", "op3"])
def test_shipped_default_library(embodiment):
    path = poses.default_pose_path(embodiment)
    assert path.stat().st_size < 5 * 2**20
    lib = poses.load_pose_library(path, embodiment)
    assert len(lib) >= 1000
    assert lib.metadata["command"].startswith("mbrl poses build")
    assert f"--embodiment {embodiment}" in lib.metadata["command"]
    # heading removed: every root x axis points along +x in the horizontal plane
    from mbrl_tools.envs import geometry as geo

    xaxis = geo.quat_to_mat(lib.root_quat)[:, :, 0]
    assert np.abs(np.arctan2(xaxis[:, 1], xaxis[:, 0])).max() < 1e-5


def _write(path, **datasets):
    attrs = datasets.pop("attrs", {})
    with h5py.File(path, "w") as f:
        for k, v in datasets.items():
            f.create_dataset(k, data=v)
        for k, v in attrs.items():
            f.attrs[k] = v


def _good(n=4, nj=20):
    q = np.zeros((n, 4))
    q[:, 0] = 1
    return {"joints": np.zeros((n, nj)), "root_height": np.full(n, 0.26), "root_quat": q}


def test_user_file_loads_and_gets_heading_removed(tmp_path):
    fields = _good()
    yaw = 0.7
    fields["root_quat"][:] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
    _write(tmp_path / "mine.h5", **fields)
    lib = poses.load_pose_library(tmp_path / "mine.h5", "op3")
    np.testing.assert_allclose(lib.root_quat, np.tile([1.0, 0, 0, 0], (4, 1)), atol=1e-12)
    assert not lib.joints_vel.any()


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda d: d.pop("root_quat"), "lacks dataset(s) root_quat"),
        (lambda d: d.update(joints=np.zeros((4, 19))), "joints has shape (4, 19)"),
        (lambda d: d.update(root_height=np.zeros(3)), "root_height has shape (3,)"),
        (lambda d: d.update(root_quat=np.ones((4, 4))), "not unit quaternions"),
        (lambda d: d.update(joints_vel=np.zeros((4, 3))), "joints_vel has shape"),
        (lambda d: d["joints"].__setitem__((0, 0), np.nan), "joints has non-finite"),
        (lambda d: d.update(attrs={"embodiment": "ant"}), "embodiment 'ant', not 'op3'"),
        (
            lambda d: d.update(attrs={"joint_names": json.dumps(["a"] * 20)}),
            "joint_names do not match",
        ),
    ],
)
def test_bad_user_files(tmp_path, mutate, message):
    fields = _good()
    mutate(fields)
    _write(tmp_path / "bad.h5", **fields)
    with pytest.raises(MbrlError) as info:
        poses.load_pose_library(tmp_path / "bad.h5", "op3")
    assert message in str(info.value) and "\n" not in str(info.value)


def test_not_hdf5_and_missing(tmp_path):
    (tmp_path / "x.h5").write_text("hello")
    with pytest.raises(MbrlError, match="not an HDF5"):
        poses.load_pose_library(tmp_path / "x.h5", "ant")
    with pytest.raises(MbrlError, match="no such pose file"):
        poses.load_pose_library(tmp_path / "none.h5", "ant")


def test_cli_build_info_and_task_option(mbrl, tmp_path):
    out = tmp_path / "ant.h5"
    code, stdout, err = mbrl(
        "poses", "build", "--embodiment", "ant", "--count", "5", "--out", out, "--seed", "3"
    )
    assert code == 0, err
    code, stdout, _ = mbrl("poses", "info", out)
    info = json.loads(stdout)
    assert (
        info["poses"] == 5 and info["embodiment"] == "ant" and info["command"]
    )  # in-process: argv is pytest's
    from mbrl_tools.envs.registry import make_task

    task = make_task("ant-gttp", episode_steps=5, poses=str(out))
    assert len(task.library) == 5 and task.spec.config["poses"] == str(out)
    code, _, err = mbrl("poses", "info", tmp_path / "nope.h5")
    assert code == 2 and "no such pose file" in err


def test_harvest_from_log(mbrl, tmp_path):
    log = tmp_path / "log.h5"
    code, _, err = mbrl(
        "collect",
        "--task",
        "ant-gttp",
        "--policy",
        "gaussian:0.3",
        "--episodes",
        "1",
        "--episode-steps",
        "20",
        "--out",
        log,
    )
    assert code == 0, err
    out = tmp_path / "harvested.h5"
    code, _, err = mbrl(
        "poses", "build", "--embodiment", "ant", "--count", "10", "--out", out, "--from-log", log
    )
    assert code == 0, err
    lib = poses.load_pose_library(out, "ant")
    assert len(lib) == 10 and lib.metadata["source"] == "log"
    assert [p["path"] for p in lib.metadata["parents"]] == [str(log)] and len(
        lib.metadata["parents"][0]["sha256"]
    ) == 64
    before = out.read_bytes()
    code, _, err = mbrl("poses", "build", "--embodiment", "ant", "--count", "5", "--out", out)
    assert (
        code == 2 and "exists; pass --force" in err and out.read_bytes() == before
    )  # never overwritten
    code, _, err = mbrl(
        "poses",
        "build",
        "--embodiment",
        "op3",
        "--count",
        "10",
        "--out",
        tmp_path / "o.h5",
        "--from-log",
        log,
    )
    assert code == 2 and "embodiment" in err


def test_info_reads_the_files_embodiment_and_refuses_an_unknown_one_in_one_line(mbrl, tmp_path):
    shipped = poses.default_pose_path("ant")
    code, stdout, _ = mbrl("poses", "info", shipped)
    assert code == 0 and json.loads(stdout)["embodiment"] == "ant"
    for args in (["info", shipped, "--embodiment", "spot"], ["build", "--embodiment", "spot"]):
        extra = ["--count", "1", "--out", tmp_path / "x.h5"] if args[0] == "build" else []
        code, stdout, err = mbrl("poses", *args, *extra)
        assert code == 2 and err == "error: unknown embodiment 'spot'; choose ant or op3\n", err
    unlabelled = tmp_path / "unlabelled.h5"
    with h5py.File(unlabelled, "w") as f:
        f["joints"] = np.zeros((1, 3))
    assert poses.library_embodiment(unlabelled) == poses.UNLABELLED_EMBODIMENT == "op3"
    assert poses.library_embodiment(shipped) == "ant"
