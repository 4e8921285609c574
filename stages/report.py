"""``exo report``: the paper's figures and numbers, recomputed from artifacts only.

Reads ``train/<key>/history.json`` and ``evaluate/<key>/{results.h5, metrics.json}``
(never simulates) and writes ``<artifacts>/report/<key>/``::

    report.md, report.html    the table "paper vs this run", the goals, the population
                              envelope and its diverged runs by name
    fig4_training_mse.png     train / validation MSE per epoch
                              (report.html: the unseen case and each recorded squat
                              animated under the hybrid, exo.report.animation; a time cursor
                              over figs. 5–8)
    fig5_tracking.png         T_int vs T_intd per joint: hybrid, NMPC-DNN, NMPC
    fig6_hybrid_split.png     hybrid T_R and its DNN and PI parts
    fig7_robot_states.png     robot angles and velocities under the hybrid
    fig8_human_torque.png     human joint torque with the hybrid robot and alone
    population_cycle_time.png  robustness map per controller, bodies × cycle time
    population_disturbance.png robustness map per controller, bodies × disturbance scale
    dagger_rounds.png         the envelope per DAgger round (with dagger.rounds, evaluated)
    (a section)               the certificate of ``exo certify`` on this config, when there
    table.json                the paper table and the goals, for ``exo report``'s terminal

The figures are :mod:`exo.report.figures`', the goal judgements :mod:`exo.report.goals`', the tables
:mod:`exo.report.summaries`' (shared with the terminal), the Markdown/HTML :mod:`exo.report.markup`'s;
this module assembles them into the cached artifact.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from exo import __version__
from exo.config.names import CONTROLLER_LABELS as LABELS
from exo.data.dataset import dataset_hash, expert_by_step
from exo.net.policy import plant_warning
from exo.pipeline.keys import report_key
from exo.pipeline.load import ExoConfig
from exo.pipeline.stage_graph import REPORT
from exo.report.figures import (
    case_title,
    fig_dagger,
    fig_human,
    fig_margins,
    fig_population,
    fig_sensitivity,
    fig_split,
    fig_states,
    fig_tracking,
    fig_training,
)
from exo.report.goals import goals, population_goals, round_goals
from exo.report.markup import render
from exo.report.player import cursor_overlay, player_html, report_scenes
from exo.report.summaries import (
    certificate_caption,
    certificate_failures,
    certificate_table,
    controllers_table,
    dagger_table,
    envelope_share_table,
    envelope_table,
    joints,
    margins_table,
    paper_table,
    recorded_table,
    sensitivity_table,
    with_round_zero_training,
    world_table,
)
from exo.sim.h5io import read_group


def dagger_blocks(summary: dict, pop: dict, figure: bool = True) -> list[tuple]:
    """The report's DAgger section: a table per round and the envelope figure."""
    head, rows = dagger_table(with_round_zero_training(summary["rounds"]),
                              round_goals(summary, pop))
    return [("h2", f"DAgger ({summary['controller']} drives, the NMPC labels)"),
            ("p", "Round 0 is exo train's model (on the gen-data set); each round adds the "
                  "states its predecessor's controller visited, labelled by the expert, and "
                  "retrains warm-started. "
                  "Cells: stable / within bounds, of the population's. Validation MSE from "
                  "round 1 on includes the rounds' own held-out runs (states the learner "
                  "visited, harder than the expert's)."),
            ("table", head, rows),
            *([("img", "dagger_rounds.png", "robustness envelope per DAgger round")] if figure
              else [("p", "The rounds were not evaluated on the population "
                          "(dagger.evaluate_rounds: false).")])]


def _figures(tmp: Path, history: list[dict], runs: dict[str, dict], metrics: dict,
             dagger: dict | None, panels: dict | None = None) -> bool:
    """Every figure of the report into ``tmp``; whether the DAgger figure was drawn (only
    when every round was evaluated on the population).  ``panels`` gets the time plots'
    panel geometry by file name (for the animation's time cursor)."""
    title = case_title(metrics["case"])
    hy = metrics["controllers"]["hybrid"]
    pop = metrics["population"]
    panels = {} if panels is None else panels
    fig_training(history, tmp / "fig4_training_mse.png")
    panels["fig5_tracking.png"] = fig_tracking(runs, tmp / "fig5_tracking.png", title)
    panels["fig6_hybrid_split.png"] = fig_split(runs["hybrid"], tmp / "fig6_hybrid_split.png",
                                                title)
    panels["fig7_robot_states.png"] = fig_states(runs["hybrid"], tmp / "fig7_robot_states.png",
                                                 title)
    panels["fig8_human_torque.png"] = fig_human(
        runs["hybrid"], runs["none"], hy.get("human_torque_reduction_pct", [np.nan] * 3),
        tmp / "fig8_human_torque.png", title)
    fig_population(pop, "cycle", tmp / "population_cycle_time.png")
    fig_population(pop, "disturbance", tmp / "population_disturbance.png")
    if "sensitivity" in metrics.get("world", {}):
        fig_sensitivity(metrics["world"]["sensitivity"], tmp / "world_sensitivity.png")
    if "margins" in metrics.get("world", {}):
        fig_margins(metrics["world"]["margins"], tmp / "world_margins.png")
    evaluated = dagger is not None and all("envelope" in r for r in dagger["rounds"])
    if evaluated:
        fig_dagger(dagger["rounds"], round_goals(dagger, pop), tmp / "dagger_rounds.png")
    return evaluated


def world_blocks(metrics: dict) -> list[tuple]:
    """In a world: the envelope beside the ideal world's, the assistance error, and each
    effect alone (docs/world.md)."""
    w = metrics["world"]
    out: list[tuple] = [
        ("h2", "The world as it is"),
        ("p", "Every run drew its own world (seeded): " + ", ".join(w["effects"]) + ". The "
              "controllers read the sensors and their own human model's T_intd (Winter from "
              "the entered mass and height) at the sensed angles; tracking is against that "
              "T_intd. The assistance error is against the true person's T_intd: what the "
              "human model costs, which no controller can remove."),
    ]
    if "ideal" in w:
        out.append(("table", *world_table(metrics)))
    if "sensitivity" in w:
        out += [("p", "Each effect alone, at its size in this world, on "
                      f"{w['sensitivity']['cells']} bodies (the study cells of world.study):"),
                ("table", *sensitivity_table(metrics)),
                ("img", "world_sensitivity.png", "cells within bounds, each effect alone")]
    if "margins" in w:
        m = w["margins"]
        out += [("h2", "Robustness margins"),
                ("p", f"On {m['cells']} bodies (one {m['cycle_time']:g} s squat each), with the "
                      "loop delay, the actuator lag or the straps' stiffness changed one at a "
                      "time: the cells within bounds per controller, and its margin, the "
                      f"hardest setting at which it still holds {m['share']:.0%} of them with "
                      "every easier one (exo.evaluate.margins; —: not even the easiest)."),
                ("table", *margins_table(m)),
                ("img", "world_margins.png", "cells within bounds against delay, lag, stiffness")]
    return out


def expert_blocks(by_step: dict[str, dict]) -> list[tuple]:
    """The expert's tracking and chatter per control step over the training data."""
    rows = [[f"{step} ms", f"{q['runs']:,}", f"{q['runs_over_1pct']:,}",
             joints(q["worst_reversing_moves_pct"], ".1f"),
             joints(q["median_relative_error_pct"], ".1f"),
             joints(q["p95_relative_error_pct"], ".1f")] for step, q in by_step.items()]
    return [("h2", "The expert per control step (training data)"),
            ("p", "Every run of the dataset, per control step: how many reverse more than 1 % "
                  "of their moves with |Δu| > 1 N·m at some joint (the limit cycle at the "
                  "Nyquist frequency), and RMS(T_int − T_intd) as % of RMS T_intd, ankle / "
                  "knee / hip."),
            ("table", ["control step", "runs", "runs with > 1 % reversing moves",
                       "worst reversing moves %", "median error %", "95th percentile error %"],
             rows)]


def animation_blocks(scenes) -> dict[str, list[tuple]]:
    """Per animation group (:func:`exo.report.player.report_scenes`) its heading line and its
    player (the page's; report.md says where it is)."""
    return {group: [("p", f"The squat, animated ({caption}; docs/animation.md): the person "
                          "(tan) and the exoskeleton (blue) each drawn from its own angles, the "
                          "straps' forces on the person (red arrows), the joint torques as "
                          "bars. Play, or drag the slider"
                          + ("; the red line on the time plots below follows it (click a plot "
                             "to jump there)." if group == "unseen" else ".")),
                     ("html", player_html(s, group), "(The animation is in report.html.)")]
            for group, caption, s in scenes}


def _blocks(metrics: dict, tman: dict, dagger: dict | None, expected: bool,
            dagger_figure: bool, pgoals: list[tuple[str, str, bool]],
            players: dict[str, list[tuple]] | None = None,
            panels: dict | None = None, warnings: list[str] | None = None) -> list[tuple]:
    """The report's text, tables and figure references, in order (:mod:`exo.report.markup`);
    ``players``: :func:`animation_blocks`, ``panels``: the time plots' panels (a time cursor
    over each, moved by the unseen case's player)."""
    players, panels = players or {}, panels or {}
    case = metrics["case"]
    cfg_name = metrics.get("config_name", "?")
    hy = metrics["controllers"]["hybrid"]
    pop = metrics["population"]
    blocks: list[tuple] = [
        ("p", f"Unseen case: {case['mass']:g} kg / {case['height']:g} m, squat cycle "
              f"{case['cycle_time']:g} s × {case['n_cycles']}, held-out trajectory "
              f"{case['trajectory']}, control step {case['control_step'] * 1e3:g} ms, "
              f"disturbance {'on' if case['disturbance'] else 'off'}. Timings on "
              f"{metrics['cpu']} ({metrics['kernels']} kernels), measured in one run."),
        ("p", f"Made by exo {__version__} from the artifacts train/{tman['key']} (dataset "
              f"{tman.get('dataset_hash')}) and evaluate/{metrics['key']} (model "
              f"{metrics.get('model_hash')}); config: {cfg_name}."),
        *[("p", f"Warning: {w}.") for w in warnings or []],
        ("h2", "Paper vs this run"), ("table", *paper_table(metrics, tman)),
        ("h2", "Goals"),
        *([] if expected else [("p", f"This is the '{cfg_name}' config, a shrunken run (few "
                                     "bodies, few epochs) for tests and a first look: it is "
                                     "not expected to meet the paper's goals; "
                                     "`make reproduce` runs the paper's.")]),
        ("table", ["goal", "measured", "met"],
         [[g, m, "yes" if ok else ("NO" if expected else "no (not expected here)")]
          for g, m, ok in goals(metrics, tman)]),
        ("h2", "Per controller (unseen case)"),
        ("table", *controllers_table(metrics)),
    ]
    if metrics.get("recorded"):
        blocks.append(("h2", "Recorded squats"))
        blocks.append(("p", "Each recorded squat of evaluation.recorded (exo.motion.recorded: converted to "
                            "exo's angles, filtered, resampled at the control step) for every "
                            "controller, at the unseen case's control step and disturbance."))
        blocks.append(("table", *recorded_table(metrics)))
        for i in range(len(metrics["recorded"])):
            blocks.extend(players.get(f"recorded-{i}", []))
    if "rms_dnn_part" in hy:
        blocks.append(("p", "Hybrid torque split, RMS N·m (ankle / knee / hip): DNN "
                       + joints(hy["rms_dnn_part"], ".1f") + "; P " + joints(hy["rms_p_part"])
                       + "; I " + joints(hy["rms_i_part"]) + "."))
    for fig, alt in (("fig4_training_mse.png", "training MSE"), ("fig5_tracking.png", "tracking"),
                     ("fig6_hybrid_split.png", "hybrid split"), ("fig7_robot_states.png", "robot states"),
                     ("fig8_human_torque.png", "human torque")):
        if fig == "fig5_tracking.png":
            blocks.extend(players.get("unseen", []))
        cursor = ("unseen", cursor_overlay(panels[fig])) if fig in panels and "unseen" in players \
            else None
        blocks.append(("img", fig, alt, cursor))
    b = pop["error_bounds"]
    blocks.append(("h2", "Population (SPEC §9)"))
    blocks.append(("p", f"{len(pop['cells'])} cells (bodies × cycle time, bodies × "
                        f"disturbance scale), {pop['tasks']} runs per controller over the "
                        f"held-out trajectories. A cell is stable when none of its runs "
                        f"diverged, and within bounds when every run's RMS(T_int − T_intd) "
                        f"is at most {b[0]:.0%} / {b[1]:.0%} / {b[2]:.0%} of RMS(T_intd) at "
                        f"ankle / knee / hip. Error figures stand on the stable cells only; "
                        f"diverged runs are counted, never averaged."))
    blocks.append(("table", *envelope_table(pop)))
    known = envelope_share_table(metrics, pop)
    if known is not None:
        blocks.append(("h2", "What the network knew"))
        blocks.append(("p", "The share of each run's steps at which the network's input was "
                            "outside its training envelope by the runtime guard's test "
                            "(guard.kind, guard.margin), whether the guard is on or not: "
                            "there the network extrapolates. A cell's figure is its worst "
                            "run's."))
        blocks.append(("table", *known))
    if pgoals:
        blocks.append(("p", "Population goals (learned controllers that hold across the adult "
                            "population):"))
        blocks.append(("table", ["goal", "measured", "met"],
                       [[g, m, "yes" if ok else "NO"] for g, m, ok in pgoals]))
    if "world" in metrics:
        blocks.extend(world_blocks(metrics))
    if dagger is not None:
        blocks.extend(dagger_blocks(dagger, pop, dagger_figure))
    blocks.append(("img", "population_cycle_time.png", "robustness map, bodies × cycle time"))
    blocks.append(("img", "population_disturbance.png", "robustness map, bodies × disturbance"))
    div = [[f"{c['height']:.2f} m / BMI {c['bmi']:g}", f"{c['cycle_time']:g}",
            f"{c['disturbance_scale']:g}", LABELS[name], "; ".join(m["diverged_runs"])]
           for c in pop["cells"] for name, m in c["controllers"].items() if m["diverged"]]
    if div:
        blocks.append(("h2", "Diverged runs"))
        blocks.append(("table", ["body", "cycle s", "disturbance ×", "controller", "runs"], div))
    return blocks


def _span(lo_hi, unit: str = "") -> str:
    lo, hi = lo_hi
    return f"{lo:g}{unit}" if lo == hi else f"{lo:g}–{hi:.3g}{unit}"


def certificate_blocks(cert: dict) -> list[tuple]:
    """``exo certify``'s certificate: the claim per controller, what it is about, and the
    first failures with the command that runs each again."""
    d = cert["distribution"]
    body = ("a table of " + str(len(d["bodies"])) + " bodies" if d.get("bodies")
            else f"height {d['heights'][0]:g}–{d['heights'][1]:g} m, BMI "
                 f"{d['bmi'][0]:g}–{d['bmi'][1]:g}")
    out: list[tuple] = [
        ("h2", "Certificate"),
        ("p", certificate_caption(cert) + ". Runs drawn independently: " + body
              + f", cycle time {_span(d['cycle_times'], ' s')}, disturbance "
              f"×{_span(d['disturbance_scales'])} at "
              + ("a uniform phase in " + _span(d["disturbance_phase"], " rad")
                 if d["disturbance_phase"][0] != d["disturbance_phase"][1]
                 else f"phase {d['disturbance_phase'][0]:g} rad")
              + f", trajectories {', '.join(map(str, d['trajectories']))}, control "
              f"step {d['control_step'] * 1e3:g} ms"
              + (", each in its own draw of the world" if d.get("world") else "")
              + ". A claim is about this distribution and this simulated world, not about a "
                "person outside them."),
        ("table", *certificate_table(cert)),
        ("p", " ".join(f"{LABELS.get(n, n)}: {c['claim']}." for n, c in
                       cert["controllers"].items())),
    ]
    failures = certificate_failures(cert, limit=5)
    if failures:
        out += [("p", "Failures (the first of each controller, with the command that runs it "
                      "again):"), ("list", failures)]
    return out


def run(cfg: ExoConfig, *, train_folder: Path, evaluate_folder: Path,
        dagger_folder: Path | None = None, dataset: Path | None = None,
        certify_folders: list[Path] | None = None,
        root: Path | None = None, force: bool = False) -> tuple[Path, dict]:
    """Write the report of a trained model's evaluation (and DAgger rounds).

    Of ``cfg`` the report reads only ``report.goals_expected``: whether a missed goal is a
    failure ("NO") or expected of a shrunken config ("no (not expected here)"); it is in the
    key with the upstream artifacts' keys.
    """
    goals_expected = cfg.report.goals_expected
    history = json.loads((train_folder / "history.json").read_text())
    tman = json.loads((train_folder / "manifest.json").read_text())
    metrics = json.loads((evaluate_folder / "metrics.json").read_text())
    results = evaluate_folder / "results.h5"
    dagger = None
    if dagger_folder is not None:
        dagger = json.loads((dagger_folder / "summary.json").read_text())
        dagger["key"] = json.loads((dagger_folder / "manifest.json").read_text())["key"]
    certs = []
    for folder in certify_folders or []:
        cert = json.loads((folder / "certificate.json").read_text())
        cert["key"] = json.loads((folder / "manifest.json").read_text())["key"]
        certs.append(cert)
    cert_keys = "+".join(c["key"] for c in certs) or None
    # what the terminal warned when the model was used: in the report's header too
    own = plant_warning(train_folder, cfg)
    warnings = [own] if own else list(metrics.get("warnings", []))
    key = report_key(cfg, tman["key"], metrics["key"], dagger["key"] if dagger else None,
                     cert_keys)
    # the expert per control step, from the model's training data (only when the dataset
    # given is that one: its hash is the train manifest's, which the key holds)
    by_step = (expert_by_step(dataset) if dataset is not None and dataset.is_file()
               and dataset_hash(dataset) == tman.get("dataset_hash") else None)
    with REPORT.open(key, root) as stage:
        if (cached := stage.cached(force)) is not None:
            return stage.folder, cached
        stage.begin()
        runs = {k: read_group(results, f"unseen/{k}") for k in ("nmpc", "nmpc-dnn", "hybrid", "none")}

        def build(tmp: Path) -> dict:
            panels: dict = {}
            dagger_figure = _figures(tmp, history, runs, metrics, dagger, panels)
            pgoals = population_goals(metrics["population"])
            players = animation_blocks(report_scenes(results, metrics))
            blocks = _blocks(metrics, tman, dagger, goals_expected, dagger_figure, pgoals,
                             players, panels, warnings)
            if by_step:
                at = next(i for i, b in enumerate(blocks) if b[:2] == ("h2", "Per controller (unseen case)"))
                blocks[at:at] = expert_blocks(by_step)
            if len(certs) > 1:  # the same draws certified twice: say what that costs
                blocks += [("h2", "Certificates"),
                           ("p", "This config was certified with both designs on the same "
                                 "draws. Each claim holds at its stated confidence on its own; a "
                                 "claim chosen after seeing the other (a sequential run started "
                                 "because the fixed one failed) holds at 1 − 2δ.")]
            for cert in certs:
                blocks.extend(certificate_blocks(cert))
            md, ht = render(blocks, "exo report — Hybrid NMPC-DNN-PI, paper vs this run", tmp)
            (tmp / "report.md").write_text(md)
            (tmp / "report.html").write_text(ht)
            head, rows = paper_table(metrics, tman)
            (tmp / "table.json").write_text(json.dumps({"head": head, "rows": rows,
                                                        "goals": goals(metrics, tman),
                                                        "population_goals": pgoals,
                                                        "goals_expected": goals_expected,
                                                        "warnings": warnings,
                                                        "config_name": metrics.get("config_name", "?")},
                                                       indent=2))
            return {"report": "report.md", **({"warnings": warnings} if warnings else {})}

        return stage.folder, stage.publish(build, cfg=cfg, upstream={
            "train": tman["key"], "evaluate": metrics["key"],
            **({"dagger": dagger["key"]} if dagger else {}),
            **({"certify": cert_keys} if cert_keys else {}),
            "dataset": tman.get("dataset_hash"), "model": metrics.get("model_hash")})
