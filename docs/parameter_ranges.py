"""Where the defaults hold: the NMPC loop over the parameters a user changes.

Run: ``.venv/bin/python docs/parameter_ranges.py`` (about a minute).  One setting at a time
is changed from ``configs/paper.yaml`` — the exoskeleton's link masses × 0.5–2, strap
stiffness 300–3,000 N·m/rad, strap damping 50–300 N·m·s/rad (every joint) — and the NMPC
runs a 1.75 s squat with the disturbance on the held-out trajectory 25 for three bodies of
the population (the lightest-shortest, a middle one, the heaviest-tallest).  Printed per
setting: the plant's fastest mode and substep, the pre-run loop check, and per body the
outcome and RMS(T_int − T_intd) / RMS(T_intd) in % (ankle / knee / hip); ``ok`` means stable
and within 20 / 10 / 10 %.
"""

from __future__ import annotations

import numpy as np

from exo.evaluate.stability import closed_loop_check
from exo.hybrid.expert import NmpcController
from exo.pipeline.load import load_config
from exo.sim.case import make_case
from exo.sim.metrics import rms
from exo.sim.simulator import simulate

BODIES = [(1.45, 18.0), (1.78, 23.7), (2.00, 35.0)]
BOUNDS = np.array([0.2, 0.1, 0.1])
SETTINGS = [
    ("defaults", []),
    ("robot masses × 0.5", ["robot.masses=[1.25,1.75,2.5]"]),
    ("robot masses × 2", ["robot.masses=[5.0,7.0,10.0]"]),
    ("stiffness 300", ["straps.stiffness=[300,300,300]"]),
    ("stiffness 3000", ["straps.stiffness=[3000,3000,3000]"]),
    ("damping 50", ["straps.damping=[50,50,50]"]),
    ("damping 100", ["straps.damping=[100,100,100]"]),
    ("damping 300", ["straps.damping=[300,300,300]"]),
]


def main() -> None:
    print("| setting | fastest mode 1/s | substep ms | loop check growth 1/s | "
          + " | ".join(f"{h:.2f} m / BMI {b:g}" for h, b in BODIES) + " |")
    print("|---" * (4 + len(BODIES)) + "|")
    for label, sets in SETTINGS:
        cfg = load_config("configs/paper.yaml", sets)
        ctl = NmpcController.from_config(cfg)
        cells, fastest, substep, growth = [], [], [], []
        for h, b in BODIES:
            case = make_case(cfg, mass=b * h * h, height=h, cycle_time=1.75, trajectory=25,
                             disturbance=True, control_step=cfg.simulate.control_step)
            chk = closed_loop_check(case, ctl, ctl.kernels)
            fastest.append(case.fastest_mode)
            substep.append(case.substep * 1e3)
            growth.append(chk.growth_rate)
            run = simulate(case, ctl, ctl.kernels)
            if run.outcome != "ok":
                cells.append(f"**diverged** ({run.reason})")
                continue
            s = run.series
            rel = rms(s["T_int"] - s["T_intd"]) / rms(s["T_intd"])
            tag = "ok" if np.all(rel <= BOUNDS) else "**out**"
            cells.append(f"{tag} {' / '.join(f'{100 * x:.0f}' for x in rel)}")
        print(f"| {label} | {min(fastest):.0f}–{max(fastest):.0f} | "
              f"{min(substep):.3f}–{max(substep):.3f} | "
              f"{' / '.join(f'{g:+.1f}' for g in growth)} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
