"""`mbrl model-eval`: open-loop prediction error of a dynamics model next to two baselines.

The stage loads the checkpoint and the evaluation logs, picks the plain-MLP baseline's
training episodes (given logs, or the checkpoint's own training episodes: its logs minus
its validation episodes), trains it for as many steps as the checkpoint (unless told
otherwise), measures every model on the same windows (`models.evaluation`) and returns
the report; `plot_report` draws error against horizon.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import torch

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.core.validation import check_int, check_sizes
from mbrl_tools.data.episode import Episode
from mbrl_tools.data.logs import load_episodes
from mbrl_tools.models.baselines import NoChange
from mbrl_tools.models.evaluation import evaluate_models, train_plain_mlp
from mbrl_tools.models.dynamics_learner import TrainConfig
from mbrl_tools.models.loading import load_model


def training_episodes_of(meta: Mapping[str, Any], spec: TaskSpec) -> list[Episode]:
    """The episodes a checkpoint was trained on (its logs minus its validation episodes)."""
    paths = [parent["path"] for parent in meta["parents"]]
    for path in paths:
        if not os.path.exists(path):
            raise MbrlError(
                f"the model's training log {path} is gone; pass --train-data for the plain-MLP baseline"
            )
    held = {tuple(v) for v in meta["training"]["validation_episodes"]}
    data = load_episodes(paths, spec)
    return [e for e, (f, i) in zip(data.episodes, data.ids()) if (f, i) not in held]


def model_eval(
    model: str | os.PathLike,
    data: Sequence[str | os.PathLike],
    horizon: int = 30,
    windows: int = 2000,
    train_data: Sequence[str | os.PathLike] | None = None,
    baseline_steps: int | None = None,
    baseline_hidden: Sequence[int] = (256, 256),
    seed: int = 0,
    device: torch.device | str = "cpu",
    plot: str | os.PathLike | None = None,
    callback: Callable[[int, int, float], None] | None = None,
) -> dict[str, Any]:
    """The report of `model`, 'no-change' and (unless 0 baseline steps) the plain MLP on `data`.

    `callback(step, total, loss)` follows the baseline's training. The report holds, per
    model, every horizon step's errors (`models.evaluation.evaluate_models`), plus the
    run's inputs and `plain_mlp_baseline` (None when skipped).
    """
    check_int("model-eval horizon", horizon, 1)
    check_int("model-eval windows", windows, 1)
    baseline_hidden = check_sizes("plain-MLP baseline hidden", baseline_hidden)
    net, meta = load_model(model, device=device)
    spec = TaskSpec.from_json(meta["task_spec"])
    training = meta.get("training")  # train-model's record; absent for a finetune run's model.pt
    model_step = training["step"] if training else (meta.get("finetune") or {}).get("learner_steps")
    untrained_default = training is None and baseline_steps is None and not train_data
    if training is None and baseline_steps is None and train_data:
        raise MbrlError(
            f"{model} was not made by train-model (no step count to match): give --baseline-steps N "
            "with --train-data"
        )
    steps = (int(training["step"]) if training else 0) if baseline_steps is None else baseline_steps
    check_int("plain-MLP baseline steps", steps, 0)
    if steps > 0 and training is None and not train_data:
        raise MbrlError(
            f"{model} was not made by train-model (no training record): give --train-data LOG "
            "for the plain-MLP baseline"
        )
    episodes = load_episodes(
        data, spec, purpose=f"the model {model} (trained on task {meta['task']!r})"
    ).episodes
    models: dict[str, Any] = {"structured": net, "no-change": NoChange(spec)}
    baseline_info = None
    gone = [p["path"] for p in meta.get("parents", []) if not os.path.exists(p["path"])]
    if untrained_default:
        skipped = (
            "the model was not made by train-model: pass --train-data LOG --baseline-steps N for "
            "the plain-MLP baseline"
        )
    elif steps > 0 and not train_data and baseline_steps is None and gone:
        # The shipped default: its training logs are not shipped; evaluate it, say so, skip the baseline.
        skipped = (
            f"the model's training log {gone[0]} is not here; pass --train-data LOG for the "
            "plain-MLP baseline (or --baseline-steps 0 to skip it quietly)"
        )
        steps = 0
    else:
        skipped = None
    if steps > 0:
        if train_data:
            train_eps = load_episodes(train_data, spec).episodes
            source: Any = [str(p) for p in train_data]
        else:
            train_eps = training_episodes_of(meta, spec)
            source = "checkpoint training episodes"
        cfg = (
            training["config"] if training else vars(TrainConfig())
        )  # a finetune model: the defaults
        start = time.perf_counter()
        report_step = None if callback is None else (lambda s, loss: callback(s, steps, loss))
        models["plain-mlp"] = train_plain_mlp(
            spec,
            train_eps,
            steps,
            baseline_hidden,
            cfg["seq_len"],
            cfg["batch_size"],
            cfg["learning_rate"],
            seed,
            device,
            callback=report_step,
        )
        baseline_info = {
            "steps": steps,
            "hidden": list(baseline_hidden),
            "data": source,
            "episodes": len(train_eps),
            "seconds": round(time.perf_counter() - start, 1),
        }
    report = evaluate_models(models, spec, episodes, horizon, windows, seed, device)
    report.update(
        {
            "model": str(model),
            "data": [str(p) for p in data],
            "task": meta["task"],
            "model_step": model_step,
            "plain_mlp_baseline": baseline_info,
            "plain_mlp_baseline_skipped": skipped,
        }
    )
    if plot:
        plot_report(report, plot)
    return report


def plot_report(report: Mapping[str, Any], path: str | os.PathLike) -> None:
    """A PNG of every model's normalised MSE against the horizon step (needs matplotlib)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise MbrlError("--plot needs matplotlib (pip install matplotlib)") from None
    fig, ax = plt.subplots(figsize=(6, 4))
    steps = list(range(1, report["horizon"] + 1))
    for name, r in report["models"].items():
        ax.plot(steps, r["nmse"], label=name)
    ax.set_xlabel("horizon step")
    ax.set_ylabel("normalised MSE")
    ax.set_yscale("log")
    ax.legend()
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    from mbrl_tools.core.outputs import atomic_output

    with atomic_output(path) as tmp:  # whole or not at all; a full disk: one line
        fig.savefig(tmp, format=Path(path).suffix.lstrip(".").lower() or "png", dpi=120)
    plt.close(fig)
