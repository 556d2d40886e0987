"""`mbrl report`: one self-contained HTML page about run directories or plan-eval results.

Sections: summary; learning curves (runs) or the results table and bar chart
(plan-eval); video (optional, `--video F.mp4`); artifacts, with each one's metadata and
lineage (parents with sha256, followed through checkpoints and sidecars); the commands
that made them. Plots are PNGs and the video an MP4, both embedded as base64 data URIs,
so the page needs no other file and no network: it opens from disk or as an attachment.
The page carries its own metadata (inputs with sha256, the command) in a
`<script type="application/json" id="mbrl-metadata">` block and in the sidecar F.json.
"""

from __future__ import annotations

import base64
import html
import json
import tempfile
from pathlib import Path
from typing import Any, Sequence

from mbrl_tools.core.artifacts import load_checkpoint, make_metadata, parent_record
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.stages import plots
from mbrl_tools.core.outputs import atomic_output, read_sidecar, write_sidecar
from mbrl_tools.planners.budget import describe_budget

SECTIONS = ("summary", "results", "video", "artifacts", "commands")
VIDEO_WARN_BYTES = 25 << 20
_STYLE = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1100px;margin:2em auto;
padding:0 1em;color:#222;line-height:1.45}
h1{font-size:1.6em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
table{border-collapse:collapse;margin:.6em 0;font-size:.92em}th,td{border:1px solid #ccc;padding:.25em .6em;text-align:left}
th{background:#f2f2f2}td.num{text-align:right;font-variant-numeric:tabular-nums}
img,video{max-width:100%;border:1px solid #ddd}code,pre{font-family:ui-monospace,Menlo,Consolas,monospace;font-size:.88em}
pre{background:#f7f7f7;padding:.6em;overflow-x:auto;white-space:pre-wrap;word-break:break-all}
td code{overflow-wrap:anywhere}table.results td:first-child{min-width:16em}
details{margin:.3em 0}.muted{color:#777}
"""


def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _data_uri(path: Path, mime: str) -> str:
    return f"data:{mime};base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _fmt(value: Any, digits: int = 2) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def _pm(stats: dict[str, Any] | None, digits: int = 2) -> str:
    if not stats or stats.get("mean") is None:
        return "–"
    if stats.get("stderr") is None:
        return _fmt(stats["mean"], digits)
    return f"{stats['mean']:.{digits}f} ± {stats['stderr']:.{digits}f}"


# -- lineage -----------------------------------------------------------------------------


def artifact_metadata(path: Path) -> dict[str, Any] | None:
    """The metadata an artifact carries: a sidecar, a checkpoint's, a JSON document's, a log's."""
    side = read_sidecar(path)
    if side is not None:
        return side
    if not path.is_file():
        return None
    try:
        if path.suffix == ".pt":
            return load_checkpoint(path)["metadata"]
        if path.suffix == ".json":
            doc = json.loads(path.read_text())
            if isinstance(doc, dict):
                return (
                    doc.get("metadata")
                    if isinstance(doc.get("metadata"), dict)
                    else (doc if "parents" in doc or "command" in doc else None)
                )
        if path.suffix in (".h5", ".hdf5"):
            import h5py

            with h5py.File(path, "r") as f:
                raw = f.attrs.get("metadata")
                return json.loads(raw) if raw is not None else None
    except (MbrlError, OSError, ValueError):
        return None
    return None


def lineage(roots: Sequence[tuple[Path, str]], depth: int = 4) -> list[dict[str, Any]]:
    """Every artifact reachable from `roots` through recorded parents, each once."""
    seen: dict[str, dict[str, Any]] = {}
    frontier = [(Path(p), kind, 0) for p, kind in roots]
    while frontier:
        path, kind, level = frontier.pop(0)
        key = str(path)
        if key in seen:
            continue
        meta = artifact_metadata(path)
        record = (
            parent_record(path, kind)
            if path.is_file()
            else {"path": key, "kind": kind, "sha256": None}
        )
        record.update(metadata=meta, missing=not path.exists())
        seen[key] = record
        if meta and level < depth:
            for parent in meta.get("parents") or []:
                if isinstance(parent, dict) and parent.get("path"):
                    frontier.append((Path(parent["path"]), str(parent.get("kind", "")), level + 1))
    return list(seen.values())


# -- sections ----------------------------------------------------------------------------


def _run_summary(runs: list[plots.Run]) -> str:
    rows = []
    for r in runs:
        actor = r.actor[-10:, 1].mean() if len(r.actor) else None
        policy = r.policy[-1, 1] if len(r.policy) else None
        ends = ([r.actor[-1, 0]] if len(r.actor) else []) + (
            [r.policy[-1, 0]] if len(r.policy) else []
        )
        steps = max(ends, default=None)
        rows.append(
            f"<tr><td>{_e(r.path)}</td><td>{_e(r.task)}</td><td>{_e(r.variant)}</td><td>{_e(r.seed)}</td>"
            f"<td class=num>{_fmt(steps, 0)}</td><td class=num>{_fmt(actor)}</td>"
            f"<td class=num>{_fmt(policy)}</td><td class=num>{r.nonfinite}</td></tr>"
        )
    return (
        "<table><tr><th>run</th><th>task</th><th>variant</th><th>seed</th><th>env steps</th>"
        "<th>actor return (last 10 episodes)</th><th>policy return (last eval)</th>"
        "<th>non-finite records</th></tr>" + "".join(rows) + "</table>"
    )


def _results_summary(docs: list[dict[str, Any]]) -> str:
    parts = []
    for doc in docs:
        rows = doc["rows"]
        best = rows[doc["best_row"]] if 0 <= doc.get("best_row", -1) < len(rows) else None
        parts.append(
            f"<p><b>{_e(doc.get('task'))}</b>: {len(rows)} rows, {_e(doc.get('episodes_per_row'))} "
            f"episodes per row (seed {_e(doc.get('seed'))}){_e(_budget_text(doc))}"
            + (f"; best: {_e(best['label'])}, return {_pm(best['return'])}" if best else "")
            + "</p>"
        )
    return "".join(parts)


def _results_table(doc: dict[str, Any]) -> str:
    gttp = any("targets_reached" in r for r in doc["rows"])
    head = (
        "<tr><th>row</th><th>policy spec</th><th>return</th><th>episode length</th>"
        + ("<th>targets reached</th>" if gttp else "")
        + "<th>ms / action</th></tr>"
    )
    body = _near_optimal_rows(doc, gttp)
    for i, r in enumerate(doc["rows"]):
        mark = " <b>(best)</b>" if i == doc.get("best_row") else ""
        body.append(
            f"<tr><td>{_e(r['label'])}{mark}</td><td><code>{_e(r.get('policy_spec', ''))}</code></td>"
            f"<td class=num>{_pm(r['return'])}</td><td class=num>{_pm(r.get('length'), 0)}</td>"
            + (f"<td class=num>{_pm(r.get('targets_reached'))}</td>" if gttp else "")
            + f"<td class=num>{_pm(r.get('planning_ms_per_action'), 1)}</td></tr>"
        )
    return (
        f"<h3>{_e(doc.get('task'))}</h3><p class=muted>mean ± standard error over "
        f"{_e(doc.get('episodes_per_row'))} episodes per row{_e(_budget_text(doc))}</p>"
        f"<table class=results>{head}{''.join(body)}</table>"
    )


def _budget_text(doc: dict[str, Any]) -> str:
    """`; budget cheap (S 250, H 10, τ 0.1, Gaussian std 1)`, or nothing for files without one."""
    return f"; budget {describe_budget(doc['budget'])}" if doc.get("budget") else ""


def _near_optimal_rows(doc: dict[str, Any], gttp: bool) -> list[str]:
    """The near-optimal row(s) of a `plan-eval --table` file: the agent's policy on the table's
    episodes where plan-eval ran it there, else its last evaluation, or n/a."""
    near = doc.get("near_optimal")
    if not isinstance(near, dict):
        return []
    blank = "<td>–</td>" if gttp else ""
    if not near.get("agents"):
        return [
            f"<tr><td>near-optimal</td><td>{_e(near.get('text') or 'n/a')}</td><td class=num>–</td>"
            f"<td class=num>–</td>{blank}<td class=num>–</td></tr>"
        ]
    rows = []
    for agent in near["agents"]:
        own = (
            f"last evaluation at {_e(agent.get('env_steps'))} env steps "
            f"({_e(agent.get('episodes'))} episodes)"
        )
        here = agent.get("these_episodes") or {}
        if "return" in here:
            where = (
                f"agent <code>{_e(agent.get('run'))}</code>, its policy at "
                f"{_e(agent.get('policy_env_steps', '?'))} env steps on these episodes ({own}, "
                f"{_e(agent.get('episode_steps') or '?')} steps each: {_pm(agent.get('return'))})"
            )
            cells = [_pm(here["return"]), _pm(here["length"], 0)]
            if gttp:
                cells.append(_pm(here.get("targets_reached")))
            rows.append(
                f"<tr><td>near-optimal</td><td>{where}</td>"
                + "".join(f"<td class=num>{c}</td>" for c in cells)
                + "<td class=num>–</td></tr>"
            )
            continue
        where = f"agent <code>{_e(agent.get('run'))}</code>, {own}"
        rows.append(
            f"<tr><td>near-optimal</td><td>{where}</td><td class=num>{_pm(agent.get('return'))}</td>"
            f"<td class=num>{_e(agent.get('episode_steps') or '–')}</td>{blank}<td class=num>–</td></tr>"
        )
    return rows


def _figure(png: Path, alt: str) -> str:
    return f'<figure><img alt="{_e(alt)}" src="{_data_uri(png, "image/png")}"></figure>'


def _sha(value: Any, none: str) -> str:
    """The first 16 hex digits of a sha256, or `none` (muted) where there is none to show."""
    if isinstance(value, str) and value:
        return f"<code>{_e(value[:16])}…</code>"
    return f"<span class=muted>{_e(none)}</span>"


def _artifacts_section(records: list[dict[str, Any]]) -> str:
    rows = []
    for rec in records:
        meta = rec.get("metadata") or {}
        parents = meta.get("parents") or []
        plist = "".join(
            f"<li><code>{_e(p.get('path'))}</code> ({_e(p.get('kind'))}) "
            + (
                f"sha256 {_sha(p['sha256'], '')}"
                if isinstance(p.get("sha256"), str) and p["sha256"]
                else "<span class=muted>no sha256 recorded</span>"
            )
            + "</li>"
            for p in parents
            if isinstance(p, dict)
        )
        details = (
            (
                f"<details><summary>metadata</summary><pre>{_e(json.dumps(meta, indent=1, default=str))}</pre>"
                "</details>"
            )
            if meta
            else "<span class=muted>no metadata recorded</span>"
        )
        status = " <b>(missing)</b>" if rec.get("missing") else ""
        rows.append(
            f"<tr><td><code>{_e(rec['path'])}</code>{status}</td><td>{_e(meta.get('kind', rec.get('kind')))}"
            f"</td><td>{_sha(rec.get('sha256'), 'no file' if rec.get('missing') else '–')}</td><td>{_e(meta.get('created', '–'))}"
            f"</td><td>{_e(meta.get('code_version', '–'))}</td><td>{'<ul>' + plist + '</ul>' if plist else '–'}"
            f"</td><td>{details}</td></tr>"
        )
    return (
        "<table><tr><th>artifact</th><th>kind</th><th>sha256</th><th>created</th><th>code</th>"
        "<th>parents</th><th></th></tr>" + "".join(rows) + "</table>"
    )


def _commands_section(records: list[dict[str, Any]], own: str) -> str:
    lines, seen = [], set()
    for rec in reversed(records):  # ancestors first
        meta = rec.get("metadata") or {}
        command = meta.get("command")
        if command and command not in seen:
            seen.add(command)
            lines.append(f"# {meta.get('kind', rec.get('kind'))} -> {rec['path']}\n{command}")
    lines.append(f"# this report\n{own}")
    return f"<pre>{_e(chr(10).join(lines))}</pre>"


# -- the page ----------------------------------------------------------------------------


def make_report(
    inputs: Sequence[str | Path],
    out: str | Path,
    *,
    video: str | Path | None = None,
    title: str | None = None,
) -> dict[str, Any]:
    """Write the HTML report (+ sidecar); returns its metadata."""
    if not inputs:
        raise MbrlError("give at least one run directory or plan-eval results file")
    inputs = [Path(p) for p in inputs]
    kinds = {plots.input_kind(p) for p in inputs}
    if kinds - {"run", "plan-eval"} or len(kinds) > 1:
        raise MbrlError(
            "mbrl report takes run directories or plan-eval results files (one kind at a time), "
            f"got {', '.join(sorted(kinds))}"
        )
    kind = kinds.pop()
    out = Path(out)
    sections: dict[str, str] = {}
    roots: list[tuple[Path, str]] = []
    with tempfile.TemporaryDirectory() as tmp:
        png = Path(tmp) / "plot.png"
        if kind == "run":
            runs = [plots.load_run(p) for p in inputs]
            tasks = sorted({r.task for r in runs})
            sections["summary"] = _run_summary(runs)
            plots.learning_curves(inputs, png)
            sections["results"] = (
                "<h2 id=results>Learning curves</h2>"
                + _figure(png, "learning curves")
                + "<p class=muted>solid: the actor's episodes (with planning when the variant "
                "plans); dashed: the amortized policy's evaluations (its mean, no planning); "
                "bands: ± standard error over seeds.</p>"
            )
            for r in runs:
                roots += [(r.path / "run.json", "run"), (r.path / "metrics.jsonl", "metrics")]
                for name in ("policy.pt", "agent.pt"):
                    if (r.path / name).is_file():
                        roots.append((r.path / name, "checkpoint"))
        else:
            docs = [plots._read_json(p) for p in inputs]
            tasks = sorted({d.get("task", "?") for d in docs})
            sections["summary"] = _results_summary(docs)
            plots.results_bars(inputs, png)
            sections["results"] = (
                "<h2 id=results>Results</h2>"
                + _figure(png, "plan-eval bar chart")
                + "".join(_results_table(d) for d in docs)
            )
            roots += [(plots._json_path(p), "plan-eval results") for p in inputs]
        if video is not None:
            video = Path(video)
            if not video.is_file():
                raise MbrlError(f"--video {video}: no such file")
            size = video.stat().st_size
            side = read_sidecar(video) or {}
            caption = (
                (
                    f"{side.get('task', '')} — policy <code>{_e(side.get('policy_spec', '?'))}</code>, "
                    f"{side.get('frames', '?')} frames, returns "
                    + ", ".join(f"{e['return']:.1f}" for e in side.get("episodes", []))
                )
                if side
                else _e(video)
            )
            sections["video"] = (
                f"<h2 id=video>Video</h2><video controls loop muted playsinline>"
                f'<source type="video/mp4" src="{_data_uri(video, "video/mp4")}"></video>'
                f"<p class=muted>{caption}</p>"
                + (
                    "<p><b>note:</b> a large video makes a large page.</p>"
                    if size > VIDEO_WARN_BYTES
                    else ""
                )
            )
            roots.append((video, "video"))
    records = lineage(roots)
    metadata = make_metadata(
        "report",
        ",".join(tasks),
        {},
        parents=[parent_record(p, k) for p, k in roots if p.is_file()],
        file=str(out),
        inputs=[str(p) for p in inputs],
        sections=[s for s in SECTIONS if s in sections or s in ("artifacts", "commands")],
    )
    sections["artifacts"] = (
        "<h2 id=artifacts>Artifacts and lineage</h2><p class=muted>every input, and what "
        "each was made from (parents, sha256), as recorded in its metadata</p>"
        + _artifacts_section(records)
    )
    sections["commands"] = "<h2 id=commands>Commands</h2>" + _commands_section(
        records, metadata["command"]
    )
    title = title or f"mbrl-tools report: {', '.join(tasks)}"
    nav = " · ".join(f'<a href="#{s}">{s}</a>' for s in SECTIONS if s in sections or s == "summary")
    embedded = json.dumps(metadata, default=str).replace("</", "<\\/")
    page = (
        f"<!DOCTYPE html><html lang=en><head><meta charset=utf-8><title>{_e(title)}</title>"
        f'<meta name=viewport content="width=device-width, initial-scale=1"><style>{_STYLE}</style></head><body>'
        f"<h1>{_e(title)}</h1><p class=muted>made {_e(metadata['created'])} by mbrl-tools "
        f"{_e(metadata['code_version'])} · {nav}</p>"
        f"<h2 id=summary>Summary</h2>{sections['summary']}{sections['results']}{sections.get('video', '')}"
        f"{sections['artifacts']}{sections['commands']}"
        f'<script type="application/json" id="mbrl-metadata">'
        f"{embedded}</script></body></html>"
    )
    with atomic_output(out) as tmp_out:  # whole or not at all; a full disk: one line
        tmp_out.write_text(page, encoding="utf-8")
    write_sidecar(out, json.loads(json.dumps(metadata, default=str)))
    metadata["bytes"] = out.stat().st_size
    return metadata
