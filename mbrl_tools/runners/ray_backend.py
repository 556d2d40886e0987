"""The Ray backend: episodes as Ray tasks, the agent's actors as Ray actors.

Why Ray: a user with a cluster points the same commands at it (`--ray auto`) instead of
us writing a scheduler; Ray brings the object store (weights go to actors once per
version), task retries when a worker or node dies, and actor restarts.

`ray` is an optional dependency (`pip install -e '.[ray]'`), imported here only when a
command is given `--ray`. Addresses (`check_address`):

    local          a fresh local instance for this run (bound to 127.0.0.1, shut down after;
                   a watchdog, runners/reaper.py, ends it if the run is killed)
    auto           the cluster this machine joined (`ray start --head` / `ray start --address`)
    host:port      a cluster's head node (GCS address); a loopback one (127.0.0.1:PORT, a head
                   started with --node-ip-address=127.0.0.1) keeps this process on loopback too
    ray://host:port  a cluster through the Ray client

In a process that has already joined Ray (library use, the tests) that connection is used
and left open.

`map_tasks(fn, jobs, ...)`: like `pool.map_jobs`, (job, fn(job)) pairs in completion
order. Each job is one task of `cpus` CPUs (torch and MuJoCo get int(cpus) threads); a task
whose worker process or node dies is re-run by Ray (MAX_RETRIES), so only unfinished
episodes run again; an error raised by the job itself is not retried.

`RayActors(ray, actor, n, cpus, on_fault)`: n Ray actors, each a copy of the agent's actor
(`agents/mpo/actor.Actor` or `agents/mpc/actor.MPCActor`, rebuilt from its constructor
arguments). `submit(w, index, version, weights)` starts episode `index` on actor w with
the learner's weights of that version: they are put into the object store once per
version and an actor fetches them only when its version differs. `receive()` returns
(w, version, episode) of the next finished episode. An actor whose process dies is
restarted by Ray (MAX_RESTARTS) and its episode in flight runs again on the restarted
actor with the same weights version (`on_fault` is told); a dead actor past its restarts
stops the run with one line.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import re
import subprocess
import sys
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterator, TypeVar

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.runners.pool import with_threads

Job = TypeVar("Job")

INSTALL_HINT = "pip install -e '.[ray]'"
MAX_RETRIES = 3  # re-runs of a task whose worker process or node died
MAX_RESTARTS = 3  # restarts of an actor whose process died
LOCAL_OBJECT_STORE = (
    1 << 30
)  # bytes of shared memory of a local instance (Ray's default: 30% of RAM)
_HOST_PORT = re.compile(r"^(\[[0-9a-fA-F:]+\]|[A-Za-z0-9.-]+):[0-9]{1,5}$")


def check_address(address: str) -> str:
    """A valid --ray value (see the module docstring), or one line saying what is expected."""
    text = address.strip()
    rest = text[len("ray://") :] if text.startswith("ray://") else text
    if text in ("local", "auto") or _HOST_PORT.match(rest):
        return text
    raise MbrlError(f"--ray expects local, auto, HOST:PORT or ray://HOST:PORT, got {address!r}")


def on_loopback(address: str) -> bool:
    """`local`, or a cluster at a loopback address (127.x, localhost, ::1): all of it on this machine."""
    host = address[len("ray://") :] if address.startswith("ray://") else address
    host = host.rsplit(":", 1)[0].strip("[]")
    return address == "local" or host == "localhost" or host.startswith("127.") or host == "::1"


def import_ray(loopback: bool = False) -> Any:
    """The `ray` module, or one line saying how to install it."""
    if loopback and "ray" not in sys.modules:
        # This process's Ray node on the loopback interface: Ray otherwise rewrites 127.0.0.1 to
        # the machine's network address (and a local instance would listen there). Read at import.
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    try:
        import ray
    except ImportError:
        raise MbrlError(f"--ray needs Ray, which is not installed: {INSTALL_HINT}") from None
    return ray


def task_threads(cpus: float) -> int:
    """Threads a task or actor of `cpus` CPUs gives torch and MuJoCo."""
    return max(1, int(cpus))


@contextlib.contextmanager
def ray_session(address: str, num_cpus: int | None = None) -> Iterator[Any]:
    """Ray, joined for the block: a fresh local instance (`num_cpus` CPUs) or a cluster."""
    ray = import_ray(loopback=on_loopback(address))
    if ray.is_initialized():
        yield ray
        return
    kwargs: dict[str, Any] = {"logging_level": logging.WARNING}
    if address == "local":
        kwargs.update(
            address="local",
            num_cpus=max(num_cpus or 1, os.cpu_count() or 1),
            include_dashboard=False,
            object_store_memory=LOCAL_OBJECT_STORE,
        )
    else:
        kwargs["address"] = address
    reaper = None
    try:
        if address == "local":
            reaper = subprocess.Popen(
                [sys.executable, "-m", "mbrl_tools.runners.reaper", str(os.getpid())],
                stdin=subprocess.DEVNULL,
            )
        ray.init(**kwargs)
    except Exception as exc:  # noqa: BLE001 - Ray raises ConnectionError, RuntimeError, ValueError, ...
        _stop(reaper)
        what = (
            "start a local Ray instance"
            if address == "local"
            else f"connect to the Ray cluster at {address}"
        )
        raise MbrlError(f"--ray {address}: cannot {what}: {_first_line(exc)}") from None
    try:
        yield ray
    finally:
        ray.shutdown()
        _stop(reaper)


def _stop(process: subprocess.Popen | None) -> None:
    if process is not None and process.poll() is None:
        process.kill()
        process.wait()


def _first_line(exc: BaseException) -> str:
    lines = [line for line in str(exc).splitlines() if line.strip()]
    return f"{type(exc).__name__}: {lines[0] if lines else ''}"[:300]


def check_cpus(ray: Any, needed: float, what: str) -> None:
    """Refuse work the cluster can never schedule (it would wait forever)."""
    total = float(ray.cluster_resources().get("CPU", 0.0))
    if needed > total + 1e-9:
        raise MbrlError(f"--ray: {what} need {needed:g} CPUs, the Ray cluster has {total:g}")


# ---------------------------------------------------------------------------------- tasks

_THREADS_SET: list[int] = []


def _set_threads(threads: int) -> None:
    """torch's thread count in this Ray worker process (once; Ray reuses workers)."""
    if _THREADS_SET != [threads]:
        import torch

        torch.set_num_threads(threads)
        _THREADS_SET[:] = [threads]


def _run_task(fn: Callable[[Any], Any], job: Any, threads: int) -> Any:
    _set_threads(threads)
    return fn(job)


def map_tasks(
    fn: Callable[[Job], Any],
    jobs: list[Job],
    address: str,
    cpus: float = 1.0,
    in_flight: int | None = None,
) -> Iterator[tuple[Job, Any]]:
    """(job, fn(job)) pairs in completion order, each job a Ray task of `cpus` CPUs.

    `in_flight` caps the tasks submitted at once (None: all; Ray runs as many as the
    cluster's CPUs allow). Jobs that have a `threads` field get int(cpus) in it.
    """
    if not jobs:
        return
    threads = task_threads(cpus)
    local_cpus = math.ceil(
        cpus * (min(in_flight, len(jobs)) if in_flight else 1)
    )  # with the machine's cores
    with ray_session(address, local_cpus) as ray:
        check_cpus(ray, cpus, "--actor-cpus per task")
        remote = ray.remote(_run_task).options(
            num_cpus=cpus, max_retries=MAX_RETRIES, retry_exceptions=False
        )
        queued = list(jobs)
        pending: dict[Any, Any] = {}
        try:
            while queued or pending:
                while queued and (in_flight is None or len(pending) < in_flight):
                    job = with_threads(queued.pop(0), threads)
                    pending[remote.remote(fn, job, threads)] = job
                [ref], _ = ray.wait(list(pending), num_returns=1)
                job = pending.pop(ref)
                yield job, _get(ray, ref, f"episode {getattr(job, 'index', '?')}")
        finally:
            for ref in pending:  # a failure, Ctrl-C or a closed generator: stop the rest now
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)


def _get(ray: Any, ref: Any, what: str) -> Any:
    """ray.get, with the job's own error as one line and a lost worker named."""
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as exc:
        cause = exc.cause
        if isinstance(cause, MbrlError):
            raise MbrlError(str(cause)) from None
        raise MbrlError(f"{what} failed on Ray: {_first_line(cause)}") from None
    except ray.exceptions.RayError as exc:  # a worker or node lost more often than MAX_RETRIES
        raise MbrlError(
            f"{what}: lost on Ray after {MAX_RETRIES} retries: {_first_line(exc)}"
        ) from None


# --------------------------------------------------------------------------------- actors


def plain_weights(weights: Any) -> Any:
    """Published weights with every tensor as a CPU float32/int numpy array (zero-copy in the store)."""
    if isinstance(weights, dict):
        return {k: plain_weights(v) for k, v in weights.items()}
    if isinstance(weights, (list, tuple)):
        return type(weights)(plain_weights(v) for v in weights)
    if hasattr(weights, "detach") and hasattr(weights, "is_floating_point"):  # a torch tensor
        tensor = weights.detach().to("cpu")
        return (tensor.float() if tensor.is_floating_point() else tensor).numpy()
    return weights


class _RemoteActor:
    """What runs in a Ray actor process: one agent actor, its weights version, timings."""

    def __init__(self, actor: Any, threads: int):
        _set_threads(threads)
        self.actor = (
            actor  # unpickled: rebuilt from its constructor arguments (environment included)
        )
        self.version: int | None = None

    def run(self, index: int, version: int, box: list[Any]) -> tuple[int, Any, dict[str, float]]:
        """Episode `index` with weights `version`; box = [object ref], fetched only for a new version."""
        import ray

        start = time.perf_counter()
        fetch = version != self.version
        if fetch:
            self.actor.load_weights(_tensors(ray.get(box[0])))
            self.version = version
        pulled = time.perf_counter()
        episode = self.actor.run_episode(None, index)  # None: the weights just loaded
        done = time.perf_counter()
        return (
            version,
            episode,
            {"pulled": int(fetch), "pull_s": pulled - start, "episode_s": done - pulled},
        )

    def pid(self) -> int:
        return os.getpid()


def _tensors(weights: Any) -> Any:
    """Object-store arrays (read-only, zero-copy) as torch tensors of their own."""
    import numpy as np
    import torch

    if isinstance(weights, dict):
        return {k: _tensors(v) for k, v in weights.items()}
    if isinstance(weights, (list, tuple)):
        return type(weights)(_tensors(v) for v in weights)
    if isinstance(weights, np.ndarray):
        return torch.tensor(weights)  # a copy
    return weights


class RayActors:
    """n Ray actors running the agent's episodes; see the module docstring."""

    RETRY_S = 0.25  # between tries of an episode whose actor is restarting
    RESTART_TIMEOUT_S = 300.0  # an actor restarting for longer stops the run

    def __init__(
        self,
        ray: Any,
        actor: Any,
        n: int,
        cpus: float = 1.0,
        on_fault: Callable[[dict[str, Any]], None] | None = None,
    ):
        check_cpus(ray, n * cpus, f"--actors {n} x --actor-cpus {cpus:g}")
        self.ray, self.n = ray, n
        self.on_fault = on_fault or (lambda record: None)
        cls = ray.remote(_RemoteActor).options(
            num_cpus=cpus, max_restarts=MAX_RESTARTS, max_task_retries=0
        )
        self.handles = [cls.remote(actor, task_threads(cpus)) for _ in range(n)]
        self._published: tuple[int, Any] | None = None  # (version, object ref)
        self._in_flight: dict[Any, _Call] = {}
        self._retry: list[_Call] = []  # episodes whose actor is restarting, tried again at `due`
        self.restarts = [0] * n
        self.puts = 0  # weights versions put into the object store
        self.timings: list[
            dict[str, float]
        ] = []  # per episode: pulled, pull_s, episode_s, round_trip_s

    def submit(self, w: int, index: int, version: int, weights: Any) -> None:
        if self._published is None or self._published[0] != version:
            self._published = (version, self.ray.put(plain_weights(weights)))
            self.puts += 1
        self._start(_Call(w, index, version, self._published[1]))

    def _start(self, call: "_Call") -> None:
        call.started = time.perf_counter()
        ref = self.handles[call.w].run.remote(
            call.index, call.version, [call.weights]
        )  # a list: not fetched
        self._in_flight[ref] = call

    def receive(self) -> tuple[int, int, Any]:
        """(actor, weights version, episode) of the next episode to finish."""
        ray = self.ray
        if not self._in_flight and not self._retry:
            raise RuntimeError("receive() with no episode in flight")
        while True:
            now = time.perf_counter()
            for call in [c for c in self._retry if c.due <= now]:
                self._retry.remove(call)
                self._start(call)
            timeout = min(c.due for c in self._retry) - now if self._retry else None
            if not self._in_flight:
                time.sleep(max(timeout or 0.0, 0.0))
                continue
            ready, _ = ray.wait(list(self._in_flight), num_returns=1, timeout=timeout)
            if not ready:
                continue
            call = self._in_flight.pop(ready[0])
            try:
                version, episode, timing = ray.get(ready[0])
            except ray.exceptions.ActorDiedError as exc:  # out of restarts (or killed for good)
                raise MbrlError(
                    f"Ray actor {call.w} died and was not restarted (at most {MAX_RESTARTS} "
                    f"restarts): {_first_line(exc)}"
                ) from None
            except ray.exceptions.RayActorError as exc:  # its process died: Ray restarts the actor
                self._failed(call, exc)
                continue
            except ray.exceptions.RayTaskError as exc:
                cause = exc.cause
                message = str(cause) if isinstance(cause, MbrlError) else _first_line(cause)
                raise MbrlError(f"actor {call.w} failed: {message}") from None
            self.timings.append({**timing, "round_trip_s": time.perf_counter() - call.started})
            return call.w, version, episode

    def _failed(self, call: "_Call", exc: BaseException) -> None:
        """The episode's actor died (a fault, reported once) or is still restarting: try it again soon."""
        now = time.perf_counter()
        if call.since is None:
            call.since = now
            self.restarts[call.w] += 1
            self.on_fault(
                {
                    "actor": call.w,
                    "episode": call.index,
                    "weights_version": call.version,
                    "restarts": self.restarts[call.w],
                    "error": _first_line(exc),
                }
            )
        elif now - call.since > self.RESTART_TIMEOUT_S:
            raise MbrlError(
                f"Ray actor {call.w} did not come back within {self.RESTART_TIMEOUT_S:g} s: "
                f"{_first_line(exc)}"
            )
        call.due = now + self.RETRY_S
        self._retry.append(call)  # the same episode, the same weights version

    def pids(self) -> list[int]:
        return self.ray.get([h.pid.remote() for h in self.handles])

    def close(self) -> None:
        for ref in list(self._in_flight):
            with contextlib.suppress(Exception):
                self.ray.cancel(ref, force=True)
        for handle in self.handles:
            with contextlib.suppress(Exception):
                self.ray.kill(handle, no_restart=True)
        self._in_flight.clear()


@dataclass
class _Call:
    """One episode asked of an actor."""

    w: int
    index: int
    version: int
    weights: Any  # the object ref of that version's weights
    started: float = 0.0
    since: float | None = None  # when its actor was first found dead
    due: float = 0.0  # when to try again
