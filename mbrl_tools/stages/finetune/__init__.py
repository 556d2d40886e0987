"""`mbrl finetune`: learn a policy with MPO(+BC) from actor data (paper section 4, Alg. 1).

The MPC variants (mpc-mpo, mpc-mpo-bc; `agents/mpc`) also learn a dynamics model (and
optionally a task-agnostic proposal) from the same replay, and their actor plans with
its planner (SMC, the paper's, or `--planner` cem/mppi) over the published model with
probability p_plan; `agents/mpc/builder.py` builds their
learner and actor and measures the model ("model" metric records).

One run lives in one directory:

    run.json        what was run: task, variant, seed, the full config, parents (with sha256),
                    code and package versions (artifacts.make_metadata); resumes appended
    agent.pt        resume state at an episode boundary, written atomically (temp file +
                    os.replace) at the first episode boundary at least checkpoint_every
                    seconds after the last one, at every evaluation and at the end:
                    learner.state_dict() (networks, optimisers, duals, torch RNG),
                    the replay's numpy RNG, counters, the order and lengths of the episodes
                    it has seen, the metrics line count and partial metric sums
    episodes.h5     every finished actor episode, in the log schema of `mbrl collect`
                    (so a run's data feeds train-model / train-proposal / data info)
    metrics.jsonl   one JSON object per line: "episode" (each finished episode), "eval"
                    (policy mean on fresh episodes, with the policy's std mean / min and
                    entropy at the last learner step), "learner" (means over the last
                    --metrics-every learner steps of every statistic learner.step returns);
                    non-finite numbers are null
    policy.pt       the actors' current policy as a `proposal` checkpoint (what
                    `plan-eval --proposal` and `collect --policy checkpoint:` load),
                    rewritten at every evaluation
    proposal.pt     (--train-proposal) the task-agnostic proposal, a `proposal` checkpoint,
                    rewritten at every evaluation
    model.pt        (mpc-* with planning) the learner's dynamics model, a `dynamics-model`
                    checkpoint (plan-eval --model, model-eval, transfer --model), rewritten
                    at every evaluation after the first learner step

The loop (one in-process actor, the default): run an episode with the latest published
weights -> append it to episodes.h5 and the replay -> run learner steps until
learner_steps == env_steps // steps_per_update (once min_replay transitions were seen)
-> write metrics -> evaluate the policy mean every eval_every env steps -> checkpoint
when one is due (checkpoint_every seconds; every evaluation; the end).
Everything is a function of the seed and the options (episode i's seeds derive from
(seed, i), the replay and learner own their generators), so a run is reproducible and a
`--resume` after a kill continues it bit-for-bit from its last checkpoint: episodes and
metric lines written after the checkpoint are dropped, the replay is refilled from
episodes.h5, and the dropped episodes run again, the same bits (a kill loses at most
checkpoint_every seconds of work plus the episode in flight, never data's consistency).
Where the checkpoints fall (a matter of wall time) never changes what the run computes.

With `actors >= 2`, that many actors run episodes with the latest published weights
(versioned: the learner's step count; each episode records the version it used) and
send them back; the rate limiter holds across them (an actor gets its next episode only
while the limit allows). Which weights an episode gets then depends on timing: such runs
are not reproducible. The actors are local processes, or Ray actors with `ray=ADDRESS`
(runners/backend.py, runners/ray_backend.py): the weights go through Ray's object store
once per version and an actor fetches them only when its version changed; an actor
whose process dies is restarted by Ray and its episode in flight runs again (a "fault"
line in metrics.jsonl). With `ray` and one actor, that actor runs remotely and the run is
the same as in-process. A killed learner leaves a run that `resume` continues, on either
backend.

The package, by role: `config.py` (the options and their checks), `layout.py` (the files
above), `start_policy.py` (a --policy checkpoint), `loop.py` (`FinetuneRun`, the loop),
`exports.py` (policy.pt, proposal.pt, model.pt, snapshots); the variant table is
`agents/variants.py`, the run directory's rules and metrics.jsonl are `mbrl_tools/runs/`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from mbrl_tools.agents.mpo.config import MPOConfig
from mbrl_tools.agents.variants import DEFAULT_BC_WEIGHT, VARIANTS, Variant
from mbrl_tools.runs.metrics import read_metrics
from mbrl_tools.stages.finetune.config import FinetuneConfig, validate
from mbrl_tools.stages.finetune.layout import (
    AGENT_KIND,
    FILES,
    POLICY_KIND,
    RUN_EXTRAS,
    RUN_KIND,
    SPREAD_KEYS,
    default_out,
    run_directory,
)
from mbrl_tools.stages.finetune.loop import (
    Callback,
    FinetuneRun,
    LearnerFactory,
    RunResult,
    _eval_seed,
)
from mbrl_tools.stages.finetune.start_policy import load_start_policy

__all__ = [
    "AGENT_KIND",
    "DEFAULT_BC_WEIGHT",
    "FILES",
    "POLICY_KIND",
    "RUN_EXTRAS",
    "RUN_KIND",
    "SPREAD_KEYS",
    "VARIANTS",
    "Callback",
    "FinetuneConfig",
    "FinetuneRun",
    "LearnerFactory",
    "MPOConfig",
    "RunResult",
    "Variant",
    "_eval_seed",
    "default_out",
    "finetune",
    "load_start_policy",
    "read_metrics",
    "validate",
]


def finetune(
    config: FinetuneConfig,
    out: str | os.PathLike | None = None,
    resume: bool = False,
    callback: Callback | None = None,
    learner_factory: LearnerFactory | None = None,
    extra_metadata: dict[str, Any] | None = None,
    prepared: tuple[str, ...] = (),
    force: bool = False,
    locked: bool = False,
) -> RunResult:
    """Run (or resume) a finetune run to `config.steps` env steps; see the module docstring.

    One writer per run directory: the run holds `out`'s OutputLock from before its first
    look at the directory to its end, so a second run (fresh or --resume) on the same `out`
    is refused in one line instead of deleting what the first writes. `locked`: the caller
    (transfer) already holds that lock. `force`: delete an existing run and start over."""
    validate(config)  # bad options are refused before the lock file is made
    out = Path(out) if out is not None else default_out(config)
    if locked:
        return FinetuneRun(
            config, out, resume, learner_factory, callback, extra_metadata, prepared, force
        ).run()
    with run_directory(out).lock():
        return FinetuneRun(
            config, out, resume, learner_factory, callback, extra_metadata, prepared, force
        ).run()
