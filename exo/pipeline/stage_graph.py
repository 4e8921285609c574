"""The stage graph, declared once: every stage's reads, upstream stages, reach rule and command.

A light module (the stage protocol's declarations, the controller registry; no CasADi,
no h5py), so the CLI builds its command list and examples from it without importing the
stages.  Keys and the locators of upstream artifacts are :mod:`exo.pipeline.keys`'s; adding a
stage is a :class:`~exo.pipeline.stage.StageSpec` here and a module under ``stages/``.
"""

from __future__ import annotations

from exo.config import registry
from exo.config.cache_keys import SOLVER_MODE
from exo.pipeline.stage import StageSpec

PLANT_READS = ("human", "robot", "straps", "nmpc", "disturbance", "simulation", "trajectories",
               "world")
"""The plant, the expert and the squats: what every closed-loop stage reads."""

DATA_READS = (*PLANT_READS, "dataset", *registry.sections_read())
"""What gen-data's rollouts read (less :data:`~exo.config.cache_keys.SOLVER_MODE`); a controller's own
section only when it is the expert (``dataset.expert``: exo.config.cache_keys prunes the rest)."""

TRAIN_IGNORES = ("dnn.threads", "dnn.chunk_rows", "dnn.checkpoint_every", "dnn.data")
"""``dnn`` fields that change how training runs, not the model it gives."""

CONTROLLER_READS = ("nmpc", "hybrid", "guard", *registry.sections_read())
"""What the controllers read: the expert, the PI and the guard, and every registered
controller's own section (:mod:`exo.config.registry`; left out of a key at its defaults)."""

EVAL_READS = ("human", "robot", "straps", *CONTROLLER_READS, "disturbance", "simulation",
              "trajectories", "evaluation", "world", "motion.export_model", "calibration")
"""What the evaluation reads besides the model (``nmpc.solver``: how, not what)."""

ROUND_READS = (*PLANT_READS, "dataset.trajectories", "dataset.control_steps",
               "dataset.cycles_per_run", "dataset.initial_offset_deg", "dataset.seed", "hybrid",
               "dagger.controller", "dagger.sampling", "dataset.expert",
               *registry.sections_read())
"""What a DAgger round's rollouts read: the plant and expert (``dataset.expert``, with its
section when it has one), the dataset fields a sampled plan uses, the hybrid's gains (it
may be the learner; so may a registered learned controller with a section of its own:
a section is in the key only for what runs), which learner and where it is rolled
out.  Not ``dagger.rounds``/``epochs``/...: adding a round keeps every earlier one (the
previous model's hash covers how it was trained).  Not ``guard``: the learner always runs
unguarded in DAgger (with an NMPC fallback the expert would drive the very states DAgger
is after)."""

SIMULATE_READS = (*PLANT_READS, "simulate", *(r for r in CONTROLLER_READS if r != "nmpc"),
                  "motion.export_model",
                  "evaluation.population.error_bounds")
"""What ``exo simulate`` reads: the plant, its case, the controllers, the .mot names, and the
bounds its summary judges the run by (within the population's bounds or not)."""

ROLLOUT_IGNORES = (*SOLVER_MODE, "world.study")
"""What no stage but evaluate's key holds: how the solver runs, and the world study."""

GEN_DATA = StageSpec(
    "gen-data", DATA_READS, ROLLOUT_IGNORES, reach="key", command="gen-data",
    example="exo gen-data --config configs/smoke.yaml --workers 2")
TRAIN = StageSpec(
    "train", ("dnn",), TRAIN_IGNORES, config_field=None, upstream=("gen-data", "dagger-round"),
    reach="key", command="train", example="exo train --config configs/smoke.yaml")
DAGGER_ROUND = StageSpec("dagger-round", ROUND_READS, ROLLOUT_IGNORES,
                         upstream=("gen-data", "dagger-round", "train"), reach="key")
NOT_RECORDED = ("evaluation.recorded", "evaluation.controllers", "motion.export_model")
"""What the stages that read ``evaluation`` for its population alone (DAgger's summary,
certify) leave out: the recorded squats, the controllers of the unseen case and the names
of the .mot files they never write."""

DAGGER = StageSpec(
    "dagger", (*EVAL_READS, "dagger"), (*ROLLOUT_IGNORES, *NOT_RECORDED),
    upstream=("dagger-round", "train"), reach="key", command="dagger",
    example="exo dagger --config configs/population.yaml --set dagger.rounds=1")
EVALUATE = StageSpec(
    "evaluate", EVAL_READS, SOLVER_MODE, upstream=("train",), reach="key", command="evaluate",
    example="exo evaluate --config configs/smoke.yaml --set evaluation.population.bmi=[18,35]")
REPORT = StageSpec(
    "report", ("report",), config_field=None, upstream=("train", "evaluate", "dagger", "certify"),
    reach="key", command="report", example="exo report --config configs/smoke.yaml")
SIMULATE = StageSpec(
    "simulate", SIMULATE_READS, ROLLOUT_IGNORES, upstream=("train",), reach="manifest",
    command="simulate",
    example="exo simulate --mass 55 --height 1.5 --cycle-time 1.75 --disturbance")
CERTIFY = StageSpec(
    "certify", (*EVAL_READS, "certify"), (*SOLVER_MODE, "world.study", *NOT_RECORDED),
    upstream=("train",), reach="key", command="certify",
    example="exo certify --config configs/paper.yaml --controller hybrid --epsilon 0.01")
EXPORT = StageSpec(
    "export", ("hybrid", "evaluation.control_step"), config_field=None, upstream=("train",),
    reach="manifest", command="export",
    example="exo export --config configs/smoke.yaml --precision float64 --verify")
MOTION = StageSpec("motion", ("motion", "simulation.joint_lower_deg", "simulation.joint_upper_deg"),
                   command="motion import",
                   example="exo motion import tests/data/opencap_squats1.mot --mass 70 --height 1.75")
CROSSCHECK = StageSpec("crosscheck", SIMULATE_READS, ROLLOUT_IGNORES, upstream=("simulate",),
                       command="crosscheck",
                       example="exo crosscheck --engine mujoco --config configs/smoke.yaml --every 10")
HIL = StageSpec("hil", SIMULATE_READS, ROLLOUT_IGNORES, upstream=("train",), command="hil",
                example="exo hil --config configs/smoke.yaml --fault burst@300:50")

CALIBRATE = StageSpec("calibrate", (*PLANT_READS, "simulate", "calibration"), ROLLOUT_IGNORES,
                      command="calibrate",
                      example="exo calibrate --config configs/realistic.yaml --mass 80 --height 1.9")

STAGES: dict[str, StageSpec] = {s.name: s for s in (GEN_DATA, TRAIN, DAGGER_ROUND, DAGGER,
                                                    EVALUATE, REPORT, SIMULATE, EXPORT,
                                                    CERTIFY, MOTION, CROSSCHECK, HIL,
                                                    CALIBRATE)}
"""Every cached stage by its artifact folder's name: the stage graph (``upstream``), how
the store finds what a config reaches (``reach``), the command that builds each."""


def graph_lines(stages: dict[str, StageSpec] | None = None) -> list[str]:
    """The stage graph as text, one line a stage: ``upstream, … ─▶ stage  (exo COMMAND;
    gc: RULE)``, in the registry's order (docs/architecture.md holds it)."""
    out = []
    for s in (stages or STAGES).values():
        up = ", ".join(s.upstream) if s.upstream else "the config"
        how = f"exo {s.command}" if s.command else "built by another command"
        rule = {"key": "by key", "manifest": "by manifest", None: "kept (no rule)"}[s.reach]
        out.append(f"{up} ─▶ {s.name}  ({how}; gc: {rule})")
    return out


def check_graph(stages: dict[str, StageSpec] | None = None) -> list[str]:
    """What is wrong with the declared graph: an upstream that is no stage, a reach rule
    that is none of the known ones (empty: nothing)."""
    stages = stages or STAGES
    out = []
    for s in stages.values():
        out += [f"{s.name}: upstream {u!r} is no stage" for u in s.upstream if u not in stages]
        if s.reach not in ("key", "manifest", None):
            out.append(f"{s.name}: reach {s.reach!r} is none of key, manifest, None")
    return out




if __name__ == "__main__":  # docs/architecture.md's graph: python -m exo.pipeline.stage_graph
    print("\n".join(graph_lines()))
