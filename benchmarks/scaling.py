"""Scaling on Ray vs the local pool: collect and agent throughput, and Ray's cost per episode.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/scaling.py [--task ant-walk-forward] [--episodes 8]
        [--episode-steps 250] [--agent-steps 2000] [--quick] [--json]

One local Ray instance (2 CPUs, 127.0.0.1; its start-up is reported, not counted), then:

  collect   env steps/s of `collect` (Gaussian policy) on the pool with 1 and 2 worker
            processes and on Ray with 1 and 2 tasks in flight, in steady state (from the
            moment every worker finished its first episode to the last episode); the
            rate with start-up included (spawning pool workers, Ray workers importing
            the task) beside it.
  agent     actor env steps/s of `finetune` (MPO, small networks so that the learner is not
            the bottleneck: rate limit 8 env steps per learner step) with 1 actor in-process,
            2 pool actor processes, and 1 and 2 Ray actors; measured between the second
            and the last episode (steady state, start-up excluded).
  overhead  per episode on Ray (RayActors, the paper's policy 256x256x256, new weights
            every episode as in the agent): the call round trip minus the episode
            itself (task submission, the episode back through the object store), the
            weight fetch from the object store, the weight put, as a fraction of one
            episode's time; and an empty task's round trip.
  learner   one MPO learner step at the paper's size (benchmarks/agent.py, 1 thread), for
            the estimate below.
  mpc-actor env steps/s of one MPC actor planning at every step (SMC S 250 H 10 over a
            learned Ant model, benchmarks/agent.py, 1 thread).

Timings are on a shared 2-core machine (other jobs run): compare ratios within one run.

Estimate at 64 actors (the paper's setup), from one run here (2026-12-14, 2 cores shared with
other training jobs, load 4-10; `OMP_NUM_THREADS=1 .venv/bin/python benchmarks/scaling.py`,
ant-walk-forward, 250-step episodes, 1 CPU per actor):

  Ray costs about 9 ms per episode: 6.2 ms for the call (submission, the 250-step episode
  back through the object store), 1.3 ms for an actor to fetch new weights and 1.9 ms for
  the learner to put them (the paper's 256x3 policy, 0.58 MB), 2.8% of a 338 ms episode
  (0.7% of a 1000-step one). A Gaussian-policy MPO actor runs ~720 env steps/s on its own
  core, so 64 would produce ~46k env steps/s; at the rate limit of 8 env steps per learner
  step that asks ~5,800 learner steps/s (0.17 ms per step), 184 episodes/s (agent.pt after
  each: 20 ms, 4.8 MB, i.e. 3.7 s of writing per second) and ~110 MB/s of weight fetches.
  No learner keeps that pace: a paper-size MPO step (batch 256 x T 10) took 1.6 s on one
  CPU thread here, so the rate limiter holds the actors to 8 x the learner's steps/s
  (~5 env steps/s with this learner) and 64 MPO actors would mostly wait; for them the
  learner (an accelerator, and a checkpoint every K episodes instead of every one) is what
  to scale, not the actors. MPC actors (SMC S 250, H 10, planning at every step) run ~9
  env steps/s each: 64 give ~580 env steps/s, ~73 learner steps/s (13.7 ms per step),
  2.3 episodes/s (agent.pt: 5% of the learner's time) and 1.4 MB/s of weights: Ray's
  overhead is then negligible, and a learner at ~14 ms per step (a GPU, not one CPU
  thread) would keep 64 planning actors busy. Throughput rows with 1 and 2 workers on
  this 2-core machine are bound by its shared cores (the learner runs beside the actors),
  so they show Ray costing about what the pool does, not the speed-up a cluster gives.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault(
    "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0"
)  # the local instance on 127.0.0.1 only
sys.path.insert(0, str(Path(__file__).resolve().parent))


def _steps_per_second(records: list[dict]) -> float:
    """Env steps/s between the second and the last episode record (steady state)."""
    episodes = [r for r in records if r["kind"] == "episode"]
    a, b = episodes[1], episodes[-1]
    return (b["env_steps"] - a["env_steps"]) / max(b["wall_time"] - a["wall_time"], 1e-9)


def rows_collect(args, address: str) -> list[dict]:
    from mbrl_tools.stages.collect import collect

    rows = []
    runs = [("pool", 1, None), ("pool", 2, None), ("ray", 1, address), ("ray", 2, address)]
    for backend, workers, ray in runs:
        if (
            ray is not None and workers == 1
        ):  # warm both Ray workers up first (imports, task), as on a running cluster
            with tempfile.TemporaryDirectory() as tmp:
                collect(
                    args.task,
                    "gaussian:1.0",
                    4,
                    Path(tmp) / "log.h5",
                    workers=2,
                    ray=ray,
                    task_config={"episode_steps": 50},
                )
        done: list[float] = []
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            collect(
                args.task,
                "gaussian:1.0",
                args.episodes,
                Path(tmp) / "log.h5",
                seed=1,
                workers=workers,
                ray=ray,
                task_config={"episode_steps": args.episode_steps},
                on_episode=lambda episode: done.append(time.perf_counter()),
            )
            seconds = time.perf_counter() - start
        k = max(workers, 1)  # from the k-th finished episode on: every worker is past its start-up
        steady = (len(done) - k) * args.episode_steps / max(done[-1] - done[k - 1], 1e-9)
        rows.append(
            {
                "row": "collect",
                "backend": backend,
                "workers": workers,
                "seconds": seconds,
                "env_steps_per_s": steady,
                "with_start_up": args.episodes * args.episode_steps / seconds,
            }
        )
        print_row(rows[-1], args)
    return rows


def rows_agent(args, address: str) -> list[dict]:
    from mbrl_tools.stages.finetune import FinetuneConfig, finetune, read_metrics

    base = dict(
        task=args.task,
        variant="mpo",
        steps=args.agent_steps,
        episode_steps=args.episode_steps,
        critic_hidden=(64, 64),
        policy_hidden=(64, 64),
        batch_size=32,
        sequence_length=5,
        min_replay=args.episode_steps,
        eval_every=10**9,
        eval_episodes=1,
        metrics_every=50,
    )
    rows = []
    for backend, actors, ray in [
        ("in-process", 1, None),
        ("pool", 2, None),
        ("ray", 1, address),
        ("ray", 2, address),
    ]:
        with tempfile.TemporaryDirectory() as tmp:
            result = finetune(FinetuneConfig(**base, actors=actors, ray=ray), Path(tmp) / "run")
            records = list(read_metrics(Path(tmp) / "run" / "metrics.jsonl"))
        rows.append(
            {
                "row": "agent",
                "backend": backend,
                "workers": actors,
                "seconds": result.seconds,
                "env_steps_per_s": _steps_per_second(records),
                "learner_steps": result.learner_steps,
            }
        )
        print_row(rows[-1], args)
    return rows


def rows_overhead(args, ray) -> list[dict]:
    """Ray's cost per episode, measured with RayActors on the agent's actor."""
    from mbrl_tools.agents.mpo.actor import Actor
    from mbrl_tools.runners.ray_backend import RayActors, plain_weights

    hidden = (256, 256, 256)  # the paper's policy
    actor = Actor(args.task, hidden, seed=0, task_config={"episode_steps": args.episode_steps})
    weights = {k: v.clone() for k, v in actor.policy.state_dict().items()}
    mb = sum(v.numel() * 4 for v in weights.values()) / 1e6
    group = RayActors(ray, actor, 1)
    try:
        group.submit(0, 0, 0, weights)  # warm-up: the actor builds its environment
        group.receive()
        puts = []
        for i in range(1, args.overhead_episodes + 1):
            weights = {
                k: v + 1e-6 for k, v in weights.items()
            }  # new weights each episode, as in the agent
            t = time.perf_counter()
            ray.put(plain_weights(weights))  # what submit does for a new version (measured apart)
            puts.append(time.perf_counter() - t)
            group.submit(0, i, i, weights)
            group.receive()
        timings = group.timings[1:]
    finally:
        group.close()
    episode = statistics.median(t["episode_s"] for t in timings)
    pull = statistics.median(t["pull_s"] for t in timings)
    call = statistics.median(t["round_trip_s"] - t["episode_s"] - t["pull_s"] for t in timings)
    put = statistics.median(puts)

    @ray.remote(num_cpus=1)
    def noop():
        return 0

    ray.get(noop.remote())
    empty = []
    for _ in range(50):
        t = time.perf_counter()
        ray.get(noop.remote())
        empty.append(time.perf_counter() - t)
    total = call + pull + put
    row = {
        "row": "overhead",
        "backend": "ray",
        "episode_steps": args.episode_steps,
        "weights_mb": mb,
        "episode_ms": 1e3 * episode,
        "call_ms": 1e3 * call,
        "weights_fetch_ms": 1e3 * pull,
        "weights_put_ms": 1e3 * put,
        "empty_task_ms": 1e3 * statistics.median(empty),
        "overhead_fraction": total / episode,
    }
    print_row(row, args)
    return [row]


def rows_learner(args) -> list[dict]:
    from agent import time_learner  # benchmarks/agent.py

    from mbrl_tools.agents.mpo.config import MPOConfig

    row = time_learner(MPOConfig(), "fp32", 1, 256, 10, warmup=1, steps=2 if args.quick else 4)
    row = {
        "row": "learner",
        "backend": "cpu, 1 thread",
        "preset": "paper",
        "step_ms": 1e3 / row["steps_per_s"],
    }
    print_row(row, args)
    return [row, row_checkpoint(args)]


def row_checkpoint(args) -> dict:
    """The learner's part of agent.pt at the paper's size, which finetune writes after every episode."""
    from agent import ant_spec

    from mbrl_tools.agents.mpo.config import MPOConfig
    from mbrl_tools.agents.mpo.learner import MPOLearner
    from mbrl_tools.core.artifacts import save_checkpoint

    learner = MPOLearner(ant_spec(), MPOConfig())
    times = []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "agent.pt"
        for _ in range(3):
            t = time.perf_counter()
            save_checkpoint(path, {"kind": "agent"}, {"learner": learner.state_dict()})
            times.append(time.perf_counter() - t)
        mb = path.stat().st_size / 1e6
    row = {
        "row": "checkpoint",
        "backend": "agent.pt",
        "preset": "paper",
        "mb": mb,
        "write_ms": 1e3 * statistics.median(times),
    }
    print_row(row, args)
    return row


def rows_mpc_actor(args) -> list[dict]:
    from agent import (
        rows_mpc_actor as measure,
    )  # benchmarks/agent.py: SMC S 250 H 10, p_plan 1, 1 thread

    row = measure(argparse.Namespace(quick=True, threads=[1], length=10, json=True))[0]
    row = {
        "row": "mpc-actor",
        "backend": "cpu, 1 thread",
        "preset": "S250H10 p_plan 1",
        "env_steps_per_s": row["steps_per_s"],
        "plan_ms": row["plan_ms"],
    }
    print_row(row, args)
    return [row]


def estimate(rows: list[dict], actors: int = 64, steps_per_update: int = 8) -> dict:
    """Actor throughput and learner load at `actors` Ray actors (1 CPU each), from the measured rows."""
    overhead = next(r for r in rows if r["row"] == "overhead")
    learner = next(r for r in rows if r["row"] == "learner")
    checkpoint = next(r for r in rows if r["row"] == "checkpoint")
    mpc = next((r for r in rows if r["row"] == "mpc-actor"), None)
    have = 1e3 / learner["step_ms"]
    out = {
        "actors": actors,
        "overhead_fraction": overhead["overhead_fraction"],
        "learner_steps_per_s_paper_size_1_cpu": have,
    }
    # per actor on its own core: the episode alone, plus Ray's per-episode costs
    rates = {"mpo": overhead["episode_steps"] / (overhead["episode_ms"] / 1e3)}
    if mpc is not None:
        rates["mpc"] = mpc["env_steps_per_s"]
    for name, rate in rates.items():
        per_actor = rate / (1 + overhead["overhead_fraction"])
        env = actors * per_actor
        episodes = env / overhead["episode_steps"]  # episodes/s arriving at the learner
        out[name] = {
            "per_actor_env_steps_per_s": per_actor,
            "env_steps_per_s": env,
            "learner_steps_per_s_needed": env / steps_per_update,
            "learner_step_ms_budget": 1e3 * steps_per_update / env,
            "rate_limited_env_steps_per_s": min(env, have * steps_per_update),
            "episodes_per_s": episodes,
            "weights_mb_per_s": episodes * overhead["weights_mb"],
            "checkpoint_share": episodes * checkpoint["write_ms"] / 1e3,
        }
    return out


def print_row(row: dict, args) -> None:
    if args.json:
        return
    cells = [
        f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items() if k != "row"
    ]
    print(f"{row['row']:9s} " + "  ".join(cells), flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="ant-walk-forward")
    parser.add_argument("--episodes", type=int, default=12)
    parser.add_argument("--episode-steps", type=int, default=250)
    parser.add_argument("--agent-steps", type=int, default=2500)
    parser.add_argument("--overhead-episodes", type=int, default=10)
    parser.add_argument("--quick", action="store_true", help="fewer episodes and steps")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if args.quick:
        args.episodes, args.episode_steps, args.agent_steps, args.overhead_episodes = 6, 100, 800, 5
    import torch

    torch.set_num_threads(1)
    import ray

    start = time.perf_counter()
    ray.init(
        address="local",
        num_cpus=2,
        include_dashboard=False,
        logging_level="warning",
        object_store_memory=512 << 20,
    )
    startup = time.perf_counter() - start
    rows = [{"row": "ray-start", "backend": "ray", "seconds": startup}]
    print_row(rows[0], args)
    try:
        address = ray.get_runtime_context().gcs_address
        rows += rows_collect(args, address)
        rows += rows_agent(args, address)
        rows += rows_overhead(args, ray)
    finally:
        ray.shutdown()
    rows += rows_learner(args)
    rows += rows_mpc_actor(args)
    est = estimate(rows)
    if args.json:
        print(json.dumps({"rows": rows, "estimate": est}, indent=2))
        return
    print("\n| row | backend | workers | env steps/s |\n|---|---|---|---|")
    for r in rows:
        if r["row"] in ("collect", "agent"):
            print(f"| {r['row']} | {r['backend']} | {r['workers']} | {r['env_steps_per_s']:.0f} |")
    o = next(r for r in rows if r["row"] == "overhead")
    print(
        f"\nRay per episode ({o['episode_steps']} steps, {o['episode_ms']:.0f} ms): call {o['call_ms']:.1f} ms, "
        f"weights fetch {o['weights_fetch_ms']:.1f} ms + put {o['weights_put_ms']:.1f} ms "
        f"({o['weights_mb']:.2f} MB), = {100 * o['overhead_fraction']:.2f}% of the episode; "
        f"empty task {o['empty_task_ms']:.1f} ms"
    )
    for name, label in (
        ("mpo", "MPO actors (Gaussian policy)"),
        ("mpc", "MPC actors (SMC S 250 H 10, p_plan 1)"),
    ):
        if name in est:
            e = est[name]
            print(
                f"\nAt {est['actors']} {label}: ~{e['env_steps_per_s']:,.0f} env steps/s "
                f"({e['per_actor_env_steps_per_s']:.1f} per actor); the learner must do "
                f"{e['learner_steps_per_s_needed']:,.1f} steps/s ({e['learner_step_ms_budget']:.1f} ms per step); "
                f"a paper-size step takes {1e3 / est['learner_steps_per_s_paper_size_1_cpu']:.0f} ms on 1 CPU "
                f"thread here, so the rate limiter would hold the actors to "
                f"~{e['rate_limited_env_steps_per_s']:,.0f} env steps/s. {e['episodes_per_s']:.1f} episodes/s "
                f"arrive ({e['weights_mb_per_s']:.1f} MB/s of weights fetched); agent.pt after each would "
                f"take {100 * e['checkpoint_share']:.0f}% of the learner's time"
            )


if __name__ == "__main__":
    main()
