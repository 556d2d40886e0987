"""The agent's actors as local processes (`finetune --actors N`); `ray_backend.RayActors` on Ray.

Both offer one interface to the learner's loop (stages/finetune/loop.py):

    submit(w, index, version, weights)  start episode `index` on actor w with the learner's
                                        weights of that version
    receive() -> (w, version, episode)  the next finished episode (blocks)
    close()                             stop the actors

`ProcessActors(actor, n)` spawns n processes, each with its own copy of `actor` (an
`agents/mpo/actor.Actor` or `agents/mpc/actor.MPCActor`, pickled as its constructor
arguments), one torch thread each, fed through a queue per actor and answering through
one results queue. A process that dies stops the run with one line; actors die with
their parent (PR_SET_PDEATHSIG and a watchdog).
"""

from __future__ import annotations

import os
import pickle
import queue
from typing import Any

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.lifeline import spawn_context, workers_ignore_sigint
from mbrl_tools.runners.pool import _die_with_parent, _worker_parent_named


class ProcessActors:
    """n spawned actor processes; see the module docstring."""

    def __init__(self, actor: Any, n: int):
        context = (
            spawn_context()
        )  # spawn (torch and MuJoCo thread pools do not survive fork), bound to us
        self.results = context.Queue()
        self.jobs = [context.Queue() for _ in range(n)]
        blob = pickle.dumps(actor)  # unpickled (environment built) in the worker, after its set-up
        self.workers = [
            context.Process(
                target=_actor_worker,
                args=(w, blob, self.jobs[w], self.results, os.getpid()),
                daemon=True,
                name=f"mbrl-actor-{w}",
            )
            for w in range(n)
        ]
        with (
            workers_ignore_sigint(),
            _worker_parent_named(),
        ):  # inherited: they die with the parent while they import
            for p in self.workers:
                p.start()

    def submit(self, w: int, index: int, version: int, weights: Any) -> None:
        self.jobs[w].put((index, version, weights))

    def receive(self) -> tuple[int, int, Any]:
        while True:
            try:
                kind, w, payload = self.results.get(timeout=1.0)
                break
            except queue.Empty:
                dead = [p for p in self.workers if not p.is_alive()]
                if dead:
                    raise MbrlError(
                        f"actor process {dead[0].name} died (exit code {dead[0].exitcode})"
                    ) from None
        if kind == "error":
            raise MbrlError(f"actor {w} failed: {payload}")
        version, episode = payload
        return w, version, episode

    def close(self) -> None:
        for q in self.jobs:
            q.put(None)
        for p in self.workers:
            p.join(timeout=2.0)
            if p.is_alive():
                p.terminate()
                p.join(timeout=2.0)


def _actor_worker(worker: int, blob: bytes, jobs: Any, results: Any, parent_pid: int) -> None:
    """An actor process: run (index, version, weights) jobs until told to stop or orphaned."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it stops the actors
    _die_with_parent(parent_pid)
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)
    import torch

    torch.set_num_threads(1)
    actor = pickle.loads(blob)
    while True:
        try:
            job = jobs.get(timeout=1.0)
        except queue.Empty:
            continue
        if job is None:
            return
        index, version, weights = job
        try:
            episode = actor.run_episode(weights, index)
        except BaseException as exc:  # noqa: BLE001 - reported to the parent, which stops the run
            results.put(("error", worker, f"{type(exc).__name__}: {exc}"))
            return
        results.put(("episode", worker, (version, episode)))
