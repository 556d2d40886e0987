"""Packaging basics (issue 29, item 7): importing the package leaves os.environ alone, the
headless GL default still reaches dm_control, and recorded commands carry paths relative to
the working directory where they lie under it."""

import json
import os
import subprocess
import sys
from pathlib import Path

from mbrl_tools.core.artifacts import make_metadata, recorded_command, relative_to_cwd

ROOT = Path(__file__).resolve().parents[2]
_CHECK = """
import json, os, sys, warnings
before = dict(os.environ)
import mbrl_tools
after_package = dict(os.environ)
warnings.simplefilter("always")
with warnings.catch_warnings(record=True) as caught:
    import mbrl_tools.envs.physics_env, mbrl_tools.envs.ant.walk, mbrl_tools.envs.suite.tasks
from dm_control import _render
print(json.dumps({"package": after_package == before, "envs": dict(os.environ) == before,
                  "backend": _render.BACKEND, "warnings": [str(w.message) for w in caught]}))
"""


def _fresh(env: dict[str, str]) -> dict:
    done = subprocess.run(
        [sys.executable, "-c", _CHECK],
        env=env,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert "GLFWError" not in done.stderr, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_import_changes_no_environment_and_dm_control_renders_headless():
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    found = _fresh(env)
    assert found["package"] and found["envs"], (
        "importing mbrl_tools (or its environments) changed os.environ"
    )
    assert found["backend"] == "egl" and not [w for w in found["warnings"] if "GLFW" in w]


def test_a_users_mujoco_gl_is_kept():
    env = dict(os.environ, MUJOCO_GL="egl")
    env.pop("PYOPENGL_PLATFORM", None)
    found = _fresh(env)
    assert found["package"] and found["backend"] == "egl"


def test_paths_under_the_working_directory_are_recorded_relative(tmp_path):
    cwd = str(tmp_path / "work")
    assert relative_to_cwd(f"{cwd}/runs/a", cwd) == "runs/a"
    assert relative_to_cwd(cwd, cwd) == "."
    assert relative_to_cwd(f"--out={cwd}/m.pt", cwd) == "--out=m.pt"
    assert (
        relative_to_cwd(f"planner:smc,model={cwd}/m.pt,proposal=gaussian:1.0", cwd)
        == "planner:smc,model=m.pt,proposal=gaussian:1.0"
    )
    assert relative_to_cwd(f"checkpoint:{cwd}/p.pt", cwd) == "checkpoint:p.pt"
    assert relative_to_cwd(f"ground-truth,{cwd}/m.pt", cwd) == "ground-truth,m.pt"
    # outside it, or a sibling whose name merely starts the same: kept absolute
    assert relative_to_cwd("/elsewhere/m.pt", cwd) == "/elsewhere/m.pt"
    assert relative_to_cwd(f"{cwd}-old/m.pt", cwd) == f"{cwd}-old/m.pt"
    assert relative_to_cwd("datasets/a.h5", cwd) == "datasets/a.h5"
    argv = ["/venv/bin/mbrl", "plan-eval", "--model", f"{cwd}/checkpoints/m.pt", "--out", "/tmp/r"]
    assert recorded_command(argv, cwd) == "mbrl plan-eval --model checkpoints/m.pt --out /tmp/r"


def test_artifact_metadata_records_the_relative_command(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(
        sys, "argv", ["/x/bin/mbrl", "collect", "--out", str(tmp_path / "logs" / "a.h5")]
    )
    meta = make_metadata("log", "point-mass-reach", {"config": {}})
    assert meta["command"] == "mbrl collect --out logs/a.h5"
