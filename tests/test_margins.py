"""The robustness margins (exo.evaluate.margins, ``world.study.margins``): the sweeps, the margin
rule and the report's table and chart."""

from __future__ import annotations

import numpy as np
from conftest import SMOKE

from exo.evaluate.margins import SHARE, SWEEPS, margin, margins_study, setting, subset
from exo.evaluate.population import run
from exo.pipeline.load import load_config


def test_margin_is_the_hardest_setting_held_with_every_easier_one():
    assert margin((0, 1, 2, 3), (24, 23, 22, 24), 24) == 1  # 22 < 95 % of 24: stops at 1
    assert margin((0, 1, 2, 3), (24, 24, 24, 24), 24) == 3
    assert margin((1.0, 0.7), (20, 24), 24) is None  # not even the easiest
    assert SHARE == 0.95


def test_margins_on_the_smoke_population_and_their_report(tmp_path):
    """Each sweep's counts are those of the population run at that setting by itself (the
    delay sweep's 2 steps checked against a direct run); the margin follows the counts;
    the table has a row per controller and the chart is written."""
    from exo.report.figures import fig_margins
    from exo.report.summaries import margins_table

    sets = ["world={actuation: {delay_steps: 1, lag: 0.005}}", "world.study.margins=true",
            "world.study.margin_controllers=[nmpc, pi]", "evaluation.population.heights=[1.75]",
            "evaluation.population.bmi=[25.0]"]
    cfg = load_config(SMOKE, sets)
    m = margins_study(cfg, None, None, tmp_path, 1)
    assert m["cells"] == 1 and m["controllers"] == ["nmpc", "pi"]
    assert list(m["sweeps"]) == [kind for kind, _, _ in SWEEPS]
    direct = run(subset(load_config(SMOKE, [*sets, *setting("delay", 2)]), ["nmpc", "pi"]),
                 None, None, tmp_path / "direct", 1)
    for name in ("nmpc", "pi"):
        sw = m["sweeps"]["delay"]
        assert sw["within_bounds_cells"][name][2] == direct["envelope"][name]["within_bounds_cells"]
        assert sw["margin"][name] == margin(sw["values"], sw["within_bounds_cells"][name], 1)
    head, rows = margins_table(m)
    assert len(rows) == 2 and len(head) == 1 + sum(len(v) + 1 for _, v, _ in SWEEPS)
    fig_margins(m, tmp_path / "margins.png")
    assert (tmp_path / "margins.png").stat().st_size > 1000
    assert np.all(np.asarray(m["sweeps"]["lag"]["within_bounds_cells"]["nmpc"]) <= 1)
    # PI alone misses the bounds everywhere (docs/controllers.md): no margin at all
    assert all(sw["margin"]["pi"] is None for sw in m["sweeps"].values())
