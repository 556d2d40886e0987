"""`mbrl transfer-compare`: the paper's transfer comparison for one source -> target pair.

The rows (paper section 5.3, figure 5; the same seeds for every row):

  mpo-bc                MPO+BC from scratch                  mbrl finetune --variant mpo-bc
  mpo-bc+proposal       MPO+BC + proposal transfer           mbrl transfer --variant mpo-bc --proposal P
  mpc-mpo-bc            MPC+MPO+BC from scratch              mbrl finetune --variant mpc-mpo-bc
  mpc-mpo-bc+proposal   MPC+MPO+BC + proposal transfer       mbrl transfer --proposal P
  finetune              + model transfer, finetuned          mbrl transfer --from RUN --no-proposal --finetune
  finetune+proposal     + both                               mbrl transfer --from RUN --finetune
  frozen                + model transfer, frozen             mbrl transfer --from RUN --no-proposal --frozen
  frozen+proposal       + both                               mbrl transfer --from RUN --frozen

each with `--task TARGET --seed S --steps N --out OUT/runs/ROW/seedS`, `--anneal-steps M`
on the proposal rows, and the finetune options given after `--` (e.g. network sizes,
--episode-steps, --bc-weight). The source is an MPC run directory (`--source RUN`: its
learner's model and its proposal.pt), or checkpoints (`--model M.pt`, `--proposal P.pt`,
e.g. the shipped ones).

The study and its sittings. `--rows` and `--seeds` are the study: the table's rows and the
seeds each row is asked for. They are recorded in OUT/compare.json; a later sitting
(`--resume`) takes them from there when not given, and may add rows or seeds but not drop
any (a part of the study is chosen with `--only-rows` / `--only-seeds`: the runs launched
this sitting; the table still covers the whole study). A sitting launches only the
selected runs that have not finished, `--jobs N` at once, and then rebuilds the table from
every finished run of the study, whichever sitting (or machine) made it. A run is
*finished* when its directory has run.json (this row's task, seed, variant and transfer)
and a metrics.jsonl whose last evaluation record is at env steps >= --steps and >= the
--steps the run itself was last started for (finetune writes that evaluation last, after
the final episode): the files that are committed to git. agent.pt, episodes.h5 and the
replay are not needed for a finished run, only to continue an unfinished one. Each run's
state:

  done      finished: skipped; its metrics go into the table
  resume    unfinished, with agent.pt: continued with --resume (finetune's own resume:
            bit-for-bit, options checked), e.g. after an interruption or a larger --steps
  fresh     no directory yet (or only a killed writer's temporaries): started
  stale     unfinished and no agent.pt to continue from (e.g. committed metrics of a
            shorter run): refused before any run starts, unless --force, which deletes
            its directory (only a run's own files) and starts it over
  reuse     with --reuse-from OTHER: a scratch row's fresh run that OTHER (a comparison on
            the same target) has finished, made by the very command this one would launch
            (--out aside): copied in, not run (`reuse.py`), then done
  later     not selected this sitting (--only-rows / --only-seeds)

The table (`stages/runs_table.py`: OUT/table.json, OUT/table.md, OUT/curves.png; the
actor and the amortized policy of every row, mean ± standard error over seeds) shows each
row's seed count as "n of N": a row with fewer finished seeds than asked is marked
incomplete in table.md, table.json (`missing_seeds`, `complete`) and the plot's legend,
its statistics are over the seeds it has, and rows with no finished seed are listed under
the table as not run yet. `--table-only` rebuilds the table from what is there and
launches nothing (no source needed).

Each run is one `mbrl` command run as a child process (`python -m mbrl_tools_cli ...`, its output in
OUT/logs/ROW-seedS.log), so `--dry-run` prints exactly what runs. Each child gets
OMP_NUM_THREADS=1 unless it is set (with --jobs > 1). Before anything runs, the sources are
checked against the target task with `mbrl transfer`'s own checks (embodiment,
proprioceptive groups, actions; the same one-line errors), and a later sitting must give
the comparison's task, sources, --anneal-steps and finetune options (after `--`) again:
every row's runs are made with the same settings. The first failing run stops the
launching of new ones; the table is then rebuilt from the finished runs and the failure
reported. OUT/compare.json records the study, the sources, every run's command and state,
and one entry per sitting that launched runs (when, its command, which runs it launched,
which finished or failed).

The package, by role: `rows.py` (the eight rows), `config.py` (`CompareConfig`, `validate`),
`manifest.py` (compare.json: the study and its sittings), `run_state.py` (one run on disk:
finished, its state), `reuse.py` (--reuse-from: another comparison's scratch runs),
`arguments.py` (each run's `mbrl` command line), `plan.py` (the jobs of
a sitting, the dry run), `sitting.py` (`compare`: launching the runs), `table.py` (the table,
`--table-only`).
"""

from __future__ import annotations

from mbrl_tools.stages.transfer_compare.arguments import MPC_ONLY
from mbrl_tools.stages.transfer_compare.config import (
    DEFAULT_SEEDS,
    OWNED,
    CompareConfig,
    validate,
)
from mbrl_tools.stages.transfer_compare.manifest import MANIFEST, recorded_study, study
from mbrl_tools.stages.transfer_compare.plan import (
    STATE_NOTES,
    CompareResult,
    Job,
    describe,
    plan,
    seed_counts,
)
from mbrl_tools.stages.transfer_compare.rows import ROW_NAMES, ROWS, Row
from mbrl_tools.stages.transfer_compare.run_state import (
    RUN_ENTRIES,
    finished,
    run_progress,
    run_state,
)
from mbrl_tools.stages.transfer_compare.sitting import cli_module, compare
from mbrl_tools.stages.transfer_compare.table import table_only_compare

__all__ = [
    "DEFAULT_SEEDS",
    "MANIFEST",
    "MPC_ONLY",
    "OWNED",
    "ROWS",
    "ROW_NAMES",
    "RUN_ENTRIES",
    "STATE_NOTES",
    "CompareConfig",
    "CompareResult",
    "Job",
    "Row",
    "cli_module",
    "compare",
    "describe",
    "finished",
    "plan",
    "recorded_study",
    "run_progress",
    "run_state",
    "seed_counts",
    "study",
    "table_only_compare",
    "validate",
]
