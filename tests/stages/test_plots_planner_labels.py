"""The plan-eval bar chart's row labels name each planner's parameters from the registry."""

from __future__ import annotations

from mbrl_tools.planners import registry
from mbrl_tools.planners.config import parameter_field
from mbrl_tools.stages.plots import _row_label

ROW = {"samples": 8, "horizon": 3, "temperature": 0.01, "mppi_temperature": 0.5}


def test_a_swept_rows_label_shows_s_h_and_the_temperature_its_planner_declares():
    assert _row_label({**ROW, "label": "a", "planner": "smc"}, True) == "a (S=8 H=3 τ=0.01)"
    assert _row_label({**ROW, "label": "a", "planner": "mppi"}, True) == "a (S=8 H=3 λ=0.5)"
    assert _row_label({**ROW, "label": "a", "planner": "cem"}, True) == "a (S=8 H=3)"
    assert _row_label({**ROW, "label": "a", "planner": "none"}, True) == "a"  # the proposal alone
    assert (
        _row_label({**ROW, "label": "a", "planner": "pets"}, True) == "a (S=8 H=3)"
    )  # an older file's planner
    assert _row_label({**ROW, "label": "a", "planner": "smc"}, False) == "a"


def test_every_planner_with_a_temperature_shows_its_symbol():
    for e in registry.entries():
        if e.uses_model and e.temperature:
            row = {**ROW, e.temperature: 0.25, "label": e.name, "planner": e.name}
            assert f"{parameter_field(e.temperature).metadata['symbol']}=0.25" in _row_label(
                row, True
            )
