"""The Table 1 data recipe (results/table1-data/make_data.py) at a tiny size: the logs it plans
hold the transitions it says, each log names the policy file it came from with that file's
sha256, a log's recorded `mbrl collect` line makes the same episodes on its own, the proposal
data of a direction are its own sampled-policy and SMC logs, a rerun is
refused without --resume / --force, and --resume runs nothing that is already there."""

from __future__ import annotations

import importlib.util
import json
import shlex
import sys
from pathlib import Path

import numpy as np
import pytest

from mbrl_tools.core.artifacts import file_sha256
from mbrl_tools.data.logs import LogFile

ROOT = Path(__file__).resolve().parents[2]
POLICY = {
    d: ROOT / "checkpoints" / "ant-walk" / f"proposal-{d}.pt" for d in ("forward", "backward")
}


def _recipe():
    spec = importlib.util.spec_from_file_location(
        "make_data", ROOT / "results" / "table1-data" / "make_data.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _main(recipe, monkeypatch, argv: list[str]) -> int:
    monkeypatch.setattr(sys, "argv", ["make_data.py", *argv])
    return recipe.main()


TINY = [
    "--transitions",
    "80",
    "--episode-steps",
    "20",
    "--gaussian-share",
    "0.25",
    "--smc-share",
    "0.25",
    "--smc-samples",
    "4",
    "--smc-horizon",
    "2",
    "--forward",
    str(POLICY["forward"]),
    "--backward",
    str(POLICY["backward"]),
]


def test_full_size_plan_has_300k_per_direction_split_over_policies_and_levels(tmp_path):
    recipe = _recipe()
    args = recipe.parse(["--out", str(tmp_path / "d")])
    pols = {
        d: [{"path": f"p/{d}{i}.pt", "tag": f"{d}{i}"} for i in range(3)] for d in recipe.DIRECTIONS
    }
    parts = recipe.plan(args, pols)
    for d in recipe.DIRECTIONS:
        mine = [p for p in parts if p["direction"] == d]
        episodes = {p["level"]: 0 for p in mine}
        for p in mine:
            episodes[p["level"]] += p["episodes"]
        assert sum(episodes.values()) * args.episode_steps == 300_000
        assert episodes == {
            "gaussian": 30,
            "mean": 135,
            "sample": 135,
        }  # 10 % Gaussian, no SMC by default
        assert sorted(p["episodes"] for p in mine if p["level"] == "sample") == [45, 45, 45]
    assert len({p["seed"] for p in parts}) == len(parts)  # every log its own episodes
    assert len({p["path"] for p in parts}) == len(parts)


@pytest.mark.parametrize(
    "forward,message",
    [
        ([POLICY["backward"]], "a policy of task 'ant-walk-backward', given for ant-walk-forward"),
        (
            [POLICY["forward"]] * 2,
            "--forward: two policies with the same name ant-walk-proposal-forward",
        ),
        ([POLICY["forward"].with_name("missing.pt")], "missing.pt: no such policy file"),
    ],
    ids=["other-direction", "twice", "missing"],
)
def test_bad_policies_are_refused_in_one_line_before_any_work(
    tmp_path, monkeypatch, capsys, forward, message
):
    code = _main(
        _recipe(),
        monkeypatch,
        [
            "--out",
            str(tmp_path / "d"),
            "--forward",
            *map(str, forward),
            "--backward",
            str(POLICY["backward"]),
        ],
    )
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert message in err
    assert not (tmp_path / "d").exists()


@pytest.mark.parametrize(
    "args,message",
    [
        (
            ["--embodiment", "op3", "--directions", "forward", "--forward", str(POLICY["forward"])],
            "a policy of task 'ant-walk-forward', given for op3-walk-forward",
        ),
        (
            ["--directions", "forward,sideways"],
            "--directions: unknown or repeated directions ['sideways']",
        ),
        (
            ["--directions", "forward", "--backward", str(POLICY["backward"])],
            "--backward given, but backward is not among --directions",
        ),
    ],
    ids=["op3-given-an-ant-policy", "unknown-direction", "direction-left-out"],
)
def test_embodiment_and_directions_are_checked_before_any_work(
    tmp_path, monkeypatch, capsys, args, message
):
    code = _main(_recipe(), monkeypatch, ["--out", str(tmp_path / "d"), *args])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and message in err, err
    assert not (tmp_path / "d").exists()


def test_an_op3_plan_makes_one_directions_op3_logs(tmp_path):
    recipe = _recipe()
    args = recipe.parse(
        ["--out", str(tmp_path / "d"), "--embodiment", "op3", "--directions", "forward"]
    )
    parts = recipe.plan(args, {"forward": [{"path": "p/op3.pt", "tag": "op3"}]})
    assert {p["task"] for p in parts} == {"op3-walk-forward"}
    assert {p["direction"] for p in parts} == {"forward"}
    assert sum(p["episodes"] for p in parts) * args.episode_steps == 300_000


@pytest.mark.slow
def test_tiny_recipe_counts_parents_and_refusal(tmp_path, monkeypatch, capsys, mbrl):
    recipe = _recipe()
    out = tmp_path / "data"
    assert _main(recipe, monkeypatch, ["--out", str(out), *TINY]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    for d in recipe.DIRECTIONS:
        # 4 episodes x 20 steps: Gaussian, SMC, mean, sample (the Ant never terminates early)
        assert manifest["directions"][d]["transitions"] == 80
        assert manifest["directions"][d]["transitions_by_level"] == {
            "gaussian": 20,
            "smc": 20,
            "mean": 20,
            "sample": 20,
        }
        assert [Path(p).name for p in manifest["directions"][d]["proposal_data"]] == [
            f"ant-walk-proposal-{d}-smc.h5",
            f"ant-walk-proposal-{d}-sample.h5",
        ]
    assert len(manifest["logs"]) == 8 and manifest["model_data"] == [
        p["path"] for p in manifest["logs"]
    ]
    sha = {d: file_sha256(POLICY[d]) for d in POLICY}
    for part in manifest["logs"]:
        log = LogFile(part["path"])
        meta = log.metadata
        assert log.summary()["steps"] == part["transitions"] == 20
        assert (
            meta["policy"] == part["policy_spec"]
            and meta["task"] == f"ant-walk-{part['direction']}"
        )
        assert part["sha256"] == file_sha256(part["path"])
        parents = {(Path(p["path"]).resolve(), p["sha256"]) for p in meta["parents"]}
        if part["level"] == "gaussian":
            assert parents == set()
        else:  # the policy the episodes came from, by content
            assert parents == {(POLICY[part["direction"]].resolve(), sha[part["direction"]])}
    capsys.readouterr()

    # the recorded `mbrl collect` line of a log makes the same episodes on its own
    part = next(p for p in manifest["logs"] if p["level"] == "sample")
    argv = shlex.split(part["command"])[1:]
    argv[argv.index("--out") + 1] = str(tmp_path / "alone.h5")
    assert mbrl(*argv)[0] == 0
    alone, recipe_log = LogFile(tmp_path / "alone.h5").episode(0), LogFile(part["path"]).episode(0)
    np.testing.assert_array_equal(alone.actions, recipe_log.actions)
    np.testing.assert_array_equal(alone.rewards, recipe_log.rewards)

    before = {p["path"]: file_sha256(p["path"]) for p in manifest["logs"]}
    assert _main(recipe, monkeypatch, ["--out", str(out), *TINY]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pass --resume to continue it or --force to remake it" in err
    assert {p: file_sha256(p) for p in before} == before

    assert _main(recipe, monkeypatch, ["--out", str(out), *TINY, "--resume"]) == 0
    resumed = json.loads((out / "manifest.json").read_text())
    assert [p["ran_episodes"] for p in resumed["logs"]] == [0] * 8
    assert {p: file_sha256(p) for p in before} == before

    first = LogFile(manifest["logs"][3]["path"]).episode(0).actions.copy()
    assert _main(recipe, monkeypatch, ["--out", str(out), *TINY, "--force"]) == 0
    forced = json.loads((out / "manifest.json").read_text())
    assert [p["ran_episodes"] for p in forced["logs"]] == [1] * 8
    np.testing.assert_array_equal(LogFile(forced["logs"][3]["path"]).episode(0).actions, first)


OP3_EARLY = (
    ROOT / "results/op3-walk-agents/op3-walk-forward-mpo-bc-s0/snapshots/policy-00100026.pt"
)  # the OP3 walker at 100k env steps: it falls within a few dozen steps


def test_fill_tops_up_logs_whose_episodes_ended_early(tmp_path, monkeypatch, capsys):
    recipe = _recipe()
    base = ["--embodiment", "op3", "--directions", "forward", "--forward", str(OP3_EARLY)]
    base += ["--transitions", "600", "--episode-steps", "300", "--gaussian-share", "0"]
    assert _main(recipe, monkeypatch, ["--out", str(tmp_path / "plain"), *base]) == 0
    plain = json.loads((tmp_path / "plain" / "manifest.json").read_text())
    assert [p["episodes"] for p in plain["logs"]] == [1, 1]  # the policy's mean, then a sample
    assert all(p["terminated_episodes"] == 1 for p in plain["logs"])  # it fell
    assert plain["directions"]["forward"]["transitions"] < 600

    assert _main(recipe, monkeypatch, ["--out", str(tmp_path / "fill"), *base, "--fill"]) == 0
    filled = json.loads((tmp_path / "fill" / "manifest.json").read_text())
    for part, before in zip(filled["logs"], plain["logs"], strict=True):
        assert part["transitions"] >= 300 and part["episodes"] > 1, part
        assert part["episodes_in_log"] == part["episodes"] == part["ran_episodes"]
        # the first episode is the plain log's: filling adds episode indices, it changes none
        log, plain_log = LogFile(part["path"]), LogFile(before["path"])
        assert np.array_equal(log.episode(0).actions, plain_log.episode(0).actions)
        assert f"--episodes {part['episodes']} " in part["command"]  # the log remade in one collect
    capsys.readouterr()
