"""``exo crosscheck``: exo's coupled plant against MuJoCo (:mod:`exo.sim.crosscheck`,
docs/crosscheck.md), from one stored run of ``exo simulate``.

Layout under ``<artifacts>/crosscheck/<hash>/`` (``hash`` covers the run's config as the
simulate stage reads it, ``run.h5``'s checksum, ``every``, whether the closed loop ran, a
learned controller's model hash, the MuJoCo version and the package version)::

    model.xml         the coupled plant as MJCF (exo.sim.mjcf.mjcf), for a person to read
                      and for MuJoCo's own tools (python -m mujoco.viewer --mjcf model.xml)
    crosscheck.json   the figures, per joint (ankle, knee, hip) where a figure has joints:
                      model      the MJCF's parameters read back through MuJoCo's API
                                 beside the case's, and the largest difference
                      dynamics   MuJoCo's G (qfrc_bias at rest) and M against exo's, both
                                 chains, at every `every`-th recorded pose
                      one_step   one control step from every `every`-th recorded state,
                                 MuJoCo against exo (exo.sim.crosscheck.one_step_check)
                      closed_loop  the run's controller with the plant in MuJoCo against
                                 exo's run: tracking and torque-reduction figures, and
                                 the series' largest difference; rounding_floor the same
                                 for exo against itself from a start 1e-15 rad away
                      tolerances, within_tolerance   what one_step is held to

No stage imports another: the command runs ``exo simulate``'s stage first when it is not
given a run, and hands its folder here.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import h5py
import numpy as np

from exo.config.names import LEARNED
from exo.config.registry import make_controller
from exo.core.artifacts import file_checksum
from exo.core.errors import ExoError, Hint
from exo.model.chain import JOINTS
from exo.net.policy import load_policy, model_hash
from exo.nmpc.kernels import kernels_for
from exo.pipeline.load import ExoConfig, validate
from exo.pipeline.stage_graph import CROSSCHECK
from exo.sim import crosscheck as xc
from exo.sim import mjcf as mj
from exo.sim.case import configured_case
from exo.sim.h5io import read_group
from exo.sim.metrics import run_metrics
from exo.sim.simulator import RunResult, simulate

CROSSCHECK_FORMAT = 1
"""Bump when crosscheck.json's content changes for the same inputs."""

ANGLE_TOL = 1e-7
"""rad: the largest end-state angle difference of one control step (docs/crosscheck.md:
both engines take the same RK4 steps, so only rounding differs, ~1e-15 rad)."""
TINT_TOL = 1e-4
"""N·m: the largest end-state T_int difference, K_s (1000 N·m/rad) × ANGLE_TOL."""

ROUNDING_PROBE = 1e-15
"""rad added to the robot's start angles for exo's run against itself (the closed loop's
rounding floor)."""
FLOOR_FACTOR = 10.0
"""MuJoCo's closed loop is within the rounding floor when its largest T_int difference is
at most this × exo's against itself (+ 1e-9 N·m)."""

ENGINES = ("mujoco",)
"""The engines a cross-check can run the plant in."""


def read_run(folder: Path) -> tuple[ExoConfig, dict, dict, dict]:
    """A simulate artifact's config (the resolved one it recorded), its robot and alone
    series and its file attributes; one line when the folder holds no such run."""
    path = Path(folder) / "run.h5"
    if not path.is_file():
        raise ExoError(f"run: {path} not found; give an `exo simulate` artifact folder "
                       "(artifacts/simulate/<hash>/)", argument="run")
    try:
        with h5py.File(path, "r") as f:
            attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
            groups = set(f.keys())
    except OSError as exc:
        raise ExoError(f"run: {path} is not readable HDF5 ({exc})", argument="run") from None
    if "config" not in attrs or not {"robot", "alone"} <= groups:
        raise ExoError(f"run: {path} is not an `exo simulate` run (no config or no "
                       "/robot and /alone groups)", argument="run")
    cfg = validate(json.loads(attrs["config"]))
    return cfg, read_group(path, "robot"), read_group(path, "alone"), attrs


def _controller(cfg: ExoConfig, kernels, model: Path | None):
    name = cfg.simulate.controller
    if name not in LEARNED:
        return make_controller(name, cfg, kernels)
    if model is None:
        raise ExoError(f"model: the run's controller {name} needs its trained model for the "
                       "closed loop (--model FOLDER), or leave the closed loop out",
                       argument="model", hint=Hint("train"))
    policy, meta = load_policy(model, cfg)
    return make_controller(name, cfg, kernels, policy, meta["input_set"])


def _model_figures(plant: xc.MujocoPlant, case) -> dict:
    """The MJCF's parameters read back beside the case's, per chain."""
    rb = mj.read_back(plant.model)
    out: dict = {}
    worst = 0.0
    for c, p in (("human", case.human), ("robot", case.robot)):
        for field, got in (("mass", rb.mass[c]), ("com", rb.com[c]), ("inertia", rb.inertia[c]),
                           ("length", rb.length[c])):
            want = np.asarray(getattr(p, field), float)
            out[f"{c}_{field}"] = {"config": want.tolist(), "mujoco": got.tolist()}
            worst = max(worst, float(np.max(np.abs(got - want))))
    for field, got, want in (("strap_stiffness", rb.stiffness, case.strap[0:3]),
                             ("strap_damping", rb.damping, case.strap[3:6]),
                             ("sensing_delay", rb.sensing_delay, np.full(3, case.sensing_delay))):
        out[field] = {"config": np.asarray(want).tolist(), "mujoco": got.tolist()}
        worst = max(worst, float(np.max(np.abs(got - want))))
    out["substep"] = {"config": case.substep, "mujoco": rb.timestep}
    out["gravity"] = rb.gravity.tolist()
    out["max_difference"] = max(worst, abs(rb.timestep - case.substep))
    return out


def crosscheck(cfg: ExoConfig, robot: dict, alone: dict, every: int, closed_loop: bool,
               model: Path | None) -> tuple[dict, str]:
    """The figures (crosscheck.json's content) and the MJCF text of the run's case."""
    mujoco = mj.require_mujoco()
    case = configured_case(cfg, cfg.simulate)
    mj.check_case(case)
    kernels = kernels_for(cfg)
    plant = xc.MujocoPlant(case)
    out: dict = {"engine": "mujoco", "mujoco_version": mujoco.__version__,
                 "joints": list(JOINTS), "controller": cfg.simulate.controller,
                 "plant_calls": case.plant_calls, "substeps": case.substeps,
                 "substep_s": case.substep, "control_step_s": case.control_step,
                 "tolerances": {"angle_rad": ANGLE_TOL, "T_int_Nm": TINT_TOL}}
    out["model"] = _model_figures(plant, case)
    poses = np.concatenate([robot["theta_h"][::every], robot["theta_r"][::every]])
    out["dynamics"] = xc.model_check(case, poses, plant)
    out["one_step"] = xc.one_step_check(case, robot, kernels, every, plant)
    o = out["one_step"]
    out["within_tolerance"] = bool(
        max(max(o["theta_h"]), max(o["theta_r"])) <= ANGLE_TOL and max(o["T_int"]) <= TINT_TOL)
    if closed_loop:
        ctl = _controller(cfg, kernels, model)
        exo_run = RunResult(robot, controller=cfg.simulate.controller)
        exo_alone = RunResult(alone, controller="none")
        mj_run = xc.closed_loop(case, ctl)
        mj_alone = xc.closed_loop(case, None)
        out["closed_loop"] = xc.compare_runs(run_metrics(exo_run, exo_alone),
                                             run_metrics(mj_run, mj_alone), robot, mj_run.series)
        out["closed_loop"]["wall_time_s"] = mj_run.wall_time + mj_alone.wall_time
        # the loop's own sensitivity to rounding: exo against itself from a start a few
        # units in the last place away (a controller with a switching law, NMPC + PI's
        # anti-windup, amplifies 1e-15 rad to 1e-4 N·m within a squat: docs/crosscheck.md)
        probe = replace(case, robot_offset=case.robot_offset + ROUNDING_PROBE)
        floor = simulate(probe, _controller(cfg, kernels, model), kernels)
        f = xc.compare_runs(run_metrics(exo_run, exo_alone), run_metrics(floor, exo_alone),
                            robot, floor.series)
        cl = out["closed_loop"]
        cl["rounding_floor"] = {"probe_rad": ROUNDING_PROBE, "difference": f["difference"],
                                "series_max_difference": f["series_max_difference"]}
        cl["within_rounding_floor"] = bool(all(
            m <= FLOOR_FACTOR * fl + 1e-9 for m, fl in zip(
                cl["series_max_difference"]["T_int"], f["series_max_difference"]["T_int"],
                strict=True)))
    return out, plant.xml


def run(run_folder: Path, every: int = 1, closed_loop: bool = True, model: Path | None = None,
        root: Path | None = None, force: bool = False) -> tuple[Path, dict]:
    """Cross-check the run in ``run_folder`` (an ``exo simulate`` artifact) in MuJoCo;
    return the artifact folder and its manifest (reused when it exists)."""
    if every < 1:
        raise ExoError(f"every: must be at least 1 (got {every})", argument="every")
    mujoco = mj.require_mujoco()
    cfg, robot, alone, attrs = read_run(run_folder)
    if "T_R" not in robot:
        raise ExoError("run: the run is of the human alone (simulate.controller none): "
                       "cross-check a run with a controller", argument="run")
    learned = cfg.simulate.controller in LEARNED
    if learned and model is None and attrs.get("model"):
        model = Path(attrs["model"])
    m_hash = model_hash(model) if closed_loop and learned and model is not None else None
    sp = CROSSCHECK
    key = sp.key(cfg, run=file_checksum(Path(run_folder) / "run.h5"), every=every,
                 closed_loop=closed_loop, model=m_hash, engine=f"mujoco {mujoco.__version__}",
                 format=CROSSCHECK_FORMAT)
    with sp.open(key, root) as stage:
        if (cached := stage.cached(force)) is not None:
            return stage.folder, cached
        stage.begin()
        figures, xml = crosscheck(cfg, robot, alone, every, closed_loop, model)
        figures["run"] = str(run_folder)

        def build(tmp: Path) -> dict:
            (tmp / "model.xml").write_text(xml)
            (tmp / "crosscheck.json").write_text(json.dumps(figures, indent=2))
            return {"engine": "mujoco", "mujoco_version": mujoco.__version__,
                    "within_tolerance": figures["within_tolerance"], "run": str(run_folder)}

        return stage.folder, stage.publish(build, cfg=cfg,
                                           upstream={"run": key_of(run_folder),
                                                     **({"model": m_hash} if m_hash else {})})


def key_of(folder: Path) -> str | None:
    """The simulate artifact's key (its manifest's), or None for a loose folder."""
    try:
        return json.loads((Path(folder) / "manifest.json").read_text()).get("key")
    except (OSError, ValueError):
        return None


def read_figures(folder: Path) -> dict:
    return json.loads((Path(folder) / "crosscheck.json").read_text())
