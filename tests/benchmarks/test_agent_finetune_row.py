"""benchmarks/agent.py's end-to-end `finetune` rows (issue 25 item 4): the --quick rows run and
their split of the wall time adds up; the split's exclusive timing counts a nested call once."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
TOLERANCE_S = 0.05  # the window's own clock reads beside the parts'


def _finetune_rows():
    """benchmarks/finetune_rows.py (benchmarks/ is scripts, not a package)."""
    spec = importlib.util.spec_from_file_location(
        "finetune_rows", ROOT / "benchmarks" / "finetune_rows.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_split_counts_nested_calls_once_and_moves_reported_parts():
    rows = _finetune_rows()
    split = rows.Split()

    class Work:
        def inner(self):
            time.sleep(0.02)
            return None

        def outer(self):
            time.sleep(0.02)
            self.inner()
            return {"planned": 0.01}

    work = Work()
    split.wrap(work, "inner", "replay")
    split.wrap(work, "outer", "actor", lambda result: {"planner": result["planned"]})
    work.outer()  # before the window: not counted
    assert all(v == 0.0 for v in split.seconds.values())
    split.start()
    started = time.perf_counter()
    work.outer()
    wall = time.perf_counter() - started
    split.end()
    work.outer()  # after the window: not counted
    s = split.seconds
    assert s["planner"] == 0.01
    assert s["replay"] >= 0.02 and s["actor"] >= 0.01 - 1e-9
    assert s["actor"] + s["planner"] + s["replay"] <= wall + 1e-6
    assert s["actor"] + s["planner"] + s["replay"] >= 0.04


def test_quick_finetune_rows_have_a_sane_split():
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    command = [
        sys.executable,
        str(ROOT / "benchmarks" / "agent.py"),
        *("--quick", "--rows", "finetune", "--threads", "1"),
        *("--precisions", "fp32", "--compile", "off", "--json"),
    ]
    done = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-2000:]
    rows = json.loads(done.stdout)["rows"]
    assert sorted(r["variant"] for r in rows) == ["mpc-mpo-bc", "mpo-bc"]
    for row in rows:
        assert row["row"] == "finetune" and row["task"] == "ant-walk-forward"
        assert row["env_steps"] >= 40 and row["learner_steps"] > 0
        assert row["env_steps_per_s"] > 0 and row["wall_s"] > 0
        split = row["split_s"]
        assert set(split) >= {"actor", "planner", "learner", "model", "replay", "other"}
        assert all(v >= -1e-6 for v in split.values()), split
        measured = sum(v for k, v in split.items() if k != "other")
        assert measured <= row["wall_s"] + TOLERANCE_S, (measured, row["wall_s"])
        assert abs(sum(split.values()) - row["wall_s"]) < 1e-6
        assert split["actor"] > 0 and split["learner"] > 0 and split["replay"] > 0
        assert Path(row["code"]) == ROOT / "mbrl_tools"  # the library this checkout holds
    by = {r["variant"]: r["split_s"] for r in rows}
    assert by["mpo-bc"]["planner"] == 0 and by["mpo-bc"]["model"] == 0
    assert by["mpc-mpo-bc"]["planner"] > 0 and by["mpc-mpo-bc"]["model"] > 0
