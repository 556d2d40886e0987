"""Issue 16 behaviours on good input: lineage, valid JSON, no silent NaN, no overwrite,
one writer per artifact, workers that die with their parent, defaults that work on the
shipped checkpoints."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from checkpoint_copies import without_lineage
from mbrl_tools.core.artifacts import file_sha256
from mbrl_tools.core.errors import MbrlError

ROOT = Path(__file__).resolve().parents[2]
PROPOSAL = ROOT / "checkpoints" / "ant-walk" / "proposal-forward.pt"
MODEL = ROOT / "checkpoints" / "ant-walk" / "model.pt"


def _strict_json(text: str):
    def refuse(name):
        raise AssertionError(f"bare {name} in JSON")

    return json.loads(text, parse_constant=refuse)


def test_json_output_is_valid_json_with_null_for_non_finite():
    from mbrl_tools.core.outputs import dumps_json

    doc = _strict_json(
        dumps_json({"a": float("nan"), "b": [np.float32(np.inf), 1.5], "c": {"d": -math.inf}})
    )
    assert doc == {"a": None, "b": [None, 1.5], "c": {"d": None}}


def test_plan_eval_lineage_valid_json_and_never_overwrites(mbrl, tmp_path):
    out = tmp_path / "r.json"
    args = [
        "plan-eval",
        "--task",
        "ant-walk-forward",
        "--planner",
        "none",
        "--proposal",
        PROPOSAL,
        "--episodes",
        "1",
        "--episode-steps",
        "3",
        "--out",
        out,
    ]
    code, _, err = mbrl(*args)
    assert code == 0, err
    doc = _strict_json(out.read_text())
    assert doc["metadata"]["parents"] == [
        {"path": str(PROPOSAL), "kind": "proposal", "sha256": file_sha256(PROPOSAL)}
    ]
    before = out.read_bytes()
    start = time.perf_counter()
    code, _, err = mbrl(*args)
    assert code == 2 and "exists; pass --force" in err and out.read_bytes() == before
    assert time.perf_counter() - start < 5  # refused before any episode ran
    assert mbrl(*args, "--force")[0] == 0


def test_markdown_says_when_particles_were_non_finite():
    from mbrl_tools.stages.plan_eval import to_markdown

    row = {
        "label": "learned model + SMC, Gaussian proposal",
        "planner": "smc",
        "samples": 4,
        "horizon": 2,
        "temperature": 0.1,
        "return": {"mean": 1.0, "stderr": None},
        "length": {"mean": 3, "stderr": None},
        "planning_ms_per_action": {"mean": 1.0, "stderr": None},
        "best_of_label": True,
        "nonfinite_particles": 12,
        "planner_fallbacks": 3,
    }
    text = to_markdown(
        {"task": "ant-walk-forward", "episodes_per_row": 1, "rows": [row], "best_row": 0}
    )
    assert (
        "Warning" in text
        and "12 non-finite particle(s)" in text
        and "fell back to the proposal at 3 step(s)" in text
    )


def test_collect_with_a_checkpoint_policy_records_it_as_parent(mbrl, tmp_path):
    from mbrl_tools.data.logs import LogFile

    out = tmp_path / "log.h5"
    code, _, err = mbrl(
        "collect",
        "--task",
        "ant-walk-forward",
        "--policy",
        f"checkpoint:{PROPOSAL}",
        "--episodes",
        "1",
        "--episode-steps",
        "3",
        "--out",
        out,
    )
    assert code == 0, err
    parents = LogFile(out).metadata["parents"]
    assert [(p["path"], p["sha256"]) for p in parents] == [(str(PROPOSAL), file_sha256(PROPOSAL))]


def test_collect_that_fails_leaves_no_stub(mbrl, tmp_path, monkeypatch):
    import mbrl_tools.stages.collect as stage

    def broken(job):
        raise MbrlError("episode 0 failed: PhysicsError: simulation unstable")

    monkeypatch.setattr(stage, "run_episode", broken)
    out = tmp_path / "log.h5"
    code, _, err = mbrl(
        "collect",
        "--task",
        "ant-walk-forward",
        "--episodes",
        "1",
        "--episode-steps",
        "3",
        "--out",
        out,
    )
    assert code == 2 and err.count("\n") == 1 and "PhysicsError" in err
    assert not out.exists()  # the rerun is not refused as "exists"


def test_model_eval_of_the_shipped_model_without_its_training_log(mbrl, tmp_path):
    model = without_lineage(MODEL, "dynamics-model", tmp_path / "shipped-model.pt")
    log = tmp_path / "new.h5"
    assert (
        mbrl(
            "collect",
            "--task",
            "ant-walk-forward",
            "--episodes",
            "1",
            "--episode-steps",
            "12",
            "--out",
            log,
        )[0]
        == 0
    )
    code, out, err = mbrl(
        "model-eval",
        "--model",
        model,
        "--data",
        log,
        "--horizon",
        "3",
        "--windows",
        "5",
        "--device",
        "cpu",
    )
    assert code == 0, err
    assert "structured" in out and "no-change" in out
    assert "plain-MLP baseline skipped" in err and "--train-data" in err
    code, out, err = mbrl(
        "model-eval",
        "--model",
        model,
        "--data",
        log,
        "--horizon",
        "3",
        "--windows",
        "5",
        "--device",
        "cpu",
        "--json",
    )
    assert code == 0 and _strict_json(out)["plain_mlp_baseline"] is None


def test_tasks_table_never_truncates_task_names(mbrl, monkeypatch):
    from mbrl_tools.envs.registry import task_names

    monkeypatch.setenv("COLUMNS", "80")
    code, out, _ = mbrl("tasks")
    assert code == 0 and "…" not in out.split("\n")[3]
    for name in task_names():
        if name.startswith(("ant-", "walker-")):
            assert name in out


def test_one_writer_per_artifact(tmp_path):
    from mbrl_tools.core.outputs import OutputLock

    target = tmp_path / "m.pt"
    with OutputLock(target):
        with pytest.raises(MbrlError, match="another mbrl process is writing"):
            with OutputLock(target):
                pass
    with OutputLock(target):  # released: the next run may write
        pass


def test_checkpoint_temp_names_are_unique(tmp_path, monkeypatch):
    from mbrl_tools.core import artifacts

    seen = []
    real = artifacts.os.replace

    def spy(src, dst):
        seen.append(Path(src).name)
        real(src, dst)

    monkeypatch.setattr(artifacts.os, "replace", spy)
    for _ in range(2):
        artifacts.save_checkpoint(tmp_path / "m.pt", {"kind": "x"}, {})
    assert len(set(seen)) == 2 and not list(tmp_path.glob("*.tmp"))


def test_training_stops_on_the_first_non_finite_loss():
    from mbrl_tools.training.loop import LoopConfig, TrainingLoop

    class Trainable:
        n = 0

        def step(self, batch):
            self.n += 1
            return {"train_loss": float("nan") if self.n == 3 else 1.0}

        def state_dict(self):
            return {}

        def load_state_dict(self, state):
            pass

    loop = TrainingLoop(
        Trainable(),
        lambda: None,
        LoopConfig(steps=10, eval_every=2),
        evaluate=lambda: {"validation_loss": 1.0},
    )
    with pytest.raises(
        MbrlError, match=r"training step 3: train_loss is nan .*last good evaluation \(step 2\)"
    ):
        loop.run()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_workers_die_with_their_parent(tmp_path):
    script = (
        "import os, sys, time\n"
        "from mbrl_tools.runners.pool import map_jobs\n"
        "print(os.getpid(), flush=True)\n"
        "for _ in map_jobs(time.sleep, [60, 60], 2): pass\n"
    )
    parent = subprocess.Popen(
        [sys.executable, "-c", script],
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    pid = int(parent.stdout.readline())

    def children() -> list[int]:
        out = []
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                fields = stat.read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(stat.parent.name))
        return out

    deadline = time.time() + 60
    while len(children()) < 3 and time.time() < deadline:  # 2 workers + the resource tracker
        time.sleep(0.2)
    workers = children()
    assert len(workers) >= 2
    os.kill(pid, signal.SIGKILL)
    parent.wait()
    deadline = time.time() + 10
    while time.time() < deadline and any(
        Path(f"/proc/{w}").exists()
        and "Z" not in Path(f"/proc/{w}/stat").read_text().rsplit(")", 1)[1][:3]
        for w in workers
    ):
        time.sleep(0.2)
    alive = [
        w
        for w in workers
        if Path(f"/proc/{w}").exists()
        and "Z" not in Path(f"/proc/{w}/stat").read_text().rsplit(")", 1)[1][:3]
    ]
    assert not alive, f"workers {alive} outlived their parent"


def test_a_full_disk_during_collect_is_one_line_and_keeps_finished_episodes(
    mbrl, tmp_path, monkeypatch
):
    import errno

    import mbrl_tools.data.logs as logs

    out = tmp_path / "log.h5"
    base = [
        "collect",
        "--task",
        "ant-walk-forward",
        "--episodes",
        "2",
        "--episode-steps",
        "3",
        "--out",
        out,
    ]
    real = logs.LogWriter._write
    calls = []

    def full(f, episode):
        calls.append(episode.index)
        if len(calls) > 1:
            raise OSError(errno.ENOSPC, "No space left on device")
        real(f, episode)

    monkeypatch.setattr(logs.LogWriter, "_write", staticmethod(full))
    code, _, err = mbrl(*base)
    last = err.strip().splitlines()[-1]
    assert code == 2 and err.count("error:") == 1 and "Traceback" not in err
    assert (
        last.startswith(f"error: no space left on device writing {out}")
        and "1 finished episode kept" in last
    )
    monkeypatch.setattr(logs.LogWriter, "_write", staticmethod(real))
    assert logs.LogFile(out).__len__() == 1
    code, _, err = mbrl(*base, "--resume")
    assert code == 0, err
    assert len(logs.LogFile(out)) == 2
