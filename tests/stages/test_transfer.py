"""`mbrl transfer`: model transfer (frozen / finetuned), proposal transfer (annealed 1 -> 0),
a walking model on a GTTP target (the target's integrator), refusals, run.json lineage."""

import json

import pytest
import torch

from mbrl_tools.agents.mpc.schedule import Linear, parse_schedule
from mbrl_tools.core.artifacts import file_sha256, load_checkpoint, save_checkpoint
from mbrl_tools.data.logs import LogFile
from mbrl_tools.envs.registry import make_task
from mbrl_tools.models.integration import task_integrators
from mbrl_tools.models.loading import load_model
from mbrl_tools.models.structure import ObsLayout
from mbrl_tools.stages.finetune import read_metrics
from mbrl_tools.stages.transfer import MODEL_FILE, _load_source_model

# Tiny: 30-step Ant episodes, SMC S 8 H 2, learning from 60 transitions at 4 env steps per update.
TINY = [
    "--episode-steps",
    "30",
    "--critic-hidden",
    "16,16",
    "--policy-hidden",
    "16,16",
    "--model-hidden",
    "16,16",
    "--batch-size",
    "8",
    "--sequence-length",
    "4",
    "--min-replay",
    "60",
    "--steps-per-update",
    "4",
    "--eval-every",
    "1000",
    "--eval-episodes",
    "1",
    "--metrics-every",
    "5",
    "--planner-samples",
    "8",
    "--planner-horizon",
    "2",
    "--model-eval-every",
    "1000",
    "--seed",
    "1",
]


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    """A tiny MPC+MPO+BC run on ant-walk-forward with a trained task-agnostic proposal."""
    from cli.main import main

    run = tmp_path_factory.mktemp("transfer") / "source"
    assert (
        main(
            [
                "finetune",
                "--task",
                "ant-walk-forward",
                "--variant",
                "mpc-mpo-bc",
                *TINY,
                "--train-proposal",
                "--steps",
                "90",
                "--out",
                str(run),
            ]
        )
        == 0
    )
    assert (run / "agent.pt").exists() and (run / "proposal.pt").exists()
    return run


def _model_state(run):
    return load_checkpoint(run / "agent.pt", "agent")["state"]["learner"]["model"]["model"]


def _carried(state):
    return {k: v for k, v in state.items() if not k.startswith("kinematics.") and k != "loss_std"}


def test_frozen_model_is_bit_identical_finetuned_one_changes_and_weight_anneals(
    mbrl, source, tmp_path
):
    runs = {}
    for mode in ("frozen", "finetune"):
        runs[mode] = tmp_path / mode
        code, out, err = mbrl(
            "transfer",
            "--task",
            "ant-walk-backward",
            "--from",
            source,
            f"--{mode}",
            "--anneal-steps",
            "10",
            *TINY,
            "--steps",
            "120",
            "--out",
            runs[mode],
        )
        assert code == 0, err
        assert "learner steps" in out
    start = torch.load(runs["frozen"] / MODEL_FILE, weights_only=False)["state"]["model"]
    frozen, tuned = _model_state(runs["frozen"]), _model_state(runs["finetune"])
    steps = load_checkpoint(runs["frozen"] / "agent.pt", "agent")["metadata"]["learner_steps"]
    assert steps >= 15
    record = json.loads((runs["frozen"] / "run.json").read_text())["transfer"]
    assert record["task_loss_scale"] == "carried over"  # walking -> walking: the same task group
    for k, v in _carried(start).items():
        assert torch.equal(frozen[k], v), k  # bit-identical after N learner steps
    assert any(not torch.equal(tuned[k], v) for k, v in _carried(start).items())
    # the transferred weights are the source's own proprioceptive networks
    src = _model_state(source)
    assert all(torch.equal(start[k], src[k]) for k in _carried(start))

    run = json.loads((runs["frozen"] / "run.json").read_text())
    schedule = parse_schedule(run["config"]["proposal_weight"])
    assert (
        schedule == Linear(1.0, 0.0, 10)
        and schedule(0) == 1.0
        and schedule(5) == 0.5
        and schedule(10) == 0.0
    )
    learner = [r for r in read_metrics(runs["frozen"] / "metrics.jsonl") if r["kind"] == "learner"]
    # each learner record is the mean over its 5 steps (--metrics-every) of w(k) = max(0, 1 - k/M), M = 10,
    # k the learner step just taken: the linear schedule from 1, and 0 from step M on
    for r in learner:
        n = r["learner_steps"]
        expected = sum(max(0.0, 1.0 - k / 10) for k in range(n - 4, n + 1)) / 5
        assert r["proposal_weight"] == pytest.approx(expected, abs=1e-12), r
    assert [r["learner_steps"] for r in learner][:3] == [5, 10, 15]
    episodes = [r for r in read_metrics(runs["frozen"] / "metrics.jsonl") if r["kind"] == "episode"]
    assert episodes[-1]["proposal_weight"] == 0.0
    # model.pt: the frozen networks as a dynamics checkpoint that plan-eval / model-eval / transfer load
    from mbrl_tools.models.loading import load_model

    exported, meta = load_model(runs["frozen"] / "model.pt")
    for k, v in _carried(start).items():
        assert torch.equal(exported.state_dict()[k], v), k
    assert meta["finetune"]["learner_steps"] == steps and meta["loss_std_refit"] == []
    assert "frozen --model" in meta["finetune"]["weights"] and meta["transfer"] == record


def test_lineage_in_run_json(mbrl, source, tmp_path):
    out = tmp_path / "t"
    assert (
        mbrl(
            "transfer",
            "--task",
            "ant-walk-backward",
            "--from",
            source,
            "--finetune",
            "--anneal-steps",
            "7",
            *TINY,
            "--steps",
            "60",
            "--out",
            out,
        )[0]
        == 0
    )
    t = json.loads((out / "run.json").read_text())["transfer"]
    assert (
        t["source_task"] == "ant-walk-forward"
        and t["mode"] == "finetune"
        and t["anneal_steps"] == 7
    )
    assert (
        t["model"]["sha256"] == file_sha256(source / "agent.pt")
        and t["model"]["task"] == "ant-walk-forward"
    )
    assert t["proposal"]["sha256"] == file_sha256(source / "proposal.pt")
    assert t["proposal"]["path"] == str(source / "proposal.pt")
    from mbrl_tools.stages.plots import load_run

    assert load_run(out).variant == "mpc-mpo-bc +finetune +proposal"  # its own curve in `mbrl plot`
    # the same lineage in the run's log (`mbrl data info`) and its checkpoints' metadata
    code, text, err = mbrl("data", "info", out / "episodes.h5")
    assert code == 0, err
    assert (
        "transfer: mpc-mpo-bc from task ant-walk-forward, model finetuned, proposal annealed over 7 "
        in text
    )
    assert (
        f"proposal: {source / 'proposal.pt'} (proposal, sha256 {t['proposal']['sha256'][:12]}...)"
        in text
    )
    assert f"model: {source / 'agent.pt'} (agent, sha256 {t['model']['sha256'][:12]}...)" in text
    for name, kind in (("agent.pt", "agent"), ("policy.pt", "proposal")):
        assert load_checkpoint(out / name, kind)["metadata"]["transfer"] == t, name


def test_model_only_from_a_run(mbrl, source, tmp_path):
    out = tmp_path / "m"
    assert (
        mbrl(
            "transfer",
            "--task",
            "ant-walk-backward",
            "--from",
            source,
            "--no-proposal",
            "--finetune",
            *TINY,
            "--steps",
            "60",
            "--out",
            out,
        )[0]
        == 0
    )
    run = json.loads((out / "run.json").read_text())
    assert run["transfer"]["proposal"] is None and run["config"]["proposal"] is None
    assert run["config"]["proposal_weight"] == "0" and run["config"]["freeze_model"] is False


def test_mpo_bc_with_proposal_transfer_does_not_plan(mbrl, source, tmp_path):
    out = tmp_path / "mpobc"
    code, _, err = mbrl(
        "transfer",
        "--task",
        "ant-walk-backward",
        "--variant",
        "mpo-bc",
        "--proposal",
        source / "proposal.pt",
        "--anneal-steps",
        "5",
        *TINY,
        "--steps",
        "90",
        "--out",
        out,
    )
    assert code == 0, err
    run = json.loads((out / "run.json").read_text())
    assert (
        run["p_plan"] == 0.0
        and run["transfer"]["variant"] == "mpo-bc"
        and run["transfer"]["model"] is None
    )
    assert (
        LogFile(out / "episodes.h5").metadata["policy"] == "mpo-actor:mpo-bc"
    )  # the variant it stands for
    episodes = [r for r in read_metrics(out / "metrics.jsonl") if r["kind"] == "episode"]
    assert all(r["planner_steps"] == 0 for r in episodes)
    assert not (out / "model.pt").exists()  # its (unused) model is not exported as if it planned


def test_walking_model_plans_on_gttp_through_the_targets_integrator(mbrl, source, tmp_path):
    out = tmp_path / "gttp"
    code, _, err = mbrl(
        "transfer",
        "--task",
        "ant-gttp",
        "--from",
        source,
        "--frozen",
        *TINY,
        "--steps",
        "90",
        "--out",
        out,
    )
    assert code == 0, err
    spec = make_task("ant-gttp", episode_steps=30).spec
    model, meta = load_model(out / MODEL_FILE, spec)
    assert model.kinematics is not None and meta["kinematics_trained"] is False
    record = json.loads((out / "run.json").read_text())["transfer"]
    assert record["kinematics"].startswith("new")
    new_groups = [g.name for g in spec.task_groups]  # none of them in the walking source
    assert meta["loss_std_refit"] == new_groups and record["task_loss_scale"] == {
        "fitted on the first target batch": new_groups
    }
    episodes = [r for r in read_metrics(out / "metrics.jsonl") if r["kind"] == "episode"]
    assert sum(r["planner_steps"] for r in episodes) > 0  # it planned on the GTTP task
    learner = [r for r in read_metrics(out / "metrics.jsonl") if r["kind"] == "learner"]
    assert all(
        r["kinematics_loss"] > 0 for r in learner
    )  # the new kinematics model learns under --frozen
    # the carried networks stayed frozen; the kinematics model did not
    start, end = model.state_dict(), _model_state(out)
    assert all(torch.equal(end[k], v) for k, v in _carried(start).items())
    assert any(not torch.equal(end[k], v) for k, v in start.items() if k.startswith("kinematics."))

    # one step on logged GTTP observations: proprioception as the walking model predicts it,
    # task observations in closed form from it (the GTTP integrator), not learned
    episode = next(LogFile(out / "episodes.h5").episodes())
    layout = ObsLayout.from_spec(spec)
    obs = layout.flatten({k: v[:5] for k, v in episode.observations.items()}).float()
    actions = torch.as_tensor(episode.actions[:5], dtype=torch.float32)
    walking, _ = _load_source_model(str(source / "agent.pt"), "agent", spec)
    with torch.no_grad():
        nxt = model.step(obs, actions)
        wl = walking.layout
        wobs = torch.cat(
            [obs[:, : layout.proprio_size], torch.zeros(5, wl.size - wl.proprio_size)], 1
        )
        torch.testing.assert_close(
            nxt[:, : layout.proprio_size], walking.step(wobs, actions)[:, : wl.proprio_size]
        )
        cur, nxt_p = (
            layout.unflatten(obs),
            layout.unflatten(nxt[:, : layout.proprio_size], proprio_only=True),
        )
        expected = {}
        for integrator in task_integrators(spec, model.integration_scheme, model.kinematics):
            expected.update(integrator(cur, nxt_p, spec.control_dt))
        got = layout.unflatten(nxt)
        for g in layout.task_groups:
            torch.testing.assert_close(got[g.name].reshape(5, -1), expected[g.name].reshape(5, -1))


def _one_line_error(result):
    code, _, err = result
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


def _misfit_copy(path, key, out):
    """A copy of checkpoint `path` whose task spec has one more dim in a proprioceptive group
    (key "groups") or a 9-dim action (key "action")."""
    blob = torch.load(path, weights_only=False)
    meta = json.loads(json.dumps(blob["metadata"]))
    spec = meta["task_spec"]
    if key == "groups":
        group = next(g for g in spec["observation_groups"] if g.get("proprioceptive"))
        group["shape"] = [group["shape"][0] + 1]
    else:
        spec["action_shape"] = [9]
    save_checkpoint(out, meta, blob["state"])
    return out


def test_refusals(mbrl, source, tmp_path):
    out = tmp_path / "x"
    base = ["--task", "ant-walk-backward", *TINY, "--steps", "60", "--out", out]
    cases = [
        (["--from", source, "--frozen", "--finetune"], "exclude each other"),
        (["--from", source], "needs --frozen"),
        (["--proposal", source / "proposal.pt", "--frozen"], "needs a model"),
        (["--model", source / "policy.pt", "--frozen"], "not a dynamics model"),
        (["--proposal", source / "agent.pt"], "expected 'proposal'"),
        (["--proposal", source / "policy.pt"], "not a task-agnostic proposal"),
        (["--from", tmp_path, "--frozen"], "not a run directory"),
        (["--variant", "mpo-bc", "--from", source, "--frozen"], "needs a model"),
        (["--variant", "mpo", "--proposal", source / "proposal.pt"], "must be one of"),
        (["--from", source, "--frozen", "--anneal-steps", "0"], "at least 1"),
        ([], "nothing to transfer"),
        (["--variant", "mpo-bc", "--from", source, "--no-proposal"], "nothing to transfer"),
        (["--proposal", source / "proposal.pt", "--no-proposal"], "--no-proposal only"),
    ]
    cases += [  # a --model / --proposal inside the target run
        (["--model", out / MODEL_FILE, "--frozen"], "is the target run itself"),
        (["--proposal", out / "proposal.pt"], "is the target run itself"),
    ]
    for extra, message in cases:
        assert message in _one_line_error(mbrl("transfer", *base, *extra)), extra
        assert not out.exists(), extra
    # the source is the target run itself
    assert "target run itself" in _one_line_error(
        mbrl(
            "transfer",
            "--task",
            "ant-walk-backward",
            "--from",
            source,
            "--frozen",
            *TINY,
            "--out",
            source,
        )
    )
    # another embodiment
    line = _one_line_error(
        mbrl(
            "transfer",
            "--task",
            "op3-walk-forward",
            "--from",
            source,
            "--frozen",
            *TINY,
            "--out",
            out,
        )
    )
    assert "embodiment" in line and not out.exists()
    # same embodiment, other proprioceptive groups / action spec: a proposal, and a dynamics model
    for option, path, extra in (
        ("--proposal", source / "proposal.pt", []),
        ("--model", "checkpoints/ant-walk/model.pt", ["--frozen"]),
    ):
        for key in ("groups", "action"):
            bad = _misfit_copy(path, key, tmp_path / f"bad-{option[2:]}-{key}.pt")
            line = _one_line_error(mbrl("transfer", *base, option, bad, *extra))
            assert ("shape differs" if key == "groups" else "action shape") in line, line
    assert not out.exists()


@pytest.mark.parametrize("task", ["ant-walk-backward", "ant-gttp"])
def test_shipped_checkpoints_load_through_transfer_and_resume(mbrl, tmp_path, task):
    out = tmp_path / "shipped"
    args = [
        "transfer",
        "--task",
        task,
        "--model",
        "checkpoints/ant-walk/model.pt",
        "--proposal",
        "checkpoints/ant-walk/proposal-forward.pt",
        "--frozen",
        "--anneal-steps",
        "5",
        *TINY,
        "--out",
        out,
    ]
    code, _, err = mbrl(*args, "--steps", "60")
    assert code == 0, err
    t = json.loads((out / "run.json").read_text())["transfer"]
    assert t["model"]["kind"] == "dynamics-model" and t["proposal"]["kind"] == "proposal"
    assert t["source_task"] == "ant-walk-forward"
    code, out_text, err = mbrl(*args, "--steps", "90", "--resume")
    assert code == 0, err
    assert "90 env steps" in out_text


def test_a_resume_refuses_a_source_that_changed_since_the_run_started(mbrl, source, tmp_path):
    import shutil

    proposal = tmp_path / "proposal.pt"
    shutil.copy(source / "proposal.pt", proposal)
    out = tmp_path / "r"
    args = [
        "transfer",
        "--task",
        "ant-walk-backward",
        "--variant",
        "mpo-bc",
        "--proposal",
        proposal,
        "--anneal-steps",
        "5",
        *TINY,
        "--out",
        out,
    ]
    assert mbrl(*args, "--steps", "60")[0] == 0
    blob = torch.load(proposal, weights_only=False)
    save_checkpoint(
        proposal, {**blob["metadata"], "note": "retrained"}, blob["state"]
    )  # other bytes, same path
    line = _one_line_error(mbrl(*args, "--steps", "90", "--resume"))
    assert f"{proposal}: changed since {out} started from it" in line, line


@pytest.fixture(scope="module")
def gttp_source(tmp_path_factory):
    """A tiny MPC+MPO+BC run on ant-gttp: a model with a kinematics model, and a proposal."""
    from cli.main import main

    run = tmp_path_factory.mktemp("transfer-gttp") / "source"
    assert (
        main(
            [
                "finetune",
                "--task",
                "ant-gttp",
                "--variant",
                "mpc-mpo-bc",
                *TINY,
                "--train-proposal",
                "--steps",
                "90",
                "--out",
                str(run),
            ]
        )
        == 0
    )
    return run


def test_gttp_to_gttp_carries_the_kinematics_model_and_gttp_to_walking_drops_it(
    mbrl, gttp_source, tmp_path
):
    """Same-task transfer (the paper's GTTP -> GTTP control) is allowed; a GTTP model on a walking
    target keeps its proprioceptive networks and loses the kinematics model it no longer needs."""
    same = tmp_path / "gttp"
    code, _, err = mbrl(
        "transfer",
        "--task",
        "ant-gttp",
        "--from",
        gttp_source,
        "--frozen",
        "--anneal-steps",
        "5",
        *TINY,
        "--steps",
        "60",
        "--out",
        same,
    )
    assert code == 0, err
    record = json.loads((same / "run.json").read_text())["transfer"]
    assert record["source_task"] == "ant-gttp" and record["kinematics"] == "carried over"
    assert record["task_loss_scale"] == "carried over"
    source_state, frozen = _model_state(gttp_source), _model_state(same)
    kinematics = [k for k in source_state if k.startswith("kinematics.")]
    assert kinematics and all(torch.equal(frozen[k], source_state[k]) for k in kinematics)
    assert all(
        torch.equal(frozen[k], source_state[k]) for k in _carried(source_state)
    )  # frozen: bit-identical

    walk = tmp_path / "walk"
    code, _, err = mbrl(
        "transfer",
        "--task",
        "ant-walk-backward",
        "--from",
        gttp_source,
        "--no-proposal",
        "--finetune",
        *TINY,
        "--steps",
        "60",
        "--out",
        walk,
    )
    assert code == 0, err
    record = json.loads((walk / "run.json").read_text())["transfer"]
    assert record["kinematics"] is None and record["source_task"] == "ant-gttp"
    start = torch.load(walk / MODEL_FILE, weights_only=False)["state"]["model"]
    assert not any(k.startswith("kinematics.") for k in start)
    assert all(torch.equal(start[k], source_state[k]) for k in _carried(start))


def test_a_run_directory_being_written_by_another_process_is_refused(mbrl, source, tmp_path):
    """One writer per run directory (issue 30): a live transfer has written its transfer-model.pt
    and holds the lock; a second transfer on that --out is refused and deletes nothing."""
    from mbrl_tools.core.outputs import OutputLock

    out = tmp_path / "x"
    out.mkdir()
    (out / MODEL_FILE).write_bytes(b"the live run's model")
    with OutputLock(out):
        line = _one_line_error(
            mbrl(
                "transfer",
                "--task",
                "ant-walk-backward",
                "--from",
                source,
                "--frozen",
                *TINY,
                "--steps",
                "60",
                "--out",
                out,
            )
        )
    assert "another mbrl process is writing it" in line, line
    assert [p.name for p in out.iterdir()] == [MODEL_FILE] and (
        out / MODEL_FILE
    ).read_bytes() == b"the live run's model"
