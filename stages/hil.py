"""``exo hil``: exo's plant in real time against the served controller over the wire.

The configured world (sensors, lag, model error; the ideal world when ``world`` is null)
runs the ``simulate:`` case at the control rate, one control step per tick of the wall
clock, and talks to the exported controller compiled and running as its own process
(:mod:`exo.export.serve`) through :mod:`exo.export.wire`: each step it sends a sensor packet and applies
the newest torque that has come back (:class:`exo.export.hil.WireController`, stepped by the
simulator's own loop).  The world's ``actuation.delay_steps`` is 0 here: the wire is the
delay.  Layout under ``<artifacts>/hil/<hash>/`` (``hash``: the case's config, the model,
the precision, the server's flags and the faults)::

    run.h5        /robot/<series> as exo simulate's, with T_R the served torque for step k
                  (held where no answer came), T_applied what the plant applied, and the
                  wire's series: rtt (s), deadline_miss, effective_delay (steps), served,
                  status and flag_* (in_envelope, fallback, saturated, watchdog, cold),
                  served_step_ns, T_served (NaN: no answer), tick_lag (s)
                  /alone/<series> the human alone on the same reference
    summary.json  exo simulate's figures plus ``wire`` (latency percentiles, deadline
                  misses, effective delay, the server's and the plant's counters, the
                  faults) and ``against_simulate`` (T_R against exo simulate's run with
                  ``world.actuation.delay_steps: 1``, computed here by the same library
                  call: bit-equal steps, max |ΔT_R|)

The export it serves is an ``exo export --with-server`` artifact (``exo hil`` makes it
first); the program is compiled from it into a temporary folder for the run.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from exo.export.hil import Faults, against, check_rates, run_served, simulated_reference
from exo.export.serve import ServerOptions, build_server
from exo.model.chain import JOINTS
from exo.net.policy import load_policy, model_hash
from exo.pipeline.load import ExoConfig, resolved_dict
from exo.pipeline.stage_graph import HIL
from exo.sim.h5io import write_run
from exo.sim.metrics import run_metrics

HIL_FORMAT = 1  # bump when summary.json's or run.h5's fields change


def run(cfg: ExoConfig, *, model: Path, export: Path, root: Path | None = None,
        force: bool = False, faults: Faults | None = None,
        options: ServerOptions | None = None, compare: bool = True) -> tuple[Path, dict]:
    """Run the HIL case against ``export``'s server (an export of ``model`` with
    ``--with-server``); return the artifact folder and its manifest."""
    faults = faults or Faults()
    options = options or ServerOptions()
    check_rates(cfg)
    model, export = Path(model), Path(export)
    policy, meta = load_policy(model, cfg)  # the model checked before any work
    mh = model_hash(model)
    exp_manifest = json.loads((export / "manifest.json").read_text())
    key = HIL.key(cfg, format=HIL_FORMAT, model=mh, export=exp_manifest.get("key"),
                  faults=faults.specs(), server=options.args(), compare=compare)
    with HIL.open(key, root) as stage:
        if (cached := stage.cached(force)) is not None:
            return stage.folder, cached
        stage.begin()
        with tempfile.TemporaryDirectory(prefix="exo-serve-") as tmp:
            exe = build_server(export, Path(tmp) / "exo_server")
            served = run_served(cfg, exe, faults, options)
        robot, alone = served.run, served.alone
        c = cfg.simulate
        summary = {**run_metrics(robot, alone), "joints": list(JOINTS),
                   "case": {"mass": c.body.mass, "height": c.body.height,
                            **{k: v for k, v in c.model_dump(mode="json").items()
                               if k not in ("body", "controller")}},
                   "controller": robot.controller, "wire": served.wire, "export": str(export),
                   "precision": exp_manifest.get("precision"), "model_hash": mh}
        if compare:
            ref = simulated_reference(cfg, policy, meta["input_set"])
            summary["against_simulate"] = against(ref.series, robot.series)

        def build(tmp: Path) -> dict:
            attrs = {"config": json.dumps(resolved_dict(cfg)), "model": str(model),
                     "export": str(export)}
            write_run(tmp / "run.h5", {"robot": robot, "alone": alone}, attrs)
            (tmp / "summary.json").write_text(json.dumps(summary, indent=2))
            return {"outcome": robot.outcome, "model_hash": mh, "faults": faults.specs(),
                    "deadline_misses": served.wire["deadline_misses"]}

        return stage.folder, stage.publish(build, cfg=cfg, upstream={"model": mh})
