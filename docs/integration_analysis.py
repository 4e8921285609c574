"""Why the old plant integration diverged for small adults, and what limits the step.

Run: ``.venv/bin/python docs/integration_analysis.py`` (a few seconds).  For every body of
the population grid (SPEC §9) it prints

* ``|λ|max``: the fastest eigenvalue of the linearised coupled plant (human + robot +
  straps + brain + sensing lag, the ODE of ``exo.model.dynamics.coupled_rhs_expr``) at standing,
  and ``|λ|·0.5 ms`` against RK4's real-axis limit 2.785;
* ``ρ old``: the spectral radius of one substep of the *old* scheme (fixed 0.5 ms RK4
  substeps, the brain's torque held over a substep and computed from the interaction
  torque felt one substep earlier), linearised at standing; ρ > 1 is divergence;
* ``ρ old, no delay``: the same scheme with the felt torque of the substep's own start,
  which isolates the effect of the one-substep sensing delay;
* the new per-case substep (``simulation.stability_margin`` × the stable RK4 step).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from exo.model.chain import slender_robot, winter_human
from exo.model.dynamics import _forward, brain_torque, interaction_torque
from exo.pipeline.load import load_config
from exo.sim.case import make_case


def old_substep(delayed: bool) -> ca.Function:
    z, ph, pr = ca.SX.sym("z", 15), ca.SX.sym("ph", 12), ca.SX.sym("pr", 12)
    strap, brain, dt = ca.SX.sym("strap", 6), ca.SX.sym("brain", 6), ca.SX.sym("dt")
    x, felt = z[0:12], z[12:15]
    ref = ca.DM([np.pi / 2, 0, 0, 0, 0, 0, 0, 0, 0])  # standing still
    now = interaction_torque(x[0:6], x[6:12], strap)
    T_H = brain_torque(x[0:6], ref, felt if delayed else now, ph, brain)

    def f(xx):
        tint = interaction_torque(xx[0:6], xx[6:12], strap)
        return ca.vertcat(_forward(xx[0:6], T_H - tint, ph), _forward(xx[6:12], tint, pr))

    k1 = f(x)
    k2 = f(x + dt / 2 * k1)
    k3 = f(x + dt / 2 * k2)
    k4 = f(x + dt * k3)
    x1 = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    z1 = ca.vertcat(x1, now)
    return ca.Function("old", [z, ph, pr, strap, brain, dt], [ca.jacobian(z1, z)])


def main() -> None:
    cfg = load_config("configs/paper.yaml")
    s = cfg.straps
    strap = np.array([*s.stiffness, *s.damping])
    brain = np.array([*cfg.human.brain.kp, *cfg.human.brain.kd])
    jac_d, jac_n = old_substep(True), old_substep(False)
    print("height  BMI   mass   |λ|max   |λ|·0.5ms   ρ old   ρ old, no delay   new substep")
    for h in (1.45, 1.56, 1.67, 1.78, 1.89, 2.00):
        for bmi in (18.0, 23.7, 29.3, 35.0):
            m = bmi * h * h
            human = winter_human(m, h)
            robot = slender_robot(tuple(cfg.robot.masses), human.length,
                                  tuple(cfg.robot.com_fraction))
            z = np.zeros(15)
            z[0] = z[6] = np.pi / 2
            args = (human.vector(), robot.vector(), strap, brain, 0.0005)
            rho_d = max(abs(np.linalg.eigvals(np.array(jac_d(z, *args)))))
            rho_n = max(abs(np.linalg.eigvals(np.array(jac_n(z, *args)))))
            case = make_case(cfg, mass=m, height=h, cycle_time=1.75, trajectory=25,
                             control_step=cfg.simulate.control_step)
            lam = case.fastest_mode
            print(f"{h:5.2f} {bmi:5.1f} {m:6.1f} {lam:8.0f} {lam * 5e-4:9.2f}   {rho_d:7.3f} "
                  f"{rho_n:12.3f}       {case.substep * 1e3:.3f} ms × {case.plant_calls * 4}")


if __name__ == "__main__":
    main()
