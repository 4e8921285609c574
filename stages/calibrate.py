"""``exo calibrate``: the relaxed person held in static poses, and their gravity's base
parameters fitted (:mod:`exo.model.calibration`, docs/calibration.md).

Layout under ``<artifacts>/calibrate/<hash>/`` (``hash`` covers the plant, the
``simulate`` case — body, squat, step, world draw — and the ``calibration`` section)::

    person.json   the person file: the identified base parameters with standard errors
                  and 95 % intervals, the sensor's bias and relative cuff gains, the
                  passive stiffness and the straps' stiffness as fitted, the poses, the
                  residuals, what was dropped and why, the manoeuvre's and the fit's time,
                  the world drawn and (a simulation knows it) the true person's parameters.
                  ``exo simulate --person`` and ``simulate.person`` read it.
"""

from __future__ import annotations

import json
from pathlib import Path

from exo.model.calibration import calibrate
from exo.pipeline.load import ExoConfig
from exo.pipeline.stage_graph import CALIBRATE
from exo.sim.case import configured_case

CALIBRATE_FORMAT = 1
"""Bump when person.json's content changes for the same config."""


def run(cfg: ExoConfig, root: Path | None = None, force: bool = False) -> tuple[Path, dict, dict]:
    """Calibrate ``cfg.simulate``'s person; return the artifact folder, its manifest and
    the person file's content."""
    case = configured_case(cfg.model_copy(update={"simulate": cfg.simulate.model_copy(
        update={"person": None})}), cfg.simulate)
    key = CALIBRATE.key(cfg, format=CALIBRATE_FORMAT)
    with CALIBRATE.open(key, root) as stage:
        if (cached := stage.cached(force)) is not None:
            return stage.folder, cached, json.loads((stage.folder / "person.json").read_text())
        stage.begin()
        person = calibrate(cfg, case)

        def build(tmp: Path) -> dict:
            (tmp / "person.json").write_text(json.dumps(person, indent=2))
            return {"condition_number": person["condition_number"],
                    "manoeuvre_s": person["manoeuvre_s"], "compute_s": person["compute_s"],
                    "base_error_pct": person["truth"]["error_pct"]}

        return stage.folder, stage.publish(build, cfg=cfg), person
