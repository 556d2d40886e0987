"""The long commands' progress (cli/progress.py): time left from the rate so far (a --resume
counted from its resume point), a bar on a terminal and throttled plain lines elsewhere."""

from __future__ import annotations

import io
import json
import os
import pty
import subprocess
import sys
from pathlib import Path

import pytest
from rich.console import Console

from cli.progress import (
    BAR,
    PLAIN,
    Reporter,
    choose_mode,
    format_duration,
    plain_interval,
    rate_so_far,
    time_left,
    training_callback,
)

ROOT = Path(__file__).resolve().parents[2]


class Clock:
    """A clock the test moves by hand."""

    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


class Stream:
    def __init__(self, tty: bool) -> None:
        self.tty = tty

    def isatty(self) -> bool:
        return self.tty


def plain(total, *, start=0, interval=60.0, percent=10.0, unit="steps"):
    clock, lines = Clock(), []
    reporter = Reporter(
        "job",
        total,
        unit,
        start=start,
        mode=PLAIN,
        interval=interval,
        percent=percent,
        clock=clock,
        write=lines.append,
    )
    return reporter, clock, lines


# -- the arithmetic -------------------------------------------------------------------------


def test_extend_adds_work_learned_of_later_to_the_total_and_the_time_left():
    reporter, clock, _ = plain(30, unit="episodes")
    clock.t += 30.0
    reporter.update(30)  # the rows' episodes: done at 1 per second
    assert reporter.eta() == 0.0
    reporter.extend(10)  # then the near-optimal agent's
    assert reporter.summary().startswith("30/40 episodes (75%)")
    assert reporter.eta() == pytest.approx(10.0)


def test_known_rates_give_the_known_time_left():
    assert rate_so_far(500, 0, 10.0) == 50.0
    assert time_left(500, 1000, 50.0) == 10.0
    assert (
        time_left(1000, 1000, None) == 0.0 and time_left(1200, 1000, 5.0) == 0.0
    )  # done (an episode past)
    assert time_left(10, 1000, None) is None and time_left(10, 1000, 0.0) is None
    assert rate_so_far(0, 0, 10.0) is None and rate_so_far(5, 0, 0.0) is None
    reporter, clock, _ = plain(1000)
    clock.t += 20.0
    reporter.update(250)
    assert reporter.rate() == pytest.approx(12.5) and reporter.eta() == pytest.approx(60.0)
    assert "250/1,000 steps (25%)" in reporter.summary() and "ETA 1m00s" in reporter.summary()


def test_a_resumed_run_counts_from_its_resume_point():
    reporter, clock, _ = plain(1000, start=600)  # 600 steps done by an earlier process
    clock.t += 10.0
    reporter.update(800)  # 200 steps in 10 s: 20 steps/s, 200 left: 10 s (not 800/10 = 80 steps/s)
    assert reporter.rate() == pytest.approx(20.0) and reporter.eta() == pytest.approx(10.0)
    assert reporter.fraction() == pytest.approx(0.8)


def test_without_a_start_the_first_update_starts_the_clock():
    reporter = Reporter(
        "job", 900, "steps", mode=PLAIN, clock=(clock := Clock()), write=lambda _: None
    )
    clock.t += 100.0  # setup (a checkpoint read) before the first step: not counted
    reporter.update(601)  # a resumed training run's first step
    assert reporter.rate() is None and reporter.eta() is None
    clock.t += 10.0
    reporter.update(701)
    assert reporter.rate() == pytest.approx(10.0) and reporter.eta() == pytest.approx(19.9)


def test_a_stage_rate_is_used_when_given():
    reporter, clock, _ = plain(10_000, start=0)
    clock.t += 1.0
    reporter.update(
        1000, rate=50.0
    )  # finetune's env steps/s, measured by the stage since its start
    assert reporter.eta() == pytest.approx(180.0)


@pytest.mark.parametrize(
    "seconds, text",
    [
        (None, "?"),
        (float("nan"), "?"),
        (0, "0s"),
        (42.4, "42s"),
        (185, "3m05s"),
        (7620, "2h07m"),
        (100800, "1d04h"),
    ],
)
def test_durations_read_short(seconds, text):
    assert format_duration(seconds) == text


# -- which display ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "tty, env, mode",
    [
        (True, {}, BAR),
        (False, {}, PLAIN),
        (True, {"CI": "true"}, PLAIN),
        (True, {"CI": "1"}, PLAIN),
        (True, {"CI": "0"}, BAR),
        (True, {"CI": ""}, BAR),
        (True, {"TERM": "dumb"}, PLAIN),
        (False, {"MBRL_PROGRESS": "bar"}, BAR),
        (True, {"MBRL_PROGRESS": "plain"}, PLAIN),
        (True, {"CI": "1", "MBRL_PROGRESS": "bar"}, BAR),
    ],
)
def test_a_bar_on_a_terminal_plain_lines_in_logs_and_under_ci(tty, env, mode):
    assert choose_mode(Stream(tty), env) == mode


def test_a_stream_without_isatty_gets_plain_lines():
    assert choose_mode(object(), {}) == PLAIN


def test_the_plain_interval_comes_from_the_environment():
    assert plain_interval({}) == 60.0 and plain_interval({"MBRL_PROGRESS_SECONDS": "5"}) == 5.0
    assert plain_interval({"MBRL_PROGRESS_SECONDS": "soon"}) == 60.0
    assert plain_interval({"MBRL_PROGRESS_SECONDS": "-1"}) == 60.0


# -- throttling -------------------------------------------------------------------------------


def test_plain_lines_come_every_percent_step_not_every_update():
    reporter, clock, lines = plain(1000, interval=1e9)
    with reporter:
        for done in range(1, 1001):
            clock.t += 0.01
            reporter.update(done, f"loss {done}")
    assert len(lines) == 11  # the first, then 10%, 20%, ..., 100%
    assert lines[0].startswith("job: loss 1  [1/1,000 steps (0%)")
    assert (
        lines[-1].startswith("job: loss 1000  [1,000/1,000 steps (100%)") and "ETA 0s" in lines[-1]
    )
    assert all("\r" not in line and "\n" not in line for line in lines)


def test_plain_lines_come_every_interval_on_slow_work():
    reporter, clock, lines = plain(1_000_000, interval=60.0)
    with reporter:
        for done in range(1, 301):  # 300 s, 0.03% of the work
            clock.t += 1.0
            reporter.update(done)
    # the first update, then one a minute; the last update (not due) is printed at the end
    assert len(lines) == 1 + 4 + 1
    assert (
        "300/1,000,000 steps" in lines[-1] and "1 steps/s" in lines[-1] and "ETA 11d" in lines[-1]
    )


def test_an_always_line_is_shown_at_once_and_restarts_the_throttle():
    reporter, clock, lines = plain(100, interval=60.0, percent=50.0)
    reporter.update(1)
    clock.t += 1.0
    reporter.update(2)  # not due
    reporter.update(3, line="row 1/2 done: mean return 3.00", always=True)
    reporter.update(4)  # not due
    assert [line.split("  [")[0] for line in lines] == ["job", "row 1/2 done: mean return 3.00"]
    assert "3/100 steps" in lines[-1] and "ETA" in lines[-1]


def test_a_failed_command_does_not_print_a_last_progress_line():
    reporter, clock, lines = plain(100, interval=60.0)
    with pytest.raises(RuntimeError):
        with reporter:
            reporter.update(1)
            reporter.update(2)
            raise RuntimeError("stop")
    assert len(lines) == 1


def test_the_bar_shows_the_time_left_on_a_terminal():
    out = io.StringIO()
    console = Console(file=out, force_terminal=True, width=200)
    clock = Clock()
    with Reporter(
        "collect t", 10, "episodes", start=0, mode=BAR, console=console, clock=clock
    ) as reporter:
        clock.t += 4.0
        reporter.update(2, "mean return 1.0")
        reporter.update(3, "", line="row 1/2 done", always=True)
        reporter.note("eval at env 300: policy mean return 1.00")
    text = out.getvalue()
    assert (
        "collect t" in text
        and "3/10 episodes" in text
        and "ETA" in text
        and "0.75 episodes/s" in text
    )
    assert "row 1/2 done" in text and "eval at env 300" in text


# -- the commands' callbacks ------------------------------------------------------------------


def test_training_shows_each_evaluation_once_with_the_time_left():
    reporter, clock, lines = plain(20, interval=1e9, percent=100.0)
    callback = training_callback(reporter, "train_loss", "validation_loss", eval_every=10)
    with reporter:
        for step in range(1, 21):
            clock.t += 1.0
            callback("step", {"step": step, "train_loss": 0.5})
            if step % 10 == 0:
                callback("eval", {"step": step, "train_loss": 0.4, "validation_loss": 0.25})
    assert lines[0].startswith(
        "step 1: train_loss 0.5000  validation_loss (at the first evaluation)"
    )
    evals = [line for line in lines if "validation_loss 0.2500" in line]
    assert [line.split("  [")[0] for line in evals] == [
        "step 10: train_loss 0.4000  validation_loss 0.2500",
        "step 20: train_loss 0.4000  validation_loss 0.2500",
    ]
    assert len(lines) == 3 and "ETA 10s" in evals[0] and "nan" not in "".join(lines)


def test_finetune_keeps_its_episode_figures_and_evaluations_in_plain_lines():
    from cli.finetune import make_callback

    reporter, clock, lines = plain(10_000, start=4000, interval=60.0, unit="env steps")
    callback = make_callback(reporter)
    with reporter:
        callback("eval", {"env_steps": 4000, "return_mean": 1.5, "return_stderr": 0.25})
        for i in range(1, 31):
            clock.t += 5.0
            callback(
                "episode",
                {
                    "env_steps": 4000 + 100 * i,
                    "return": 2.0,
                    "learner_steps": 12 * i,
                    "env_steps_per_second": 20.0,
                    "learner_steps_per_second": 2.4,
                },
            )
    assert lines[0] == "eval at env 4,000: policy mean return 1.50 ± 0.25"
    episodes = lines[1:]
    assert 3 <= len(episodes) <= 8  # throttled: not one line per episode (30)
    first = episodes[0]
    assert "env    4,100" in first and "return     2.00" in first and "learner      12" in first
    assert "20 env/s" in first and "2.4 learn/s" in first
    assert "4,100/10,000 env steps (41%)" in first and "ETA 4m55s" in first  # 5,900 steps at 20/s
    assert "7,000/10,000 env steps" in episodes[-1] and "ETA 2m30s" in episodes[-1]


# -- real commands, one per mode ----------------------------------------------------------------


def test_a_real_command_in_a_log_prints_plain_lines_with_the_time_left(tmp_path, mbrl, monkeypatch):
    monkeypatch.delenv("MBRL_PROGRESS", raising=False)
    code, out, err = mbrl(
        "collect", "--task", "point-mass-reach", "--episodes", "5", "--out", tmp_path / "a.h5"
    )
    assert code == 0, err
    lines = [line for line in err.splitlines() if "episodes done" in line]
    assert (
        lines and lines[-1].startswith("5 episodes done: ") and "steps/s  mean return" in lines[-1]
    )
    assert "[5/5 episodes (100%)" in lines[-1] and "ETA 0s" in lines[-1]
    assert "ETA" in lines[0] and "\r" not in err and "\x1b[" not in err


def test_a_real_command_on_a_terminal_draws_a_bar_with_the_time_left(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("CI", "MBRL_PROGRESS", "TERM")}
    env.update(COLUMNS="200", LINES="40", TERM="xterm-256color", OMP_NUM_THREADS="1")
    master, slave = pty.openpty()
    try:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "cli",
                "collect",
                "--task",
                "point-mass-reach",
                "--episodes",
                "5",
                "--out",
                str(tmp_path / "a.h5"),
                "--json",
            ],
            cwd=ROOT,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=slave,
        )
        os.close(slave)
        chunks = []
        while True:
            try:
                chunk = os.read(master, 65536)
            except OSError:  # the child closed the terminal
                break
            if not chunk:
                break
            chunks.append(chunk)
        stdout, _ = proc.communicate(timeout=300)
    finally:
        os.close(master)
    assert proc.returncode == 0
    screen = b"".join(chunks).decode("utf-8", "replace")
    assert "collect point-mass-reach" in screen and "5/5 episodes" in screen and "ETA" in screen
    assert "\x1b[" in screen  # a live bar (cursor control), not log lines
    assert "episodes done" not in screen
    assert json.loads(stdout)["run"]["ran_episodes"] == 5  # stdout stays the command's own


# -- transfer-compare: env steps over the sitting's runs, read from their metrics ------------------


def _metrics(run: Path, *env_steps: int) -> None:
    run.mkdir(parents=True, exist_ok=True)
    with open(run / "metrics.jsonl", "a") as f:
        for n in env_steps:
            f.write(json.dumps({"kind": "episode", "env_steps": n, "return": 1.0}) + "\n")


def test_last_env_steps_reads_the_tail_of_a_runs_metrics(tmp_path):
    from cli.transfer_compare import last_env_steps

    assert last_env_steps(tmp_path) is None
    _metrics(tmp_path, *range(50, 20001, 50))
    with open(tmp_path / "metrics.jsonl", "a") as f:
        f.write('{"kind": "learner", "env_st')  # a line being written
    assert last_env_steps(tmp_path, tail=4096) == 20000


def test_transfer_compare_counts_the_sittings_runs_from_where_they_start(tmp_path, monkeypatch):
    import time
    from types import SimpleNamespace

    import cli.transfer_compare as cli_compare
    import mbrl_tools.stages.transfer_compare as stage

    runs = {name: tmp_path / name for name in ("done", "resumed", "fresh", "later")}
    _metrics(
        runs["resumed"], 100, 200
    )  # a resumed run: 200 of its 400 steps done before this sitting
    jobs = [
        SimpleNamespace(out=runs["done"], selected=True, state="done"),
        SimpleNamespace(out=runs["resumed"], selected=True, state="resume"),
        SimpleNamespace(out=runs["fresh"], selected=True, state="fresh"),
        SimpleNamespace(out=runs["later"], selected=False, state="fresh"),
    ]
    monkeypatch.setattr(stage, "study", lambda config: config)
    monkeypatch.setattr(stage, "plan", lambda config: jobs)
    monkeypatch.setenv("MBRL_PROGRESS", "plain")
    lines = []
    monkeypatch.setattr(cli_compare.Reporter, "_stderr", staticmethod(lines.append))
    progress = cli_compare.StudyProgress(SimpleNamespace(task="t"), 400, poll=0.05)
    progress.event("skip", jobs[0], "done seed 0: done, skipped")  # before any start: no bar yet
    assert progress.reporter is None
    progress.event("start", jobs[1], "resumed seed 0: started (resumed)")
    reporter = progress.reporter
    assert reporter.total == 800 and reporter.start == 200  # two runs launched, one from 200
    progress.event("start", jobs[2], "fresh seed 0: started")
    _metrics(runs["resumed"], 300)
    _metrics(runs["fresh"], 100)
    deadline = time.monotonic() + 30
    while reporter.done < 400 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert reporter.done == 400  # 300 + 100, read by the watcher
    progress.event("done", jobs[1], "resumed seed 0: finished")
    assert reporter.done == 500 and "1/2 runs finished, 1 running" in reporter.status
    progress.close()
    assert not progress.thread.is_alive()
    assert any("resumed seed 0: started (resumed)" == line for line in lines)
    assert any(
        line.startswith("transfer-compare t: 1/2 runs finished")
        and "500/800 env steps" in line
        and "ETA" in line
        for line in lines
    )


FINETUNE = [
    "finetune",
    "--task",
    "walker-walk",
    "--variant",
    "mpo",
    "--episode-steps",
    "50",
    "--critic-hidden",
    "16,16",
    "--policy-hidden",
    "16,16",
    "--batch-size",
    "8",
    "--sequence-length",
    "4",
    "--min-replay",
    "50",
    "--eval-every",
    "100",
    "--eval-episodes",
    "1",
    "--precision",
    "fp32",
]


def test_a_real_finetune_and_its_resume_print_the_time_left_toward_steps(
    tmp_path, mbrl, monkeypatch
):
    monkeypatch.delenv("MBRL_PROGRESS", raising=False)
    code, out, err = mbrl(*FINETUNE, "--steps", "100", "--out", tmp_path / "run")
    assert code == 0, err
    episodes = [line for line in err.splitlines() if line.startswith("env ")]
    assert len(episodes) == 2 and "env/s" in episodes[0] and "learn/s" in episodes[0]
    assert "[50/100 env steps (50%)" in episodes[0] and "ETA" in episodes[0]
    assert "eval at env 100" in err and "\r" not in err
    code, out, err = mbrl(*FINETUNE, "--steps", "200", "--resume", "--out", tmp_path / "run")
    assert code == 0, err
    episodes = [line for line in err.splitlines() if line.startswith("env ")]
    # the resumed run starts at 100 of 200 env steps: its first episode is at 75%, with a time left
    assert "[150/200 env steps (75%)" in episodes[0] and "ETA ?" not in episodes[0]
    assert "[200/200 env steps (100%)" in episodes[-1] and "ETA 0s" in episodes[-1]
