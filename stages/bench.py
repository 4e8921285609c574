"""``exo bench``: speed figures measured in one run (compare them as ratios).

NMPC: the compiled Gauss–Newton SQP's time per control step over a closed-loop run of the
config's ``simulate`` case (at least ``min_steps`` steps), then IPOPT on the same problem
at a sample of the states that run visited, with the largest first-move difference.
World: what the world as it is adds per step (:func:`world_bench`).
"""

from __future__ import annotations

import ctypes
import dataclasses
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from exo.config.names import CONTROLLERS, INPUT_SETS
from exo.config.registry import make_controller
from exo.config.schema import DisturbanceObserver, World
from exo.core.artifacts import artifacts_root
from exo.core.machine import cpu_model
from exo.export.hil import serve_figures
from exo.hybrid.expert import NmpcController
from exo.hybrid.learned import GuardedController, HybridController, InputGuard
from exo.learn.fused_train import FusedMlp, flops_per_row, fma_peak
from exo.learn.rollouts import generate
from exo.learn.training import TensorRows, mse_full
from exo.model.world import active_effects
from exo.motion.files import read_table
from exo.motion.recorded import load_recording
from exo.native import compiled_loop
from exo.native.layout import OBS
from exo.net.network import build_mlp, column_names, input_width, observation_index
from exo.net.policy import CPolicy, NumpyPolicy
from exo.nmpc.kernels import kernels_for
from exo.nmpc.problem import NmpcProblem, build_nmpc_residual
from exo.nmpc.solver import GaussNewtonSolver, ipopt_replay, loosest_ipopt_tol
from exo.pipeline.load import ExoConfig, Guard, apply_overrides, load_config, validate
from exo.sim.case import make_case
from exo.sim.protocol import Observation
from exo.sim.simulator import simulate


def nmpc_bench(cfg: ExoConfig, min_steps: int = 1000, ipopt_samples: int = 200) -> dict:
    c = cfg.simulate
    kernels = kernels_for(cfg)
    cycles = max(c.n_cycles, int(np.ceil(min_steps * c.control_step / c.cycle_time)))
    case = make_case(cfg, mass=c.body.mass, height=c.body.height, cycle_time=c.cycle_time,
                     trajectory=c.trajectory, control_step=c.control_step,
                     disturbance=c.disturbance, n_cycles=cycles)
    ctl = NmpcController.from_config(cfg, kernels)
    run = simulate(case, ctl, kernels)
    s = run.series
    gn_t = s["solver_time"]
    step_t = s["step_time"]
    if cfg.world is not None:  # the NMPC solved at what it sensed (and, delayed, carried)
        s = {**s, "theta_r": s["theta_r_s"], "dtheta_r": s["dtheta_r_s"], "T_int": s["T_int_s"]}
    ip_t, diff = ipopt_replay(cfg, case, s, ipopt_samples, kernels)
    warm_tol, _ = loosest_ipopt_tol(cfg, case, s, min(30, ipopt_samples), kernels)
    ipw_t, diff_w = ipopt_replay(cfg, case, s, ipopt_samples, kernels, tol=warm_tol, warm=True)
    obs_t = observer_replay(cfg, case, s, kernels)
    prof = solve_profile(kernels, s["solver_iterations"], gn_t)
    return {
        "cpu": cpu_model(),
        "kernels": kernels.mode,
        "steps": run.n_steps,
        "outcome": run.outcome,
        "gn_median_us": float(np.median(gn_t) * 1e6),
        "gn_p95_us": float(np.percentile(gn_t, 95) * 1e6),
        "controller_step_median_us": float(np.median(step_t) * 1e6),
        "gn_iterations_mean": float(np.mean(s["solver_iterations"])),
        "gn_failures": int(np.sum(s["solver_status"] != 0)),
        "ipopt_samples": len(ip_t),
        "ipopt_median_us": float(np.median(ip_t) * 1e6),
        "ipopt_p95_us": float(np.percentile(ip_t, 95) * 1e6),
        "speedup_median": float(np.median(ip_t) / np.median(gn_t)),
        "ipopt_warm_tol": warm_tol,
        "ipopt_warm_median_us": float(np.median(ipw_t) * 1e6),
        "ipopt_warm_p95_us": float(np.percentile(ipw_t, 95) * 1e6),
        "ipopt_warm_max_first_move_diff_Nm": float(np.max(diff_w)) if cfg.world is None else None,
        "speedup_warm_median": float(np.median(ipw_t) / np.median(gn_t)),
        "profile": prof,
        # in a world the replay does not rebuild the carried state: its timing only
        "max_first_move_diff_Nm": float(np.max(diff)) if cfg.world is None else None,
        "loop_step_median_us": float(run.wall_time / run.n_steps * 1e6),
        "observer": cfg.nmpc.disturbance_observer is not None,
        "observer_update_median_us": float(np.median(obs_t) * 1e6),
        "observer_update_p95_us": float(np.percentile(obs_t, 95) * 1e6),
    }


def solve_profile(kernels, iterations: np.ndarray, solve_time: np.ndarray,
                  calls: int = 3000) -> dict:
    """Where a solve's time goes: the time per Gauss–Newton iteration and the fixed part
    (a least-squares line through the run's solve times against their iterations), and
    one evaluation of the residual and its Jacobian (the generated ``nmpc_rj``, timed
    alone, less the cost of a foreign call measured on the tiny ``nmpc_target``), which
    every iteration makes at least once."""
    it = np.asarray(iterations, float)
    t = np.asarray(solve_time, float) * 1e6
    ok = np.isfinite(t) & (it > 0)
    per_it, fixed = (np.polyfit(it[ok], t[ok], 1) if len(np.unique(it[ok])) > 1
                     else (float(np.median(t[ok] / it[ok])), 0.0))

    def per_call(fn) -> float:
        best = []
        for _ in range(calls // 100):
            t0 = time.perf_counter()
            for _ in range(100):
                fn()
            best.append((time.perf_counter() - t0) / 100)
        return float(np.median(best) * 1e6)

    rj_us = per_call(kernels.nmpc_rj) - per_call(kernels.nmpc_target)
    return {"iterations_mean": float(np.mean(it[ok])), "per_iteration_us": float(per_it),
            "fixed_us": float(fixed), "residual_jacobian_us": rj_us,
            "residual_jacobian_share": rj_us / float(per_it) if per_it > 0 else float("nan"),
            "residual_jacobian_ops": int(_rj_ops(kernels))}


def _rj_ops(kernels) -> int:
    return build_nmpc_residual(kernels.prediction_horizon, kernels.control_horizon).n_instructions()


def observer_replay(cfg: ExoConfig, case, series: dict, kernels) -> np.ndarray:
    """What the offset-free NMPC's estimate update (``nmpc.disturbance_observer``, its
    defaults when the config has none) adds to a step: the compiled update
    (``exo_observer_update``, the very call the offset-free solve makes first) timed at
    every state the run visited, through ctypes, s."""
    problem = NmpcProblem.from_config(cfg, case.robot, case.control_step)
    if problem.observer is None:
        problem = dataclasses.replace(problem, observer=DisturbanceObserver())
    solver = GaussNewtonSolver(problem, kernels)
    x = np.concatenate([series["theta_r"], series["dtheta_r"]], axis=1)
    tint, applied = series["T_int"], series["T_R"]
    out = np.empty(len(x) - 1)
    if not solver.compiled:
        est = solver.estimator
        for k in range(1, len(x)):
            t0 = time.perf_counter()
            est.update(True, x[k], tint[k], applied[k - 1])
            out[k - 1] = time.perf_counter() - t0
        return out
    fn = kernels.lib.exo_observer_update
    fn.argtypes = [ctypes.c_void_p] * 3
    fn.restype = ctypes.c_int
    est = solver.estimator
    stat, step, _, _ = solver.native_buffers()
    ptrs = (stat.ctypes.data, step.ctypes.data, est.buffer.ctypes.data)
    st = solver.inputs
    est.view["follows"][0] = 0.0  # the first call only records the state
    for k in range(1, len(x)):
        st["x0"][:], st["tint"][:] = x[k], tint[k]
        st["uprev"][:] = st["applied"][:] = applied[k - 1]
        t0 = time.perf_counter()
        fn(*ptrs)
        out[k - 1] = time.perf_counter() - t0
        est.view["follows"][0] = 1.0
    return out


def _bench_policy(cfg: ExoConfig, kernels, case) -> NumpyPolicy:
    """A random network of the config's shape whose input scaler spans an NMPC run's
    inputs and whose outputs span ±1 N·m (the hybrid then runs the whole case)."""
    run = simulate(case, NmpcController.from_config(cfg, kernels), kernels)
    s = run.series
    cols = {"theta": s["theta_r"], "dtheta": s["dtheta_r"], "tint": s["T_int"],
            "tintd": s["T_intd"], "tr_prev": s["T_R"],
            "body": np.tile(case.body, (run.n_steps, 1)),
            "step": np.full((run.n_steps, 1), case.control_step)}
    x = np.hstack([cols[f] for f, _ in OBS.fields])[:, observation_index(cfg.dnn.inputs)]
    lo, hi = x.min(axis=0), x.max(axis=0)
    hi = np.where(hi > lo, hi, lo + 1.0)
    net = build_mlp(x.shape[1], list(cfg.dnn.hidden), 3)
    state = {k: v.detach().numpy() for k, v in net.state_dict().items()}
    meta = {"input_scaler": {"lo": lo.tolist(), "hi": hi.tolist()},
            "output_scaler": {"lo": [-1.0] * 3, "hi": [1.0] * 3}, "input_set": cfg.dnn.inputs}
    return NumpyPolicy(state, meta)


def loop_bench(cfg: ExoConfig, repeats: int = 5) -> dict:
    """Every controller on the unseen case (``evaluation``), in the compiled loop and in
    the Python loop, interleaved (medians over ``repeats`` runs): the controller's step
    (the run's recorded step times, median) and the whole loop's time per step, with and
    without the controller (the loop's own cost: the wall time less the steps' total).
    The learned controllers use a random network of the config's shape (no trained model
    needed: their cost does not depend on the weights)."""
    import torch  # the network's shape comes from torch's MLP builder

    torch.manual_seed(0)
    kernels = kernels_for(cfg)
    e = cfg.evaluation
    case = make_case(cfg, mass=e.body.mass, height=e.body.height, cycle_time=e.cycle_time,
                     trajectory=e.trajectory, control_step=e.control_step,
                     disturbance=e.disturbance, n_cycles=e.n_cycles)
    policy = _bench_policy(cfg, kernels, case)
    bare = cfg.model_copy(update={"guard": Guard()})
    names = CONTROLLERS  # every registered one (exo.config.registry)
    ctls = {name: make_controller(name, bare, kernels, policy) for name in names}
    # the compiled loop for those with a C twin (exo.native.compiled_loop), the Python one for all
    engines = {name: ("compiled", "python") if kernels.mode == "compiled"
               and compiled_loop.has_native(ctls[name]) else ("python",) for name in names}
    step: dict = {(c, g): [] for c in names for g in engines[c]}
    loop: dict = {(c, g): [] for c in names for g in engines[c]}
    bare_loop: dict = {(c, g): [] for c in names for g in engines[c]}
    outcome = {}
    alone = []
    for _ in range(repeats):
        r = simulate(case, None, kernels)
        alone.append(r.wall_time / r.n_steps * 1e6)
        for name in names:
            for g in engines[name]:
                r = simulate(case, ctls[name], kernels, engine=g)
                st = r.series["step_time"]
                step[(name, g)].append(float(np.median(st) * 1e6))
                loop[(name, g)].append(r.wall_time / r.n_steps * 1e6)
                bare_loop[(name, g)].append((r.wall_time - float(np.sum(st))) / r.n_steps * 1e6)
                outcome[name] = r.outcome
    med = lambda v: float(np.median(v))  # noqa: E731
    out = {name: {g: {"step_us": med(step[(name, g)]), "loop_us": med(loop[(name, g)]),
                      "loop_without_controller_us": med(bare_loop[(name, g)])}
                  for g in engines[name]} for name in names}
    return {"cpu": cpu_model(), "kernels": kernels.mode, "repeats": repeats,
            "steps": case.n_steps, "plant_calls": case.plant_calls, "controllers": out,
            "outcomes": outcome, "human_alone_loop_us": med(alone)}


GEN_SLICE = ["dataset.trajectories=[0, 1]", "dataset.cycle_times=[1.5, 3.0]"]


def gen_data_bench(cfg: ExoConfig, workers: int | None = None) -> dict:
    """gen-data throughput on a fixed slice of the grid (trajectories 0–1, every body,
    1.5 s and 3 s cycles, every control step) with one worker and with ``workers`` (all
    cores), each in a throw-away artifacts root that shares the compiled kernels."""
    sliced = validate(apply_overrides(json.loads(json.dumps(cfg.model_dump(mode="json"))), GEN_SLICE))
    many = workers or os.cpu_count() or 1
    out: dict = {"slice": GEN_SLICE}
    for label, n in (("one_worker", 1), ("all_workers", many)):
        with tempfile.TemporaryDirectory() as tmp:
            root = Path(tmp)
            kernels = artifacts_root().resolve() / "kernels"
            if kernels.is_dir():
                (root / "kernels").symlink_to(kernels)
            _, m = generate(sliced, root=root, executor=n, force=True)
        out[label] = {"runs": m["runs"], "samples": m["samples"], "workers": m["workers"],
                      "generation_s": m["generation_wall_time_s"],
                      "samples_per_s": m["samples_per_s"], "total_s": m["wall_time_s"]}
    out["scaling"] = out["all_workers"]["samples_per_s"] / out["one_worker"]["samples_per_s"]
    return out


def train_bench(cfg: ExoConfig, rows: int = 1_000_000, epochs: int = 3, calls: int = 20000) -> dict:
    """Full-batch epoch seconds per million samples (random data, the config's network and
    chunking, all threads) and single-sample inference µs: torch eager, numpy, hand-written C,
    and the whole hybrid controller step."""
    import torch  # optional heavy dependency: only this part of the bench needs it

    d = cfg.dnn
    n_in = input_width(d.inputs)
    torch.set_num_threads(d.threads or os.cpu_count() or 1)
    torch.manual_seed(0)
    X, Y = torch.rand(rows, n_in) * 2 - 1, torch.rand(rows, 3) * 2 - 1
    model = build_mlp(n_in, list(d.hidden), 3)
    threads = torch.get_num_threads()
    fused = FusedMlp(model, threads)
    passes = {"torch": lambda: mse_full(model, TensorRows(X, Y), d.chunk_rows, backward=True),
              "fused": lambda: fused.mse(TensorRows(X, Y), d.chunk_rows, backward=True)}
    times: dict[str, list[float]] = {k: [] for k in passes}
    for _ in range(epochs):  # interleaved: a noisy moment costs both
        for kernel, run_pass in passes.items():
            t0 = time.perf_counter()
            model.zero_grad()
            run_pass()
            times[kernel].append(time.perf_counter() - t0)
    per_m = {k: float(np.median(v)) / (rows / 1e6) for k, v in times.items()}
    epoch_per_m = per_m[d.kernel]
    flops = flops_per_row([n_in, *d.hidden, 3]) * 1e6
    peak = fma_peak(threads)

    state = {k: v.numpy() for k, v in model.state_dict().items()}
    ones = {"lo": [-1.0] * n_in, "hi": [1.0] * n_in}
    envelope = {"mean": [0.0] * n_in, "whiten": np.eye(n_in).tolist(), "d2_max": 3.0 * n_in}
    meta = {"input_scaler": ones, "output_scaler": {"lo": [-1.0] * 3, "hi": [1.0] * 3},
            "input_set": d.inputs, "input_envelope": envelope}
    pol = NumpyPolicy(state, meta)
    fast = CPolicy(pol)
    x = np.random.default_rng(0).uniform(-1, 1, n_in)
    xt = torch.from_numpy(x.astype(np.float32))[None, :]

    def per_call(fn) -> float:
        for _ in range(200):
            fn()
        ts = np.empty(calls)
        for i in range(calls):
            t0 = time.perf_counter()
            fn()
            ts[i] = time.perf_counter() - t0
        return float(np.median(ts) * 1e6)

    def c_call():
        fast.x[:] = x
        fast()

    with torch.no_grad():
        torch_us = per_call(lambda: model(xt))
    # the hybrid the config defines (its move bound and anti-windup included)
    hyb = HybridController(pol, d.inputs, cfg.hybrid, tuple(cfg.straps.lever_arm))
    hyb.reset(None)
    obs = Observation.make(0.0, x[0:3], x[3:6], x[6:9] * 50, x[9:12] * 50, np.zeros(3),
                           cfg.straps.lever_arm, (75.0, 1.7), 0.002)
    obs.vector[hyb.index] = x  # inside the envelope: the guard checks, the network runs
    guarded = {kind: GuardedController(hyb, InputGuard(Guard(enabled=True, kind=kind), pol,
                                                           hyb.cpolicy), None)
               for kind in ("range", "mahalanobis")}
    hybrid_us = per_call(lambda: hyb.step(obs))
    guard_us = {kind: per_call(lambda g=g: g.step(obs)) for kind, g in guarded.items()}
    assert all(g.fired == 0 for g in guarded.values())
    return {"rows": rows, "epoch_s_per_million": epoch_per_m, "kernel": d.kernel,
            "epoch_s_per_million_torch": per_m["torch"],
            "epoch_s_per_million_fused": per_m["fused"],
            "gflops_torch": flops / per_m["torch"] / 1e9, "gflops_fused": flops / per_m["fused"] / 1e9,
            "peak_gflops": peak / 1e9, "threads": threads, "chunk_rows": d.chunk_rows,
            "torch_eager_us": torch_us,
            "numpy_us": per_call(lambda: pol(x)), "compiled_c_us": per_call(c_call),
            "hybrid_step_us": hybrid_us,
            "hybrid_guard_range_us": guard_us["range"],
            "hybrid_guard_mahalanobis_us": guard_us["mahalanobis"]}


REALISTIC = Path(__file__).resolve().parents[1] / "configs" / "realistic.yaml"


def world_bench(cfg: ExoConfig, repeats: int = 5) -> dict:
    """What the world costs per control step, measured side by side (interleaved, medians
    over ``repeats`` runs of the ``simulate`` case): the NMPC's step that predicts with
    the actuator's lag and the delay (``lag+delay``) against the plain one's (``none``),
    both in the same world; and the whole closed loop's time per step in the ideal world,
    in the world with its sensors and actuator alone, and in the whole world (PI alone, the
    cheapest controller, so the world's own cost is the largest share, and the NMPC).  The
    world is the config's, or configs/realistic.yaml's when the config has none."""
    world = cfg.world or load_config(REALISTIC).world
    kernels = kernels_for(cfg)
    c = cfg.simulate
    # the sensors and the actuator alone: no model error, whose stiffer true plant (a
    # smoothed Coulomb friction) takes more integration steps, a cost of the plant itself
    io_only = World(seed=world.seed, sensing=world.sensing, actuation=world.actuation)
    variants = {}
    for label, known, w in (("plain", "none", world), ("actuator-aware", "lag+delay", world),
                            ("ideal", "none", None), ("io", "none", io_only)):
        d = cfg.model_dump(mode="json")
        d["world"] = None if w is None else w.model_dump(mode="json")
        d["nmpc"]["actuator_model"] = known
        variants[label] = validate(d)

    def case_of(vc):
        return make_case(vc, mass=c.body.mass, height=c.body.height, cycle_time=c.cycle_time,
                         trajectory=c.trajectory, control_step=c.control_step,
                         disturbance=c.disturbance, n_cycles=max(c.n_cycles, 2))

    cases = {k: case_of(v) for k, v in variants.items()}
    ctl = {(k, name): make_controller(name, v, kernels)
           for k, v in variants.items() for name in ("nmpc", "pi")}
    step_us: dict = {k: [] for k in ("plain", "actuator-aware")}
    loop_us: dict = {(w, name): [] for w in ("ideal", "plain", "io") for name in ("nmpc", "pi")}
    for _ in range(repeats):
        for k in ("plain", "actuator-aware"):
            r = simulate(cases[k], ctl[(k, "nmpc")], kernels)
            step_us[k].append(float(np.median(r.series["step_time"]) * 1e6))
        for (w, name) in loop_us:
            r = simulate(cases[w], ctl[(w, name)], kernels)
            loop_us[(w, name)].append(r.wall_time / r.n_steps * 1e6)
    med = {k: float(np.median(v)) for k, v in step_us.items()}
    loop = {f"{w}_{name}": float(np.median(v)) for (w, name), v in loop_us.items()}
    return {"cpu": cpu_model(), "repeats": repeats, "steps": cases["plain"].n_steps,
            "effects": active_effects(world),
            "nmpc_step_plain_us": med["plain"], "nmpc_step_aware_us": med["actuator-aware"],
            "aware_over_plain": med["actuator-aware"] / med["plain"],
            "loop_us": loop,
            "plant_calls": {k: cases[k].plant_calls for k in ("ideal", "plain", "io")},
            "world_over_ideal_pi": loop["plain_pi"] / loop["ideal_pi"],
            "world_over_ideal_nmpc": loop["plain_nmpc"] / loop["ideal_nmpc"],
            "io_over_ideal_pi": loop["io_pi"] / loop["ideal_pi"],
            "io_over_ideal_nmpc": loop["io_nmpc"] / loop["ideal_nmpc"]}


MOTION_FILE = Path(__file__).resolve().parents[1] / "tests" / "data" / "opencap_squats1.mot"
"""A recorded 8 s, 100 Hz, 36-coordinate squat file (OpenCap, LaiUhlrich model)."""


def motion_bench(cfg: ExoConfig, repeats: int = 5, file: Path | None = None) -> dict:
    """Seconds to import ``file`` (default :data:`MOTION_FILE`; without it a synthetic file
    of the same size) for a 1.75 m body at the simulation's control step: read, check,
    convert, filter, spline and segment, in this process after a first untimed import."""
    with tempfile.TemporaryDirectory() as tmp:
        path = file or MOTION_FILE
        if not path.is_file():
            path = Path(tmp) / "synthetic.mot"
            t = np.arange(801) * 0.01
            knee = 50 * (1 - np.cos(2 * np.pi * t / 2.0))
            cols = {"pelvis_tilt": -0.2 * knee, "hip_flexion_r": 0.8 * knee,
                    "knee_angle_r": knee, "ankle_angle_r": 0.3 * knee,
                    "lumbar_extension": -0.1 * knee}
            cols.update({f"extra_{k}": np.sin(t + k) for k in range(36 - len(cols))})
            head = "synthetic\nversion=1\ninDegrees=yes\nendheader\n" + "\t".join(["time", *cols])
            np.savetxt(path, np.column_stack([t, *cols.values()]), delimiter="\t", header=head,
                       comments="", fmt="%.8f")
        sim = cfg.simulation

        def once():
            t0 = time.perf_counter()
            rec = load_recording(path, cfg.motion, height=1.75, step=cfg.simulate.control_step,
                                 lower_deg=sim.joint_lower_deg, upper_deg=sim.joint_upper_deg)
            return time.perf_counter() - t0, rec

        _, rec = once()
        times = [once()[0] for _ in range(repeats)]
        table = read_table(path)
    return {"file": path.name if path == MOTION_FILE else "synthetic", "rows": len(table.time),
            "columns": len(table.columns) + 1, "cycles": len(rec.cycles), "repeats": repeats,
            "median_s": float(np.median(times)), "max_s": float(np.max(times))}


SPEED_GOALS = {"nmpc_step_us": 30.0, "pi_over_nmpc_us": 2.0, "pi_alone_us": 2.0,
               "dnn_over_hybrid": 0.05, "gen_data_samples_per_s_per_worker": 20_000.0,
               "coupled_step_us": 100.0}
"""The speed goals the figures are held to (docs/loop.md): the NMPC's closed-loop step,
what NMPC + PI may cost beyond the NMPC, the PI alone, gen-data per worker (40,000
samples/s on two cores); NMPC-DNN no dearer than the hybrid (within 5 %); the coupled
NMPC's step."""


def speed_goals(figures: dict) -> list[tuple[str, str, bool]]:
    """``(goal, measured, met)`` for each goal the figures of this run can judge (the
    compiled loop's medians of :func:`loop_bench`, :func:`gen_data_bench`'s rate with every
    worker, per worker); empty when neither ran."""
    rows: list[tuple[str, str, bool]] = []
    loop = figures.get("loop")
    if loop and loop["kernels"] == "compiled":
        step = {c: v["compiled"]["step_us"] for c, v in loop["controllers"].items()
                if "compiled" in v}
        g = SPEED_GOALS
        rows += [
            (f"NMPC step ≤ {g['nmpc_step_us']:.0f} µs", f"{step['nmpc']:.1f} µs",
             step["nmpc"] <= g["nmpc_step_us"]),
            (f"NMPC + PI ≤ NMPC + {g['pi_over_nmpc_us']:.0f} µs",
             f"{step['nmpc+pi']:.1f} µs (NMPC {step['nmpc']:.1f})",
             step["nmpc+pi"] <= step["nmpc"] + g["pi_over_nmpc_us"]),
            (f"PI alone ≤ {g['pi_alone_us']:.0f} µs", f"{step['pi']:.2f} µs",
             step["pi"] <= g["pi_alone_us"]),
            # the same network, the hybrid's PI on top: equal but for the medians' noise
            ("NMPC-DNN ≤ hybrid (5 %: the medians' noise)",
             f"{step['nmpc-dnn']:.2f} µs (hybrid {step['hybrid']:.2f})",
             step["nmpc-dnn"] <= step["hybrid"] * (1 + g["dnn_over_hybrid"])),
        ]
        if "coupled" in step:
            rows.append((f"Coupled NMPC step ≤ {g['coupled_step_us']:.0f} µs",
                         f"{step['coupled']:.1f} µs", step["coupled"] <= g["coupled_step_us"]))
    gen = figures.get("gen_data")
    if gen:
        r = gen["all_workers"]
        goal = SPEED_GOALS["gen_data_samples_per_s_per_worker"]
        per = r["samples_per_s"] / r["workers"]
        rows.append((f"gen-data ≥ {goal:,.0f} samples/s per worker ({2 * goal:,.0f} on 2 cores)",
                     f"{r['samples_per_s']:,.0f} samples/s on {r['workers']} workers "
                     f"({per:,.0f} each), {gen['scaling']:.2f}× one worker", per >= goal))
    return rows


def serve_bench(cfg: ExoConfig, seconds: float = 60.0) -> dict:
    """The served controller (:func:`exo.export.hil.serve_figures`) with the bench's network of
    the config's shape (:func:`_bench_policy`): latency and deadline misses at 500 Hz and
    1 kHz, quiet and beside a busy core, and the HIL run against ``exo simulate`` with
    one step of delay."""
    c = cfg.simulate
    kernels = kernels_for(cfg)
    case = make_case(cfg, mass=c.body.mass, height=c.body.height, cycle_time=c.cycle_time,
                     trajectory=c.trajectory, control_step=c.control_step,
                     disturbance=c.disturbance, n_cycles=c.n_cycles)
    policy = _bench_policy(cfg, kernels, case)
    sx = policy.input_scaler
    meta = {"input_set": cfg.dnn.inputs, "inputs": column_names(INPUT_SETS[cfg.dnn.inputs]),
            "input_scaler": {"lo": sx.lo.tolist(), "hi": sx.hi.tolist()}}
    return serve_figures(cfg, policy, meta, seconds, kernels=kernels)

