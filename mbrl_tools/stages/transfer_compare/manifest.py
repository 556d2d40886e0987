"""OUT/compare.json: the study (rows and seeds), its settings, every run's command and state, the sittings.

The study only grows: a later sitting takes the recorded rows and seeds when not given,
and may add to them but not drop any (`study`). A sitting with other settings than the
recorded ones (task, sources, --anneal-steps, the finetune options after `--`) is refused,
so that every run of a row is made with the same settings (`_check_out`).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

from mbrl_tools.core.artifacts import file_sha256
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.runs.directory import same_file
from mbrl_tools.stages.transfer_compare.config import DEFAULT_SEEDS, CompareConfig
from mbrl_tools.stages.transfer_compare.plan import Job
from mbrl_tools.stages.transfer_compare.rows import ROW_NAMES
from mbrl_tools.stages.transfer_compare.run_state import MANIFEST, _read_json


def recorded_study(out: str | Path) -> tuple[tuple[str, ...], tuple[int, ...]] | None:
    """The rows and seeds recorded in `out`'s compare.json (None when there is none). Comparisons
    made before the study was recorded list their rows only as runs: their row names, in order."""
    path = Path(out) / MANIFEST
    if not path.is_file():
        return None
    doc = _read_json(path)
    names = doc.get("row_names") or list(dict.fromkeys(r.get("name") for r in doc.get("rows", [])))
    return tuple(str(n) for n in names), tuple(int(s) for s in doc.get("seeds", []))


def study(config: CompareConfig) -> CompareConfig:
    """`config` with its study filled in: --rows / --seeds as given, else those recorded in --out,
    else all rows and seeds 0,1. A study only grows: rows or seeds that --out's comparison has
    and the given ones leave out are refused (choose this sitting's part with --only-*)."""
    recorded = recorded_study(config.out)
    rows = config.rows if config.rows is not None else recorded[0] if recorded else ROW_NAMES
    seeds = config.seeds if config.seeds is not None else recorded[1] if recorded else DEFAULT_SEEDS
    if recorded is not None:
        for option, given, old in (("--rows", rows, recorded[0]), ("--seeds", seeds, recorded[1])):
            dropped = [x for x in old if x not in given]
            if dropped and old:
                raise MbrlError(
                    f"{option} leaves out {', '.join(map(str, dropped))} of the comparison in "
                    f"{config.out} ({option} {','.join(map(str, old))}); a study only grows: run a "
                    f"part of it with --only-rows / --only-seeds"
                )
    return replace(config, rows=tuple(rows), seeds=tuple(seeds))


def _source(config: CompareConfig) -> dict[str, str | None]:
    return {"run": config.source_run, "model": config.model, "proposal": config.proposal}


def _source_hashes(source: dict[str, str | None]) -> dict[str, str]:
    """The sha256 of each source file (a --source run directory has none): what a later
    sitting's sources are matched by when the recorded paths are gone (another machine)."""
    return {k: file_sha256(v) for k, v in source.items() if v is not None and Path(v).is_file()}


def _manifest(
    config: CompareConfig, jobs: list[Job], sittings: list[dict[str, Any]]
) -> dict[str, Any]:
    return {
        "task": config.task,
        "seeds": list(config.seeds or ()),
        "row_names": list(config.rows or ()),
        "steps": config.steps,
        "source": _source(config),
        "source_sha256": _source_hashes(_source(config)),
        "anneal_steps": config.anneal_steps,
        "extra": list(config.extra),
        "rows": [
            {
                "name": j.row.name,
                "label": j.row.label,
                "seed": j.seed,
                "out": str(j.out),
                "command": j.shell,
                "state": j.state,
                "env_steps": j.reached,
                "returncode": j.returncode,
            }
            for j in jobs
        ],
        "sittings": sittings,
    }


def _check_out(config: CompareConfig, resume: bool) -> list[dict[str, Any]]:
    """Refuse an existing comparison without --resume, or one made with other settings; returns
    its sittings so far."""
    root = Path(config.out)
    if root.exists() and not root.is_dir():
        raise MbrlError(f"--out {root} is a file; give a directory")
    manifest = root / MANIFEST
    if root.exists() and any(root.iterdir()) and not resume:
        raise MbrlError(
            f"{root} exists; pass --resume to continue the comparison (finished runs are skipped) "
            f"or choose another --out"
        )
    if not manifest.exists():
        # a first sitting cut short leaves runs/ and logs/ alone; anything else is not ours to rewrite
        foreign = sorted(
            p.name
            for p in (root.iterdir() if root.is_dir() else ())
            if p.name not in ("runs", "logs") and not p.name.startswith(".")
        )
        if resume and foreign:
            raise MbrlError(
                f"{root} is not a comparison to resume (no {MANIFEST}; it holds "
                f"{', '.join(foreign[:3])}); choose another --out"
            )
        return []
    old = _read_json(manifest)
    if resume:
        _check_source(root, old, _source(config))
        if isinstance(old.get("steps"), int) and config.steps < old["steps"]:
            raise MbrlError(
                f"{root}: cannot resume with --steps {config.steps}, fewer than the comparison's "
                f"{old['steps']} (its finished runs went that far; more steps continue them)"
            )
        for key, now in (
            ("task", config.task),
            ("anneal_steps", config.anneal_steps),
            ("extra", list(config.extra)),
        ):
            if key in old and old.get(key) != now:
                what = {"extra": "finetune options after --", "anneal_steps": "--anneal-steps"}.get(
                    key, key
                )
                raise MbrlError(
                    f"{root}: cannot resume with {what} {now!r}; the comparison used {old.get(key)!r} "
                    f"(every run of a row is made with the same settings)"
                )
    return list(old.get("sittings") or [])


def _check_source(root: Path, old: dict[str, Any], now: dict[str, str | None]) -> None:
    """A later sitting's sources must be the comparison's: the same files, given by any path
    (a copy elsewhere, a built-in name's file) and matched by content where the recorded path
    is gone."""
    recorded = old.get("source")
    if not isinstance(recorded, dict):
        return
    hashes = old.get("source_sha256") if isinstance(old.get("source_sha256"), dict) else {}
    if all(same_file(recorded.get(key), now[key], hashes.get(key)) for key in now):
        return
    raise MbrlError(
        f"{root}: cannot resume with source {now!r}; the comparison used {recorded!r} "
        f"(every run of a row is made with the same settings)"
    )
