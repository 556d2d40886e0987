"""HDF5 logs: round trip, validation of foreign or damaged files, the sequence sampler."""

import re

import h5py
import numpy as np
import pytest

from mbrl_tools.core.artifacts import make_metadata
from mbrl_tools.data.episode import Episode
from mbrl_tools.data.logs import LogFile, LogWriter, load_episodes
from mbrl_tools.data.sampler import SequenceSampler, split_episodes
from mbrl_tools.envs.registry import make_task
from mbrl_tools.core.errors import MbrlError


def _fake_episode(spec, index, length, offset=0.0):
    """An episode whose values encode (episode, step) so windows can be checked."""
    t = np.arange(length + 1, dtype=np.float64)
    obs = {
        g.name: np.tile((index * 1000 + t + offset)[:, None], g.size).astype(np.float32)
        for g in spec.observation_groups
    }
    return Episode(
        index=index,
        seed=index,
        observations=obs,
        actions=np.tile((index * 1000 + t[:-1])[:, None], spec.action_size).astype(np.float32),
        rewards=np.ones(length, np.float32),
        discounts=np.ones(length, np.float32),
        log_probs=-np.ones(length, np.float32),
        physics_states=np.zeros((length + 1, spec.physics_state_size)),
        task_states=np.zeros((length + 1, spec.task_state_size)),
        info={"targets_reached": index},
    )


@pytest.fixture(scope="module")
def spec():
    return make_task("ant-walk-forward").spec


def _metadata(spec, task="ant-walk-forward"):
    return make_metadata("log", task, spec.to_json(), seeds={"base_seed": 0}, policy="gaussian:1.0")


def test_round_trip_keeps_every_field(tmp_path, spec):
    path = tmp_path / "log.h5"
    writer = LogWriter(path, _metadata(spec))
    written = [_fake_episode(spec, i, 5 + i) for i in range(3)]
    for episode in reversed(written):  # completion order need not be index order
        writer.write(episode)
    log = LogFile(path)
    assert len(log) == 3 and log.task == "ant-walk-forward" and log.spec == spec
    for original, read in zip(written, log.episodes()):
        assert read.index == original.index and read.length == original.length
        for name in (
            "actions",
            "rewards",
            "discounts",
            "log_probs",
            "physics_states",
            "task_states",
        ):
            np.testing.assert_array_equal(getattr(read, name), getattr(original, name))
        for group in original.observations:
            np.testing.assert_array_equal(read.observations[group], original.observations[group])
        assert read.info == original.info
    summary = log.summary()
    assert summary["episodes"] == 3 and summary["steps"] == 5 + 6 + 7
    assert summary["info_totals"]["targets_reached"] == 0 + 1 + 2
    assert summary["info_means"]["targets_reached"] == 1.0


def test_summary_info_means_and_totals_skip_nan(tmp_path, spec):
    """Per-episode rates (plan_ms is NaN in an episode without a planner step) average over
    the episodes that have them; a NaN must not turn the whole total into NaN."""
    path = tmp_path / "log.h5"
    writer = LogWriter(path, _metadata(spec))
    for i, plan_ms in enumerate((float("nan"), 30.0, 50.0)):
        episode = _fake_episode(spec, i, 4)
        episode.info["plan_ms"] = plan_ms
        writer.write(episode)
    summary = LogFile(path).summary()
    assert summary["info_means"]["plan_ms"] == 40.0
    assert summary["info_totals"]["plan_ms"] == 80.0


def test_existing_file_needs_resume_and_same_task(tmp_path, spec):
    path = tmp_path / "log.h5"
    LogWriter(path, _metadata(spec)).write(_fake_episode(spec, 0, 4))
    with pytest.raises(MbrlError, match="exists; pass --resume"):
        LogWriter(path, _metadata(spec))
    other = make_task("ant-walk-backward").spec
    with pytest.raises(MbrlError, match="cannot resume, its task is 'ant-walk-forward'"):
        LogWriter(path, _metadata(other, task="ant-walk-backward"), resume=True)
    assert LogWriter(path, _metadata(spec), resume=True).completed_indices() == {0}


def test_incomplete_episode_group_is_ignored_then_replaced_on_resume(tmp_path, spec):
    path = tmp_path / "log.h5"
    writer = LogWriter(path, _metadata(spec))
    writer.write(_fake_episode(spec, 0, 4))
    with h5py.File(path, "a") as f:  # what a kill during a write leaves behind
        f["episodes"].create_group("000001").create_dataset("actions", data=np.zeros((2, 8)))
    assert len(LogFile(path)) == 1
    assert LogWriter(path, _metadata(spec), resume=True).completed_indices() == {0}
    with h5py.File(path, "r") as f:
        assert list(f["episodes"]) == ["000000"]


def test_not_hdf5_truncated_and_foreign_files_get_one_line_errors(tmp_path, spec):
    text = tmp_path / "notes.h5"
    text.write_text("hello")
    with pytest.raises(MbrlError, match="not a readable HDF5 file"):
        LogFile(text)
    good = tmp_path / "good.h5"
    LogWriter(good, _metadata(spec)).write(_fake_episode(spec, 0, 50))
    truncated = tmp_path / "truncated.h5"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(MbrlError, match="damaged/truncated"):
        LogFile(truncated)
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f.create_dataset("images", data=np.zeros(3))
    with pytest.raises(MbrlError, match="not an mbrl-tools log.*images"):
        LogFile(foreign)
    other_version = tmp_path / "v99.h5"
    LogWriter(other_version, _metadata(spec)).write(
        _fake_episode(spec, 0, 5)
    )  # the file comes with its first episode
    with h5py.File(other_version, "a") as f:
        f.attrs["schema_version"] = 99
    with pytest.raises(MbrlError, match="schema version 99"):
        LogFile(other_version)
    with pytest.raises(MbrlError, match="no such file"):
        LogFile(tmp_path / "missing.h5")
    with pytest.raises(MbrlError) as info:
        LogFile(truncated)
    assert "\n" not in str(info.value)


def test_sampler_windows_stay_inside_episodes(spec):
    episodes = [_fake_episode(spec, i, length) for i, length in enumerate([3, 12, 9])]
    sampler = SequenceSampler(episodes, seq_len=10, seed=0)
    # Episode 0 has 4 observations (< 10): unused. Episodes 1, 2: 13-10+1=4 and 10-10+1=1 windows.
    assert sampler.num_windows == 4 + 1
    batch = sampler.sample(64)
    obs = batch.observations["joints_pos"][..., 0]
    assert obs.shape == (64, 10) and batch.actions.shape == (64, 9, 8)
    assert batch.rewards.shape == batch.discounts.shape == batch.log_probs.shape == (64, 9)
    episode_of = obs[:, 0] // 1000
    assert set(episode_of.tolist()) <= {1.0, 2.0}
    np.testing.assert_array_equal(np.diff(obs, axis=1), 1.0)  # consecutive steps, one episode
    np.testing.assert_array_equal(batch.actions[..., 0], obs[:, :-1])  # a_t sits beside s_t
    assert obs.dtype == np.float32


def test_sampler_refuses_short_episodes_and_split_is_by_episode(spec):
    episodes = [_fake_episode(spec, i, 3) for i in range(5)]
    with pytest.raises(MbrlError, match="no episode has 10 observations"):
        SequenceSampler(episodes, seq_len=10)
    train, val = split_episodes(episodes, 0.2, seed=0)
    assert len(train) == 4 and len(val) == 1
    assert {e.index for e in train}.isdisjoint({e.index for e in val})


def test_load_episodes_keeps_file_order_and_positions(tmp_path, spec):
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    for path, indices in ((a, (0, 1)), (b, (0, 1, 2))):
        writer = LogWriter(path, _metadata(spec))
        for i in indices:
            writer.write(_fake_episode(spec, i, 4 + i, offset=0.5 if path == b else 0.0))
    data = load_episodes([b, a], spec)
    assert data.spec == spec and data.files == [0, 0, 0, 1, 1]
    assert data.ids() == [[0, 0], [0, 1], [0, 2], [1, 0], [1, 1]]
    assert data.ids(data.episodes[3:4]) == [[1, 0]]
    assert data.episodes[0].observations["joints_pos"][0, 0] == 0.5  # b's first episode comes first
    assert load_episodes([a]).spec == spec  # no spec given: the log's own


def test_load_episodes_refusals_name_the_file(tmp_path, spec):
    good = tmp_path / "good.h5"
    LogWriter(good, _metadata(spec)).write(_fake_episode(spec, 0, 4))
    with pytest.raises(MbrlError, match="given twice"):
        load_episodes([good, tmp_path / "." / "good.h5"], spec)
    with pytest.raises(MbrlError, match="no log files given"):
        load_episodes([], spec)
    empty = tmp_path / "empty.h5"
    emptied = LogWriter(
        empty, _metadata(spec)
    )  # a log whose only episode was removed (a resumed run's)
    emptied.write(_fake_episode(spec, 0, 4))
    emptied.remove({0})
    with pytest.raises(MbrlError, match="no complete episodes in .*empty.h5"):
        load_episodes([empty], spec)
    walker = make_task("walker-walk").spec
    with pytest.raises(
        MbrlError, match=r"good.h5: log of task 'ant-walk-forward' does not fit task 'walker-walk'"
    ):
        load_episodes([good], walker)
    other = tmp_path / "walker.h5"
    LogWriter(other, _metadata(walker, task="walker-walk")).write(_fake_episode(walker, 0, 4))
    with pytest.raises(
        MbrlError, match=r"walker.h5: .*does not fit task 'ant-walk-forward'.*embodiment"
    ) as info:
        load_episodes([good, other])  # without a spec, every log must fit the first
    assert "\n" not in str(info.value)
    with pytest.raises(MbrlError, match="does not fit a proposal for 'walker-walk'"):
        load_episodes(
            [good], walker, groups="proprioceptive", purpose="a proposal for 'walker-walk'"
        )


def test_load_episodes_proprioceptive_reads_only_those_groups_of_any_task(tmp_path, spec):
    gttp = make_task("ant-gttp").spec  # the same body and actions, other task observations
    path = tmp_path / "gttp.h5"
    LogWriter(path, _metadata(gttp, task="ant-gttp")).write(_fake_episode(gttp, 0, 4))
    with pytest.raises(
        MbrlError, match="does not fit task 'ant-walk-forward'.*observation groups differ"
    ):
        load_episodes([path], spec)
    data = load_episodes([path], spec, groups="proprioceptive")
    assert set(data.episodes[0].observations) == {g.name for g in spec.proprio_groups}


@pytest.mark.parametrize(
    "damage, message",
    [
        (
            lambda g, name: _replace(
                g["observations"], name, lambda a: np.concatenate([a, a[:, :1]], axis=1)
            ),
            "observation group {name} has shape [9, {wide}], the log's spec says [9, {size}]",
        ),
        (
            lambda g, name: _replace(g["observations"], name, lambda a: a.astype(np.float64)),
            "observation group {name} is float64, the log's spec says float32",
        ),
        (
            lambda g, name: _replace(g, "actions", lambda a: a[:, :-1]),
            "actions has shape [8, 7], the log's spec says [8, 8]",
        ),
        (
            lambda g, name: _replace(g, "physics_states", lambda a: a.astype(np.float32)),
            "physics_states is float32",
        ),
    ],
)
def test_an_episode_whose_arrays_do_not_fit_the_spec_is_damaged(
    tmp_path, spec, mbrl, damage, message
):
    """Issue 30 case 13: one episode's group of the wrong width passed `data info` (exit 0, nothing
    damaged) and failed train-model with `unexpected ValueError`; now both name the episode and the array."""
    path = tmp_path / "log.h5"
    writer = LogWriter(path, _metadata(spec))
    for i in range(3):
        writer.write(_fake_episode(spec, i, 8))
    group = spec.observation_groups[0]
    with h5py.File(path, "r+") as f:
        damage(f["episodes"]["000001"], group.name)
    message = message.format(name=group.name, size=group.size, wide=group.size + 1)
    code, out, err = mbrl("data", "info", path)
    assert code == 2 and f"DAMAGED episode 000001: is damaged: {message}" in out, out
    assert "1 of 3 episodes are damaged" in err
    with pytest.raises(MbrlError, match=re.escape(f"{path}: episode 000001 is damaged: {message}")):
        load_episodes([path], spec)
    LogFile(path).episode(0)  # the others read as before


def _replace(parent, key, change):
    value = change(parent[key][()])
    del parent[key]
    parent.create_dataset(key, data=value)
