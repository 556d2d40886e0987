"""`--reuse-from`: another comparison's finished scratch runs on the same target, copied in.

The rows that start from scratch (mpo-bc, mpc-mpo-bc) take nothing from the source, so two
comparisons on one target task launch the same command for them, up to --out, when their
--steps, seeds and options after `--` are the same: walk forward -> GTTP and GTTP -> GTTP
share GTTP's scratch runs, and running them again would spend a sitting on a copy.
`find_reusable` looks for such a run in the other comparison's directory: finished for this
--steps and made by the very command this comparison would launch (its run.json's recorded
command, --out and --resume aside, and so was every resume of it).
`copy_run` copies the files a finished run is made of in git (run.json last, so a copy cut
short is never taken for a finished run) plus its policy, model, proposal and snapshots where
present, never agent.pt or the replay, and its log; the sitting records each copy's origin
with the sha256 of its run.json.
"""

from __future__ import annotations

import shlex
import shutil
from pathlib import Path
from typing import Any

from mbrl_tools.core.artifacts import file_sha256, relative_to_cwd
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.stages.transfer_compare.config import CompareConfig
from mbrl_tools.stages.transfer_compare.rows import Row
from mbrl_tools.stages.transfer_compare.run_state import _read_json, finished


# a finished run's files worth a copy (agent.pt and episodes.h5 only continue an unfinished run)
COPIED = ("metrics.jsonl", "policy.pt", "model.pt", "proposal.pt", "snapshots")


def check_reuse_from(config: CompareConfig) -> None:
    """One-line refusals of --reuse-from before any work: not a comparison directory, this one,
    or a comparison on another task."""
    other = config.reuse_from
    if other is None:
        return
    root = Path(other)
    if not (root / "runs").is_dir():
        raise MbrlError(f"--reuse-from {other}: not a comparison directory (no runs/ in it)")
    if root.resolve() == Path(config.out).resolve():
        raise MbrlError(f"--reuse-from {other}: is this comparison's --out")
    manifest = root / "compare.json"
    task = _read_json(manifest).get("task") if manifest.is_file() else None
    if task is not None and task != config.task:
        raise MbrlError(
            f"--reuse-from {other}: a comparison on {task!r}, not on --task {config.task!r}"
        )


def _comparable(command: list[str]) -> list[str]:
    """A run's command without what differs between two comparisons' copies of one run."""
    words, skip = [], False
    for word in command:
        if skip:
            skip = False
        elif word == "--out":
            skip = True
        elif not word.startswith("--out=") and word != "--resume":
            words.append(relative_to_cwd(word))
    return words


def find_reusable(
    config: CompareConfig, row: Row, seed: int, args: list[str]
) -> tuple[Path | None, str]:
    """(the other comparison's run directory to copy for this scratch row (`row.from_scratch`)
    and seed, "") or (None, why not); `args` is the command (after `mbrl`) this comparison
    would launch."""
    run = Path(str(config.reuse_from)) / "runs" / row.name / f"seed{seed}"
    if not (run / "run.json").is_file():
        return None, f"{run} has no run"
    meta = _read_json(run / "run.json")
    if not finished(run, config.steps):
        return None, f"{run} is not finished for --steps {config.steps}"
    ours = _comparable(args)
    # its first command, then every resume's (a resume may have raised --steps, or changed options)
    resumes = meta.get("resumes") if isinstance(meta.get("resumes"), list) else []
    commands = [meta.get("command")] + [r.get("command") for r in resumes if isinstance(r, dict)]
    for which, recorded in enumerate(commands):
        try:
            theirs = _comparable(shlex.split(str(recorded or ""))[1:])
        except ValueError:
            return None, f"{run}: unreadable recorded command"
        if theirs != ours:
            made = "was made" if which == 0 else f"was resumed (resume {which})"
            return None, f"{run} {made} by another command ({_first_difference(theirs, ours)})"
    return run, ""


def _first_difference(theirs: list[str], ours: list[str]) -> str:
    """Where two commands first part, with the option the differing word belongs to."""
    i = next(
        (k for k, (a, b) in enumerate(zip(theirs, ours)) if a != b), min(len(theirs), len(ours))
    )
    start = i - 1 if 0 < i and theirs[i - 1].startswith("--") else i
    show = lambda words: " ".join(words[start : i + 1]) or "nothing"  # noqa: E731
    return f"its {show(theirs)!r} where this comparison has {show(ours)!r}"


def copy_run(src: Path, dst: Path, src_log: Path, dst_log: Path) -> dict[str, Any]:
    """Copy the finished run `src` to `dst` (absent or empty) and its log; the sitting's record
    of the copy."""
    dst.mkdir(parents=True, exist_ok=True)
    for name in COPIED:
        path = src / name
        if path.is_dir():
            shutil.copytree(path, dst / name)
        elif path.is_file():
            shutil.copy2(path, dst / name)
    if src_log.is_file() and not dst_log.exists():
        shutil.copy2(src_log, dst_log)
    shutil.copy2(src / "run.json", dst / ".run.json.tmp")
    (dst / ".run.json.tmp").replace(dst / "run.json")  # last: only a whole copy is a run
    return {
        "run": f"{dst.parent.name}/{dst.name}",
        "from": str(src),
        "run_json_sha256": file_sha256(dst / "run.json"),
    }
