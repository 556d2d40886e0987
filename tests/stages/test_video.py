"""`mbrl video`: a 10-frame MP4 that decodes to 10 different frames; the GTTP ghost shows."""

import json

import numpy as np
import pytest

pytest.importorskip("av")
pytest.importorskip("PIL")


@pytest.fixture(scope="module")
def backend():
    from mbrl_tools.core.errors import MbrlError
    from mbrl_tools.stages.video import rendering_backend

    try:
        return rendering_backend()
    except MbrlError as exc:  # .ci/run installs Mesa's EGL and OSMesa; elsewhere say why
        pytest.skip(str(exc))


def test_ten_frame_video_decodes_to_ten_different_frames(mbrl, backend, tmp_path):
    from mbrl_tools.stages.video import read_video

    out = tmp_path / "ant.mp4"
    code, stdout, err = mbrl(
        "video",
        "--task",
        "ant-walk-forward",
        "--policy",
        "gaussian:1.0",
        "--episode-steps",
        10,
        "--width",
        96,
        "--height",
        64,
        "--no-overlay",
        "--out",
        out,
    )
    assert code == 0, err
    frames, rate = read_video(out)
    assert frames.shape == (10, 64, 96, 3) and rate == pytest.approx(50.0)
    diffs = [np.abs(frames[i + 1].astype(int) - frames[i].astype(int)).mean() for i in range(9)]
    assert min(diffs) > 0.01, diffs  # the legs move in every frame
    side = json.loads((tmp_path / "ant.mp4.json").read_text())
    assert side["kind"] == "video" and side["frames"] == 10 and side["episodes"][0]["length"] == 10
    assert "command" in side and side["policy_spec"] == "gaussian:1.0" and side["parents"] == []


def test_overlay_and_ghost_change_the_image(backend):
    from mbrl_tools.envs.registry import make_task
    from mbrl_tools.stages.video import FrameRenderer

    if not backend[1]:
        pytest.skip("rendering needs a child process here")
    task = make_task("ant-gttp", episode_steps=5)
    env = task.make_env(0)
    env.reset(seed=3)
    renderer = FrameRenderer(env, 96, 64)
    assert renderer.has_ghost
    with_ghost, without = renderer.render(ghost=True), renderer.render(ghost=False)
    assert np.abs(with_ghost.astype(int) - without.astype(int)).sum() > 1000
    blue = lambda img: (img[..., 2].astype(int) - img[..., 0]).clip(0).sum()  # noqa: E731 - the ghost is blue
    assert blue(with_ghost) > blue(without)
    text = renderer.overlay(without, ["step 1", "return 0.0"])
    assert text.shape == without.shape and np.any(text != without)
    renderer.close()


def test_gttp_videos_differ_with_and_without_ghost(mbrl, backend, tmp_path):
    from mbrl_tools.stages.video import read_video

    args = (
        "video",
        "--task",
        "ant-gttp",
        "--policy",
        "gaussian:0.5",
        "--episode-steps",
        10,
        "--width",
        64,
        "--height",
        48,
        "--no-overlay",
    )
    assert mbrl(*args, "--out", tmp_path / "ghost.mp4")[0] == 0
    assert mbrl(*args, "--no-ghost", "--out", tmp_path / "plain.mp4")[0] == 0
    ghost, _ = read_video(tmp_path / "ghost.mp4")
    plain, _ = read_video(tmp_path / "plain.mp4")
    assert ghost.shape == plain.shape == (10, 48, 64, 3)
    assert all(np.abs(g.astype(int) - p.astype(int)).mean() > 0.5 for g, p in zip(ghost, plain))


def test_refusals(mbrl, tmp_path, monkeypatch):
    from mbrl_tools.core.errors import MbrlError
    from mbrl_tools.stages import video

    code, _, err = mbrl(
        "video",
        "--task",
        "ant-walk-forward",
        "--policy",
        "gaussian:1.0",
        "--out",
        tmp_path / "v.avi",
    )
    assert code == 2 and ".mp4" in err
    code, _, err = mbrl(
        "video",
        "--task",
        "ant-walk-forward",
        "--policy",
        "nonsense",
        "--episode-steps",
        2,
        "--out",
        tmp_path / "v.mp4",
    )
    assert code == 2 and "unknown policy spec" in err and not (tmp_path / "v.mp4").exists()
    monkeypatch.setattr(video, "_probe_here", lambda: "EGL: no display")
    monkeypatch.setattr(video, "probe_backend", lambda name, timeout=60.0: f"{name} failed")
    with pytest.raises(MbrlError, match="libosmesa6"):
        video.rendering_backend()


def test_renderer_follows_the_model_composer_recompiles_on_reset(backend):
    from mbrl_tools.envs.registry import make_task
    from mbrl_tools.stages.video import FrameRenderer

    if not backend[1]:
        pytest.skip("rendering needs a child process here")
    env = make_task("ant-walk-forward", episode_steps=5).make_env(0)
    renderer = FrameRenderer(env, 64, 48)  # before the first reset, as the stage does
    env.reset(seed=0)
    renderer.render()
    assert (
        renderer._model is env.model and renderer._floor is not None
    )  # the corridor floor gets its grid
    renderer.close()
