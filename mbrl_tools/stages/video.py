"""`mbrl video`: render episodes of any behaviour policy to an H.264 MP4.

Episodes run exactly as in `mbrl collect` (`runners.episode.EpisodeJob` seeds: episode i of
`--seed S` starts from the same state there and here) on the task's own environment;
after every control step the environment's MuJoCo model and data are rendered with
`mujoco.Renderer` from a camera that tracks the robot's torso (mjCAMERA_TRACKING), the
GTTP target pose is added to the scene as a translucent blue ghost
(`physics_env.GhostPhysics.add_ghost`), and Pillow writes an overlay: episode, step,
reward of the step and return so far.

Encoder: PyAV (`av`, the `[video]` extra). Its wheel bundles FFmpeg with libx264, so it
encodes H.264 / yuv420p MP4 (what browsers play, for `mbrl report`) in-process from numpy
frames, and decodes them again in tests, with no ffmpeg binary or subprocess pipe.

Headless OpenGL: `MUJOCO_GL` picks the backend when mujoco is first imported.
`rendering_backend()` tries the current one in this process, then EGL and OSMesa in
subprocesses; when another one works, the video is rendered in a child process started
with it. When none does, the error names the Debian packages to install.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any, Callable

import numpy as np

from mbrl_tools.core.artifacts import make_metadata
from mbrl_tools.envs.base import Environment, Task
from mbrl_tools.envs.registry import camera_distance
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.outputs import require, spec_parents, write_sidecar, writing

BACKENDS = ("egl", "osmesa")
GRID_RGBA = (0.15, 0.15, 0.15, 0.8)
GRID_HALF_SPAN = 8  # metres of floor grid around the robot
GL_PACKAGES = (
    "libegl1 and libegl-mesa0 (EGL) or libosmesa6 (OSMesa), e.g. apt-get install -y libosmesa6"
)
_TINY = "<mujoco><worldbody><geom size='1'/></worldbody></mujoco>"
_PROBE = (
    'import mujoco; r = mujoco.Renderer(mujoco.MjModel.from_xml_string("' + _TINY + '"), 16, 16); '
    "r.update_scene(mujoco.MjData(r.model)); r.render(); r.close()"
)


# -- OpenGL backend ----------------------------------------------------------------------


def _probe_here() -> str | None:
    """None when the backend this process uses can make a context, else the reason."""
    try:
        import mujoco

        renderer = mujoco.Renderer(mujoco.MjModel.from_xml_string(_TINY), 16, 16)
        renderer.update_scene(mujoco.MjData(renderer.model))
        renderer.render()
        renderer.close()
        return None
    except Exception as exc:  # noqa: BLE001 - any failure means 'not this backend'
        return f"{type(exc).__name__}: {exc}".splitlines()[0][:200]


def probe_backend(name: str, timeout: float = 60.0) -> str | None:
    """None when MUJOCO_GL=`name` makes a context in a fresh process, else the reason."""
    env = dict(os.environ, MUJOCO_GL=name, PYOPENGL_PLATFORM=name)
    try:
        done = subprocess.run(
            [sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=timeout
        )
    except subprocess.TimeoutExpired:
        return "timed out"
    if done.returncode == 0:
        return None
    lines = [line for line in done.stderr.strip().splitlines() if line.strip()]
    return (lines[-1] if lines else f"exit status {done.returncode}")[:200]


def rendering_backend() -> tuple[str, bool]:
    """(backend, usable in this process); raises naming the packages when none works."""
    current = os.environ.get("MUJOCO_GL") or "glfw"  # unset: mujoco picked its own default, GLFW
    failures = {}
    reason = _probe_here()
    if reason is None:
        return current, True
    failures[current] = reason
    for name in BACKENDS:
        if name in failures:
            continue
        reason = probe_backend(name)
        if reason is None:
            return name, False
        failures[name] = reason
    detail = "; ".join(f"{k}: {v}" for k, v in failures.items())
    raise MbrlError(f"no headless OpenGL backend works ({detail}); install {GL_PACKAGES}")


# -- frames ------------------------------------------------------------------------------


def torso_body(task: Task, model: Any) -> int:
    """The body the camera tracks: the embodiment's torso, else a body named *torso, else 1."""
    import mujoco

    body = getattr(task, "body", None)
    if body is not None and hasattr(body, "torso"):
        return int(body.torso)
    for i in range(model.nbody):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, i) or ""
        if name.split("/")[-1] == "torso":
            return i
    return 1 if model.nbody > 1 else 0


def _untextured_floor(model: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """(position, xy half-size) of the first plane geom without material, or None."""
    for i in range(model.ngeom):
        if model.geom_type[i] == 0 and model.geom_matid[i] < 0 and model.geom_rgba[i, 3] > 0:
            half = model.geom_size[i, :2].copy()
            half[half <= 0] = 1e6  # an infinite plane
            return model.geom_pos[i].copy(), half
    return None


class FrameRenderer:
    """Renders an `Environment`'s current state from a torso-tracking camera."""

    def __init__(
        self,
        env: Environment,
        width: int = 480,
        height: int = 360,
        *,
        ghost: bool = True,
        distance: float | None = None,
        azimuth: float = 135.0,
        elevation: float = -20.0,
    ):
        import mujoco

        if width < 16 or height < 16 or width % 2 or height % 2:
            raise MbrlError(
                f"video size must be even and at least 16x16 (H.264 yuv420p), got {width}x{height}"
            )
        self.env = env
        self.size = (width, height)
        model = env.model
        self._make_renderer()
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        self.camera.trackbodyid = torso_body(env.task, model)
        self.camera.fixedcamid = -1
        self.camera.distance = (
            distance if distance is not None else camera_distance(env.task.spec.name)
        )
        self.camera.azimuth = azimuth
        self.camera.elevation = elevation
        self.ghost = ghost
        self._font = None

    def _add_grid(self, scene: Any) -> None:
        """1 m lines on an untextured floor, so that walking shows against it."""
        import mujoco

        pos, half = self._floor
        centre = np.round(self.env.data.xpos[self.camera.trackbodyid, :2])
        lo = np.maximum(centre - GRID_HALF_SPAN, pos[:2] - half)
        hi = np.minimum(centre + GRID_HALF_SPAN, pos[:2] + half)
        identity = np.eye(3).ravel()
        for axis in (0, 1):
            other = 1 - axis
            for value in np.arange(np.ceil(lo[axis]), np.floor(hi[axis]) + 1):
                if scene.ngeom >= scene.maxgeom:
                    return
                size = np.zeros(3)
                size[axis], size[other], size[2] = 0.01, (hi[other] - lo[other]) / 2, 0.001
                centre_line = np.zeros(3)
                centre_line[axis], centre_line[other], centre_line[2] = (
                    value,
                    (hi[other] + lo[other]) / 2,
                    pos[2],
                )
                mujoco.mjv_initGeom(
                    scene.geoms[scene.ngeom],
                    int(mujoco.mjtGeom.mjGEOM_BOX),
                    size,
                    centre_line,
                    identity,
                    np.asarray(GRID_RGBA, dtype=np.float32),
                )
                scene.ngeom += 1

    def _make_renderer(self) -> None:
        import mujoco

        model = self._model = self.env.model
        width, height = self.size
        # The offscreen buffer bounds the image size; it is a rendering setting only.
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        self.renderer = mujoco.Renderer(model, height, width)
        self._floor = _untextured_floor(model)

    @property
    def has_ghost(self) -> bool:
        return getattr(self.env.physics, "ghost_qpos", None) is not None

    def render(self, ghost: bool | None = None) -> np.ndarray:
        """[height, width, 3] uint8 image of the current state."""
        if self.env.model is not self._model:  # composer recompiles the model on its first reset
            self.renderer.close()
            self._make_renderer()
        self.renderer.update_scene(self.env.data, camera=self.camera)
        if self._floor is not None:
            self._add_grid(self.renderer.scene)
        if (self.ghost if ghost is None else ghost) and self.has_ghost:
            self.env.physics.add_ghost(self.renderer.scene)
        return self.renderer.render().copy()

    def overlay(self, image: np.ndarray, lines: list[str]) -> np.ndarray:
        """The image with `lines` written in its top-left corner (white, black outline)."""
        from PIL import Image, ImageDraw, ImageFont

        height = image.shape[0]
        if self._font is None:
            size = max(9, height // 24)
            try:
                self._font = ImageFont.load_default(size=size)
            except TypeError:  # Pillow < 10.1 has one bitmap size
                self._font = ImageFont.load_default()
        picture = Image.fromarray(image)
        draw = ImageDraw.Draw(picture)
        draw.multiline_text(
            (6, 4),
            "\n".join(lines),
            font=self._font,
            fill=(255, 255, 255),
            stroke_width=max(1, height // 180),
            stroke_fill=(0, 0, 0),
        )
        return np.asarray(picture)

    def close(self) -> None:
        self.renderer.close()


# -- encoding ----------------------------------------------------------------------------


class VideoWriter:
    """H.264 MP4 via PyAV, written to a temporary file and renamed on close."""

    def __init__(self, path: str | Path, fps: float, width: int, height: int, comment: str = ""):
        av = require("av", "video", "mbrl video")
        require("PIL", "video", "mbrl video")
        self.path = Path(path)
        self.tmp = self.path.with_name(self.path.name + ".tmp")
        self.container = av.open(str(self.tmp), "w", format="mp4")
        if comment:
            self.container.metadata["comment"] = comment
        self.stream = self.container.add_stream(
            "libx264", rate=Fraction(fps).limit_denominator(1000)
        )
        self.stream.width, self.stream.height = width, height
        self.stream.pix_fmt = "yuv420p"
        self.stream.options = {"crf": "23", "preset": "medium"}
        self._av = av
        self.frames = 0

    def write(self, image: np.ndarray) -> None:
        frame = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
        for packet in self.stream.encode(frame):
            self.container.mux(packet)
        self.frames += 1

    def close(self) -> None:
        for packet in self.stream.encode():
            self.container.mux(packet)
        self.container.close()
        os.replace(self.tmp, self.path)

    def abort(self) -> None:
        try:
            self.container.close()
        finally:
            self.tmp.unlink(missing_ok=True)


def read_video(path: str | Path) -> tuple[np.ndarray, float]:
    """All frames [n, h, w, 3] uint8 and the frame rate of a video (tests, the report)."""
    av = require("av", "video", "reading a video")
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(stream)]
        rate = float(stream.average_rate or stream.base_rate or 0)
    return np.stack(frames) if frames else np.zeros((0, 0, 0, 3), np.uint8), rate


# -- the stage ---------------------------------------------------------------------------


@dataclass(frozen=True)
class VideoJob:
    task: str
    policy: str
    out: str
    episodes: int = 1
    seed: int = 0
    task_config: tuple = ()  # sorted (key, value) pairs: picklable for the child process
    width: int = 480
    height: int = 360
    ghost: bool = True
    overlay: bool = True
    distance: float | None = None
    azimuth: float = 135.0


def _render(
    job: VideoJob, progress: Callable[[int, int, str], None] | None = None
) -> dict[str, Any]:
    from mbrl_tools.agents.policy_specs import policy_from_spec
    from mbrl_tools.runners.episode import EpisodeJob, cached_task

    config = dict(job.task_config)
    task = cached_task(job.task, config)
    policy = policy_from_spec(job.policy, task)
    env = task.make_env(seed=0)
    frames_renderer = FrameRenderer(
        env, job.width, job.height, ghost=job.ghost, distance=job.distance, azimuth=job.azimuth
    )
    fps = 1.0 / task.spec.control_dt
    steps_total = job.episodes * task.spec.episode_steps
    writer = VideoWriter(
        job.out,
        fps,
        job.width,
        job.height,
        comment=f"mbrl video --task {job.task} --policy {job.policy} --seed {job.seed}",
    )
    episodes, done, start = [], 0, time.perf_counter()
    try:
        with writing(
            job.out
        ):  # a full disk while encoding: one line (in a child too), no .tmp left
            for index in range(job.episodes):
                env_seed, rng = EpisodeJob(job.task, config, job.policy, job.seed, index).seeds()
                timestep = env.reset(seed=env_seed)
                policy.reset(env)
                total, steps = 0.0, 0
                while not timestep.last():
                    action, _ = policy.act(env, timestep.observation, rng)
                    timestep = env.step(action)
                    total += timestep.reward
                    steps += 1
                    image = frames_renderer.render()
                    if job.overlay:
                        lines = [
                            f"{job.task}   episode {index + 1}/{job.episodes}",
                            f"step {steps}/{task.spec.episode_steps}   t {steps * task.spec.control_dt:.2f} s",
                            f"reward {timestep.reward:+.3f}   return {total:.2f}",
                        ]
                        image = frames_renderer.overlay(image, lines)
                    writer.write(image)
                    done += 1
                    if progress is not None:
                        progress(
                            done,
                            steps_total,
                            f"episode {index + 1}/{job.episodes} return {total:.1f}",
                        )
                info = env.episode_info()
                episodes.append(
                    {
                        "episode": index,
                        "seed": env_seed,
                        "return": total,
                        "length": steps,
                        "terminated": timestep.discount == 0.0,
                        **info,
                    }
                )
                if progress is not None:  # the episode may have ended early (a fall)
                    steps_total -= task.spec.episode_steps - steps
                    progress(
                        done, steps_total, f"episode {index + 1}/{job.episodes} return {total:.1f}"
                    )
            writer.close()
    except BaseException:
        writer.abort()
        raise
    finally:
        frames_renderer.close()
    return {
        "task_spec": task.spec.to_json(),
        "frames": writer.frames,
        "fps": fps,
        "episodes": episodes,
        "has_ghost": frames_renderer.has_ghost,
        "seconds": round(time.perf_counter() - start, 1),
    }


def _child(job: VideoJob, queue: Any) -> None:
    try:
        queue.put(
            (
                "ok",
                _render(
                    job,
                    lambda d, n, s: (
                        print(f"frame {d}/{n}: {s}", file=sys.stderr) if d % 100 == 0 else None
                    ),
                ),
            )
        )
    except MbrlError as exc:
        queue.put(("error", str(exc)))
    except BaseException as exc:  # noqa: BLE001 - reported to the parent as one line
        queue.put(("error", f"{type(exc).__name__}: {exc}"))


def _render_in_child(job: VideoJob, backend: str) -> dict[str, Any]:
    saved = {k: os.environ.get(k) for k in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    os.environ.update(MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
    try:
        context = multiprocessing.get_context("spawn")
        queue = context.Queue()
        process = context.Process(target=_child, args=(job, queue))
        process.start()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    status, payload = queue.get()
    process.join()
    if status == "error":
        raise MbrlError(payload)
    return payload


def make_video(
    job: VideoJob, progress: Callable[[int, int, str], None] | None = None
) -> dict[str, Any]:
    """Render `job` to `job.out` (+ sidecar); returns the summary written to the sidecar."""
    if job.episodes < 1:
        raise MbrlError(f"--episodes must be at least 1, got {job.episodes}")
    require("av", "video", "mbrl video")
    require("PIL", "video", "mbrl video")
    if Path(job.out).suffix.lower() != ".mp4":
        raise MbrlError(f"--out {job.out}: videos are written as .mp4")
    backend, here = rendering_backend()
    result = _render(job, progress) if here else _render_in_child(job, backend)
    returns = [e["return"] for e in result["episodes"]]
    metadata = make_metadata(
        "video",
        job.task,
        result.pop("task_spec"),
        seeds={"base_seed": job.seed},
        parents=spec_parents(job.policy),
        policy_spec=job.policy,
        file=str(job.out),
        gl_backend=backend,
        encoder="PyAV libx264 (H.264, yuv420p)",
        width=job.width,
        height=job.height,
        ghost=job.ghost,
        overlay=job.overlay,
        return_mean=float(np.mean(returns)),
        **result,
    )
    write_sidecar(job.out, json.loads(json.dumps(metadata)))
    return metadata
