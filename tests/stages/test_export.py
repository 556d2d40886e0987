"""`mbrl export`: TorchScript and ONNX match the torch policy; layout and bounds beside them."""

import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parents[2]
PROPOSAL = ROOT / "checkpoints" / "ant-walk" / "proposal-forward.pt"


def _torch(policy, flat):
    from mbrl_tools.stages.export import _split

    with torch.no_grad():
        mean, std = policy(_split(policy, torch.from_numpy(flat)))
    return mean.numpy(), std.numpy()


def test_onnx_matches_torch_on_100_random_observations(mbrl, tmp_path):
    ort = pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")
    from mbrl_tools.policies.files import load_gaussian

    out = tmp_path / "policy.onnx"
    code, stdout, err = mbrl(
        "export", "--policy", PROPOSAL, "--format", "onnx", "--out", out, "--sample"
    )
    assert code == 0, err
    assert "max abs difference" in stdout
    side = json.loads((tmp_path / "policy.onnx.json").read_text())
    layout = side["layout"]
    assert [g["name"] for g in layout["groups"]] == [
        "joints_pos",
        "joints_vel",
        "sensors_velocimeter",
        "sensors_gyro",
        "end_effectors_pos",
        "world_zaxis",
    ]
    assert layout["observation_size"] == 37 and layout["action_minimum"] == [-1.0] * 8
    assert side["parents"][0]["sha256"] and side["verification"]["observations"] == 100
    assert max(side["verification"]["max_abs_diff"].values()) < 1e-5
    policy, _, _ = load_gaussian(PROPOSAL)
    rng = np.random.default_rng(123)
    obs = rng.normal(size=(100, 37)).astype(np.float32) * 2
    noise = rng.normal(size=(100, 8)).astype(np.float32)
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    mean, std, sample = session.run(["mean", "std", "sample"], {"observation": obs, "noise": noise})
    want_mean, want_std = _torch(policy, obs)
    np.testing.assert_allclose(mean, want_mean, rtol=0, atol=1e-5)
    np.testing.assert_allclose(std, want_std, rtol=0, atol=1e-5)
    np.testing.assert_allclose(sample, want_mean + want_std * noise, rtol=0, atol=1e-5)


def test_torchscript_is_self_contained_and_equal(mbrl, tmp_path):
    from mbrl_tools.policies.files import load_gaussian

    out = tmp_path / "policy.ts"
    code, _, err = mbrl("export", "--policy", PROPOSAL, "--format", "torchscript", "--out", out)
    assert code == 0, err
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # torch 2.13 deprecates TorchScript
        module = torch.jit.load(str(out))  # no mbrl-tools class needed
    obs = np.random.default_rng(0).normal(size=(100, 37)).astype(np.float32)
    with torch.no_grad():
        mean, std = module(torch.from_numpy(obs))
    want_mean, want_std = _torch(load_gaussian(PROPOSAL)[0], obs)
    np.testing.assert_array_equal(mean.numpy(), want_mean)
    np.testing.assert_array_equal(std.numpy(), want_std)


def test_refusals(mbrl, tmp_path):
    code, _, err = mbrl(
        "export",
        "--policy",
        ROOT / "checkpoints" / "ant-walk" / "model.pt",
        "--format",
        "onnx",
        "--out",
        tmp_path / "m.onnx",
    )
    assert code == 2 and "without a Gaussian policy" in err and not (tmp_path / "m.onnx").exists()
    code, _, err = mbrl(
        "export", "--policy", PROPOSAL, "--format", "tflite", "--out", tmp_path / "p.x"
    )
    assert code == 2 and "torchscript or onnx" in err
    (tmp_path / "p.ts").write_text("x")
    code, _, err = mbrl(
        "export", "--policy", PROPOSAL, "--format", "torchscript", "--out", tmp_path / "p.ts"
    )
    assert code == 2 and "--force" in err


def test_example_runs_the_onnx_policy_without_mbrl_tools(mbrl, tmp_path):
    pytest.importorskip("onnxruntime")
    out = tmp_path / "policy.onnx"
    assert mbrl("export", "--policy", PROPOSAL, "--format", "onnx", "--out", out)[0] == 0
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    code = (
        "import sys, runpy; sys.modules['mbrl_tools'] = None; sys.argv = sys.argv[1:]; "
        "runpy.run_path(sys.argv[0], run_name='__main__')"
    )
    done = subprocess.run(
        [
            sys.executable,
            "-c",
            code,
            str(ROOT / "examples" / "run_onnx_policy.py"),
            str(out),
            "--steps",
            "5",
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert "return over 5 steps" in done.stdout
