"""`mbrl plot`: files written, valid PNG/SVG, the expected panels, lineage, refusals."""

import json

import numpy as np
import pytest
from PIL import Image

from conftest import write_run

pytest.importorskip("matplotlib")


def count_panels(png_path) -> int:
    """Panels in a row of the figure: the most common number of long non-background runs per line."""
    from mbrl_tools.stages.plots import FIGURE_BACKGROUND

    image = np.asarray(Image.open(png_path).convert("RGB")).astype(int)
    bg = np.array([int(FIGURE_BACKGROUND[i : i + 2], 16) for i in (1, 3, 5)])
    counts = []
    for y in range(image.shape[0] // 5, image.shape[0] * 4 // 5, 7):
        inside = np.any(np.abs(image[y] - bg) > 3, axis=-1)
        edges = np.diff(np.concatenate([[0], inside.astype(int), [0]]))
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        counts.append(int(np.sum(ends - starts > image.shape[1] // 12)))
    values, freq = np.unique([c for c in counts if c], return_counts=True)
    return int(values[np.argmax(freq)])


def test_learning_curves_png_has_one_panel_per_task(mbrl, runs, tmp_path):
    out = tmp_path / "plots" / "curves.png"
    code, stdout, err = mbrl("plot", *runs, "--out", out)
    assert code == 0, err
    image = Image.open(out)
    image.verify()
    image = Image.open(out)
    assert image.format == "PNG" and image.size[0] > 800
    assert image.info["mbrl:panels"] == "2"
    assert count_panels(out) == 2
    side = json.loads((tmp_path / "plots" / "curves.png.json").read_text())
    assert side["kind"] == "plot" and side["panels"] == 2
    assert len(side["parents"]) == 2 * len(runs) and all(
        len(p["sha256"]) == 64 for p in side["parents"]
    )
    assert {g["variant"] for g in side["groups"]} == {"mpo", "mpc-mpo-bc"}
    assert all(len(g["seeds"]) == 2 for g in side["groups"])


def test_no_suffix_writes_png_and_svg(mbrl, runs, tmp_path):
    code, _, err = mbrl("plot", *runs[:2], "--out", tmp_path / "c")
    assert code == 0, err
    assert Image.open(tmp_path / "c.png").info["mbrl:panels"] == "1"
    assert (tmp_path / "c.svg").read_text().lstrip().startswith("<?xml")


def test_plan_eval_bars_and_model_eval_curves(mbrl, results_file, model_eval_file, tmp_path):
    code, _, err = mbrl("plot", results_file, "--out", tmp_path / "bars.png")
    assert code == 0, err
    assert Image.open(tmp_path / "bars.png").info["mbrl:panels"] == "1"
    assert count_panels(tmp_path / "bars.png") == 1
    code, _, err = mbrl("plot", model_eval_file, "--out", tmp_path / "err.png")
    assert code == 0, err
    assert Image.open(tmp_path / "err.png").info["mbrl:panels"] == "3"  # all, proprio, task
    assert count_panels(tmp_path / "err.png") == 3


def test_seed_band_is_mean_and_standard_error():
    from mbrl_tools.stages.plots import seed_band

    a = np.array([[0.0, 0.0], [10.0, 10.0]])
    b = np.array([[0.0, 2.0], [10.0, 12.0]])
    x, mean, err = seed_band([a, b], points=3)
    np.testing.assert_allclose(x, [0, 5, 10])
    np.testing.assert_allclose(mean, [1, 6, 11])
    np.testing.assert_allclose(err, [1, 1, 1])  # std (ddof 1) sqrt(2) / sqrt(2)


def test_null_returns_are_counted_and_bad_lines_refused(mbrl, tmp_path):
    run = write_run(
        tmp_path,
        "ant-walk-forward",
        "mpo",
        0,
        extra_lines=['{"kind": "episode", "env_steps": 9999, "return": null}'],
    )
    from mbrl_tools.stages.plots import load_run

    assert load_run(run).nonfinite == 1
    bad = write_run(
        tmp_path, "ant-walk-forward", "mpo", 1, extra_lines=["{oops", '{"kind": "episode"}']
    )
    code, _, err = mbrl("plot", bad, "--out", tmp_path / "x.png")
    assert (
        code == 2
        and err.startswith("error:")
        and "metrics.jsonl" in err
        and len(err.strip().splitlines()) == 1
    )


def test_refusals(mbrl, runs, results_file, tmp_path):
    out = tmp_path / "c.png"
    assert mbrl("plot", runs[0], "--out", out)[0] == 0
    code, _, err = mbrl("plot", runs[0], "--out", out)
    assert code == 2 and "--force" in err
    code, _, err = mbrl("plot", runs[0], results_file, "--out", tmp_path / "m.png")
    assert code == 2 and "cannot mix" in err
    (tmp_path / "empty").mkdir()
    code, _, err = mbrl("plot", tmp_path / "empty", "--out", tmp_path / "n.png")
    assert code == 2 and "neither a run directory" in err
    code, _, err = mbrl("plot", runs[0], "--out", tmp_path / "n.pdf")
    assert code == 2 and ".png or .svg" in err


def test_missing_matplotlib_names_the_extra(monkeypatch, runs, tmp_path):
    import builtins

    from mbrl_tools.core.errors import MbrlError
    from mbrl_tools.stages import plots

    real_import = builtins.__import__

    def fake_import(name, *args, **kwargs):
        if name.startswith("matplotlib"):
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", fake_import)
    monkeypatch.delitem(__import__("sys").modules, "matplotlib", raising=False)
    with pytest.raises(MbrlError, match=r"pip install 'mbrl-tools\[plot\]'"):
        plots.learning_curves(runs[:1], tmp_path / "x.png")


@pytest.mark.parametrize("variants, outside", [(8, True), (2, False)])
def test_many_variants_get_a_legend_under_the_panels_in_columns(
    tmp_path, monkeypatch, variants, outside
):
    """transfer-compare's 8 rows: the legend goes under the panels (not over the curves), in
    columns, inside the figure; two variants keep it in the first panel."""
    from mbrl_tools.stages import plots

    names = [
        "mpo-bc",
        "mpo-bc +proposal",
        "mpc-mpo-bc",
        "mpc-mpo-bc +proposal",
        "mpc-mpo-bc +finetune",
        "mpc-mpo-bc +finetune +proposal",
        "mpc-mpo-bc +frozen",
        "mpc-mpo-bc +frozen +proposal",
    ][:variants]
    runs = [
        write_run(tmp_path / "runs", "ant-walk-backward", name, seed, slope=0.01 * (i + 1))
        for i, name in enumerate(names)
        for seed in (0, 1)
    ]
    figures = []
    save = plots.save_figure
    monkeypatch.setattr(
        plots.curves,
        "save_figure",
        lambda fig, *a, **k: (figures.append(fig), save(fig, *a, **k))[1],
    )
    plots.learning_curves(runs, tmp_path / "curves.png", split_policy=True)
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = figures[0]
    renderer = FigureCanvasAgg(fig).get_renderer()  # (saving closed the figure; its layout stays)
    axes = [ax.get_window_extent(renderer) for ax in fig.axes]
    legends = fig.legends + [leg for ax in fig.axes if (leg := ax.get_legend()) is not None]
    assert len(legends) == 1
    box = legends[0].get_window_extent(renderer)
    labels = [t.get_text() for t in legends[0].get_texts()]
    assert (
        labels[:variants] == sorted(names) and len(labels) == variants + 2
    )  # + actor / amortized policy
    figure = fig.bbox
    assert (
        figure.x0 <= box.x0 and box.x1 <= figure.x1 and figure.y0 <= box.y0 and box.y1 <= figure.y1
    )
    if outside:
        assert not any(box.overlaps(a) for a in axes) and box.y1 <= min(a.y0 for a in axes)
        assert legends[0]._ncols >= 2
        # the x-axis labels stay visible above it
        for ax in fig.axes:
            assert ax.xaxis.label.get_window_extent(renderer).y0 >= box.y1
    else:
        assert fig.legends == [] and box.overlaps(axes[0])
    assert count_panels(tmp_path / "curves.png") == 2


def test_the_bars_legend_names_only_what_is_drawn(tmp_path, monkeypatch, no_agent_results_file):
    """A near-optimal row that is "n/a" draws no bar, so the legend has no near-optimal entry; a
    colour whose every bar is NaN has none either."""
    from mbrl_tools.stages import plots

    figures = []
    save = plots.save_figure
    monkeypatch.setattr(
        plots.bars, "save_figure", lambda fig, *a, **k: (figures.append(fig), save(fig, *a, **k))[1]
    )
    plots.plot([no_agent_results_file], tmp_path / "bars.png")
    (legend,) = figures[0].legends
    assert [t.get_text() for t in legend.get_texts()] == [
        "Gaussian proposal",
        "pre-trained proposal",
    ]

    doc = json.loads(no_agent_results_file.read_text())
    for row in doc["rows"]:
        if row["proposal"] == "p.pt":
            row["return"] = {
                "mean": None,
                "stderr": None,
            }  # NaN on disk: no pre-trained bar is drawn
    (tmp_path / "nan.json").write_text(json.dumps(doc))
    plots.plot([tmp_path / "nan.json"], tmp_path / "nan.png")
    (legend,) = figures[1].legends
    assert [t.get_text() for t in legend.get_texts()] == ["Gaussian proposal"]


def test_plan_eval_bars_show_the_budget_and_the_near_optimal_row(
    tmp_path, monkeypatch, results_file, table_results_file, no_agent_results_file
):
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from mbrl_tools.stages import plots

    figures = []
    save = plots.save_figure
    monkeypatch.setattr(
        plots.bars, "save_figure", lambda fig, *a, **k: (figures.append(fig), save(fig, *a, **k))[1]
    )
    out = tmp_path / "bars.png"
    plots.plot([table_results_file, no_agent_results_file, results_file], out)
    fig = figures[0]
    FigureCanvasAgg(fig).draw()
    agent_ax, none_ax, plain_ax = fig.axes

    def title(ax):  # (task, budget): the budget may be wrapped over lines
        task, _, budget = ax.get_title().partition("\n")
        return task, budget.replace("\n", " ")

    assert title(agent_ax) == (
        "ant-walk-forward",
        "budget cheap (S 250, H 10, τ 0.1, Gaussian std 1)",
    )
    assert title(none_ax) == (
        "op3-walk-forward",
        "budget paper (S 2000, H 30, τ 0.001/0.01/0.1, Gaussian std 0.5/1/2)",
    )
    assert (
        plain_ax.get_title() == "ant-walk-forward"
    )  # a file without a budget (before budgets existed)

    def bars(ax):  # (label, bar width) top to bottom
        labels = {round(t.get_position()[1]): t.get_text() for t in ax.get_yticklabels()}
        widths = {round(p.get_y() + p.get_height() / 2): p.get_width() for p in ax.patches}
        return [(labels[y], widths.get(y)) for y in sorted(labels, reverse=True)]

    top, *rest = bars(agent_ax)
    assert (
        top[0].replace("\n", " ")
        == "near-optimal (fwd-agent, eval at 50000 env steps, 1000-step episodes)"
    )
    assert top[1] == pytest.approx(12.34)
    assert [label for label, _ in rest] == [
        r["label"] for r in json.loads(results_file.read_text())["rows"]
    ]
    assert bars(none_ax)[0][0] == "near-optimal" and bars(none_ax)[0][1] == 0
    assert any(t.get_text().strip() == "n/a (no agent run in lineage)" for t in none_ax.texts)
    assert not any("near-optimal" in label for label, _ in bars(plain_ax))
    renderer = fig.canvas.get_renderer()  # the legend (with its near-optimal entry) covers no bar
    (legend,) = fig.legends
    assert "near-optimal: the agent's policy (its bar's label says where)" in [
        t.get_text() for t in legend.get_texts()
    ]
    assert not any(
        legend.get_window_extent(renderer).overlaps(ax.get_window_extent(renderer))
        for ax in fig.axes
    )
    side = json.loads((tmp_path / "bars.png.json").read_text())
    assert side["budgets"][:2] == [
        title(agent_ax)[1][len("budget ") :],
        title(none_ax)[1][len("budget ") :],
    ]
    assert side["budgets"][2] is None and side["near_optimal"] == [True, True, False]


def test_an_mpc_runs_label_names_a_value_bootstrap_off_its_task_default(tmp_path):
    from mbrl_tools.stages.plots import Run

    def label(task, variant, config):
        return Run(
            tmp_path,
            {"task": task, "variant": variant, "config": config},
            np.zeros((0, 2)),
            np.zeros((0, 2)),
        ).variant

    assert (
        label("ant-walk-backward", "mpc-mpo-bc", {"value_bootstrap": True}) == "mpc-mpo-bc"
    )  # the default
    assert (
        label("ant-walk-backward", "mpc-mpo-bc", {"value_bootstrap": False})
        == "mpc-mpo-bc no-value"
    )
    assert label("ant-gttp", "mpc-mpo", {"value_bootstrap": True}) == "mpc-mpo +value"
    assert label("ant-gttp", "mpc-mpo", {"value_bootstrap": False}) == "mpc-mpo"
    assert label("ant-walk-backward", "mpo-bc", {"value_bootstrap": False}) == "mpo-bc"
    assert label("ant-walk-backward", "mpc-mpo-bc", {}) == "mpc-mpo-bc"  # unknown: no claim
    # a transfer run's label says it too, before its mode and proposal
    transfer = {"variant": "mpc-mpo-bc", "mode": "frozen", "proposal": {"path": "p.pt"}}
    run = Run(
        tmp_path,
        {
            "task": "ant-walk-backward",
            "variant": "mpc-mpo-bc",
            "config": {"value_bootstrap": False},
            "transfer": transfer,
        },
        np.zeros((0, 2)),
        np.zeros((0, 2)),
    )
    assert run.variant == "mpc-mpo-bc no-value +frozen +proposal"


def test_a_seed_that_ran_longer_is_drawn_past_the_seed_mean_and_the_cut_is_recorded(
    tmp_path, monkeypatch
):
    from mbrl_tools.stages import plots

    runs = [
        write_run(tmp_path / "runs", "walker-walk", "mpo-bc", 0, episodes=30),
        write_run(tmp_path / "runs", "walker-walk", "mpo-bc", 1, episodes=60),
    ]
    figures = []
    save = plots.save_figure
    monkeypatch.setattr(
        plots.curves,
        "save_figure",
        lambda fig, *a, **k: (figures.append(fig), save(fig, *a, **k))[1],
    )
    summary = plots.learning_curves(runs, tmp_path / "curves.png")
    group = summary["groups"][0]
    assert group["mean_to_env_steps"] == 3000 and group["longest_env_steps"] == 6000
    ax = figures[0].axes[0]
    assert max(line.get_xdata().max() for line in ax.get_lines() if len(line.get_xdata())) == 6000
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels[-1].startswith("thin: one seed beyond")
    same = plots.learning_curves(
        runs[:1] + [write_run(tmp_path / "b", "walker-walk", "mpo-bc", 1, episodes=30)],
        tmp_path / "same.png",
    )
    assert same["groups"][0]["mean_to_env_steps"] == same["groups"][0]["longest_env_steps"] == 3000


def test_model_error_plot_of_mpc_runs_and_its_refusals(mbrl, tmp_path, results_file):
    def model_lines(fixed):
        lines = []
        for i in range(1, 6):
            record = {
                "kind": "model",
                "env_steps": i * 500,
                "learner_steps": i * 60,
                "episode": i,
                **{f"model_error_h{h}": h / i for h in (1, 5, 10)},
            }
            if fixed:
                record.update({f"fixed_model_error_h{h}": 2 * h / i for h in (1, 5, 10)})
            lines.append(json.dumps(record))
        return lines

    a = write_run(
        tmp_path / "runs", "ant-walk-backward", "mpc-mpo-bc", 0, extra_lines=model_lines(True)
    )
    b = write_run(
        tmp_path / "runs", "ant-walk-backward", "mpc-mpo", 0, extra_lines=model_lines(False)
    )
    out = tmp_path / "err.png"
    code, stdout, err = mbrl("plot", a, b, "--model-error", "--out", out)
    assert code == 0, err
    side = json.loads((tmp_path / "err.png.json").read_text())
    assert side["plot"] == "model-error" and side["panels"] == 3 and side["fixed_held_out"] is True
    assert "model-error, 3 panel(s)" in stdout
    plain = write_run(tmp_path / "runs", "ant-walk-backward", "mpo", 0)
    code, _, err = mbrl("plot", a, plain, "--model-error", "--out", tmp_path / "x.png")
    assert code == 2 and "no model records (not an MPC run" in err and err.count("\n") == 1, err
    code, _, err = mbrl("plot", results_file, "--model-error", "--out", tmp_path / "y.png")
    assert code == 2 and "--model-error plots run directories" in err, err
