"""Which NMPC expert for the world as it is: the comparison behind configs/realistic.yaml.

Run: ``.venv/bin/python docs/world_expert.py`` (about 3 minutes on 2 cores).  On a sample
of the population (bodies 1.45 m / BMI 18, 1.67 / 23.7, 1.78 / 29.3, 2.00 / 35, every
held-out trajectory, a 1.75 s squat with the disturbance, 2 ms step) it runs the NMPC and
NMPC + PI in the ideal world and in the world of configs/realistic.yaml (each run its own
draw), for expert variants:

* the paper config's expert (``r2`` 1e-5, K_I 0.13) knowing nothing of the actuation, and
  predicting with the lag and the delay;
* the realistic config's expert (``r2`` 4e-5, the delay carried, K_I 0.06), and the same
  predicting the lag as well, or neither;

and prints, per variant and controller, the runs within the population bounds (20 / 10 /
10 % of RMS T_intd at ankle / knee / hip), the median and the worst relative error per
joint, and the runs whose T_R reverses more than 1 % of its moves by over 1 N·m.

Then what no controller can fix: the person k % heavier or lighter than Winter's table says
(every segment, the total too), the realistic expert tracking its own T_intd: the
assistance error, RMS(T_int − the true person's T_intd) / RMS of the latter, against
k / (1 + k), which T_intd = −G_e(θ) predicts (gravity is linear in the masses).
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from exo.config.registry import make_controller
from exo.pipeline.load import load_config, validate
from exo.sim.case import make_case
from exo.sim.metrics import reversal_share, rms
from exo.sim.simulator import simulate

REPO = Path(__file__).resolve().parents[1]
BODIES = ((1.45, 18.0), (1.67, 23.7), (1.78, 29.3), (2.00, 35.0))
VARIANTS = {
    "paper expert, knows nothing of the actuation": [
        "nmpc.r2=1e-5", "hybrid.ki=0.13", "nmpc.actuator_model=none"],
    "paper expert, predicts lag + delay": [
        "nmpc.r2=1e-5", "hybrid.ki=0.13", "nmpc.actuator_model=lag+delay"],
    "realistic expert (r2 4e-5, delay carried, K_I 0.06)": [],
    "realistic expert, predicts lag + delay": ["nmpc.actuator_model=lag+delay"],
    "realistic expert, knows nothing of the actuation": ["nmpc.actuator_model=none"],
}


def config(overrides: list[str], ideal: bool):
    cfg = load_config(REPO / "configs" / "realistic.yaml", overrides)
    if ideal:
        d = cfg.model_dump(mode="json")
        d["world"] = None
        cfg = validate(d)
    return cfg


def one(job) -> tuple:
    label, ideal, name = job
    cfg = config(VARIANTS[label], ideal)
    ctl = make_controller(name, cfg, None)
    tr = cfg.trajectories
    errs, chatter = [], 0
    for h, b in BODIES:
        for tid in range(tr.n_train, tr.n_train + tr.n_eval):
            case = make_case(cfg, mass=b * h * h, height=h, cycle_time=1.75, trajectory=tid,
                             control_step=0.002, disturbance=True)
            run = simulate(case, ctl)
            s = run.series
            if run.outcome != "ok":
                errs.append(np.full(3, np.inf))
                continue
            errs.append(rms(s["T_int"] - s["T_intd"]) / rms(s["T_intd"]))
            chatter += int(np.any(reversal_share(s["T_R"]) > 1.0))
    return job, np.array(errs), chatter


def main() -> None:
    jobs = [(label, ideal, name) for label in VARIANTS for ideal in (True, False)
            for name in ("nmpc", "nmpc+pi")]
    with ProcessPoolExecutor() as pool:
        results = list(pool.map(one, jobs))
    bounds = np.array([0.2, 0.1, 0.1])
    print("variant | world | controller | within bounds | median % a/k/h | worst % a/k/h | "
          "runs reversing > 1 %")
    for (label, ideal, name), e, chatter in results:
        ok = int(np.sum(np.all(e <= bounds, axis=1)))
        fin = e[np.all(np.isfinite(e), axis=1)]
        med = " / ".join(f"{100 * v:.1f}" for v in np.median(fin, axis=0))
        worst = " / ".join(f"{100 * v:.0f}" for v in fin.max(axis=0))
        print(f"{label} | {'ideal' if ideal else 'realistic'} | {name} | {ok}/{len(e)} | {med} | "
              f"{worst} | {chatter}")


def human_error(k: float) -> np.ndarray:
    """Median relative assistance error of the realistic expert when the person is (1 + k)
    × Winter's masses, over the sample (no other effect)."""
    cfg = load_config(REPO / "configs" / "realistic.yaml")
    d = cfg.model_dump(mode="json")
    d["world"] = {"human": {"mass_factor": 1.0 + k, "keep_total_mass": False}}
    cfg = validate(d)
    ctl = make_controller("nmpc", cfg, None)
    out = []
    for h, b in BODIES:
        case = make_case(cfg, mass=b * h * h, height=h, cycle_time=1.75, trajectory=25,
                         control_step=0.002, disturbance=True)
        s = simulate(case, ctl).series
        out.append(rms(s["T_int"] - s["T_intd_true"]) / rms(s["T_intd_true"]))
    return np.median(out, axis=0)


if __name__ == "__main__":
    main()
    print()
    print("person's mass / Winter's | assistance error % a/k/h (median) | k / (1 + k) %")
    for k in (-0.15, -0.05, 0.05, 0.15):
        e = human_error(k)
        print(f"{1 + k:.2f} | {' / '.join(f'{100 * v:.1f}' for v in e)} | {100 * abs(k) / (1 + k):.1f}")
