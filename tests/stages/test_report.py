"""`mbrl report`: one self-contained HTML page with every section and the lineage."""

import json
from html.parser import HTMLParser

import numpy as np
import pytest

pytest.importorskip("matplotlib")


class _Page(HTMLParser):
    def __init__(self):
        super().__init__()
        self.ids, self.links, self.scripts, self._script = set(), [], [], False

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if "id" in attrs:
            self.ids.add(attrs["id"])
        for key in ("src", "href", "data", "poster"):
            if attrs.get(key) is not None:
                self.links.append((tag, key, attrs[key]))
        self._script = tag == "script"
        if tag == "link":
            self.links.append((tag, "link", attrs.get("href", "")))

    def handle_data(self, data):
        if self._script:
            self.scripts.append(data)

    def handle_endtag(self, tag):
        self._script = False


def _tiny_video(path):
    from mbrl_tools.core.outputs import write_sidecar
    from mbrl_tools.stages.video import VideoWriter

    writer = VideoWriter(path, 25, 32, 32)
    for i in range(5):
        writer.write(np.full((32, 32, 3), 40 * i, np.uint8))
    writer.close()
    write_sidecar(
        path,
        {
            "kind": "video",
            "task": "ant-walk-forward",
            "policy_spec": "gaussian:1.0",
            "frames": 5,
            "episodes": [{"return": 1.5}],
            "parents": [],
            "command": "mbrl video --task ant-walk-forward",
        },
    )


def _parse(path):
    page = _Page()
    page.feed(path.read_text())
    return page


def test_report_of_runs_has_every_section_and_no_external_links(mbrl, runs, tmp_path):
    pytest.importorskip("av")
    video = tmp_path / "clip.mp4"
    _tiny_video(video)
    out = tmp_path / "report.html"
    code, stdout, err = mbrl("report", *runs, "--video", video, "--out", out)
    assert code == 0, err
    page = _parse(out)
    assert {"summary", "results", "video", "artifacts", "commands", "mbrl-metadata"} <= page.ids
    needed = [(t, k, v) for t, k, v in page.links if not v.startswith("#")]
    assert needed and all(v.startswith("data:") for _, _, v in needed), needed
    assert any(v.startswith("data:image/png;base64,") for _, _, v in needed)
    assert any(t == "source" and v.startswith("data:video/mp4;base64,") for t, _, v in needed)
    text = out.read_text()
    assert "http://" not in text and "https://" not in text
    meta = json.loads(page.scripts[-1])
    assert meta["kind"] == "report" and len(meta["parents"]) == 2 * len(runs) + 1
    for p in meta["parents"]:
        assert p["sha256"][:16] in text  # lineage: every input named with its hash
    assert (
        "mbrl finetune --seed 1" in text and "mbrl video --task ant-walk-forward" in text
    )  # commands


def test_report_of_plan_eval_results(mbrl, results_file, tmp_path):
    out = tmp_path / "r.html"
    code, _, err = mbrl("report", results_file, "--out", out)
    assert code == 0, err
    page = _parse(out)
    assert {"summary", "results", "artifacts", "commands"} <= page.ids and "video" not in page.ids
    text = out.read_text()
    assert "ground truth + SMC, Gaussian proposal" in text and "9.00 ± 0.50" in text
    assert "mbrl plan-eval --task ant-walk-forward" in text
    code, _, err = mbrl("report", results_file, "--out", out)
    assert code == 2 and "--force" in err


def test_report_of_a_table_states_the_budget_and_the_near_optimal_row(
    mbrl, table_results_file, no_agent_results_file, tmp_path
):
    out = tmp_path / "r.html"
    code, _, err = mbrl("report", table_results_file, no_agent_results_file, "--out", out)
    assert code == 0, err
    text = out.read_text()
    for budget in (
        "budget cheap (S 250, H 10, τ 0.1, Gaussian std 1)",
        "budget paper (S 2000, H 30, τ 0.001/0.01/0.1, Gaussian std 0.5/1/2)",
    ):
        assert text.count(budget) == 2, budget  # the summary and the table's caption
    assert (
        "<tr><td>near-optimal</td><td>agent <code>runs/fwd-agent</code>, last evaluation at 50000 env steps "
        "(5 episodes)</td><td class=num>12.34 ± 0.56</td><td class=num>1000</td><td class=num>–</td></tr>"
    ) in text
    assert "<tr><td>near-optimal</td><td>n/a (no agent run in lineage)</td>" in text
    # the near-optimal row comes first in its table, as in results.md
    table = text.split("<h3>ant-walk-forward</h3>")[1]
    assert table.index("near-optimal") < table.index("Gaussian proposal alone")


def test_parents_without_a_file_or_hash_show_no_none_and_row_labels_keep_a_width(mbrl, tmp_path):
    """A parent recorded without sha256 (or with null) reads "no sha256 recorded", a missing file
    "no file", never `sha256 None...`; results tables give their row labels a minimum width."""
    from tests.stages.conftest import plan_eval_doc

    doc = plan_eval_doc()
    doc["metadata"]["parents"] = [
        {"path": str(tmp_path / "gone.h5"), "kind": "log", "sha256": None},
        {"path": str(tmp_path / "run.json"), "kind": "run"},
    ]
    results = tmp_path / "results.json"
    results.write_text(json.dumps(doc))
    out = tmp_path / "r.html"
    code, _, err = mbrl("report", results, "--out", out)
    assert code == 0, err
    text = out.read_text()
    artifacts = text[text.index("id=artifacts") : text.index("id=commands")]
    assert "None" not in artifacts
    assert artifacts.count("no sha256 recorded") == 2
    assert "gone.h5</code> <b>(missing)</b>" in artifacts and "no file" in artifacts
    assert (
        "table.results td:first-child{min-width:16em}" in text and "<table class=results>" in text
    )
