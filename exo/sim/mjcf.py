"""exo's coupled plant written once more as an MJCF model, from a case's numbers alone
(:func:`mjcf`), and the model's numbers read back from MuJoCo's compiled model
(:func:`read_back`), for the MuJoCo cross-check (:mod:`exo.sim.crosscheck`, whose docstring
maps exo's plant onto MuJoCo's bodies, hinges and tendons).  The MJCF is text: building
it needs no MuJoCo."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from exo.core.errors import ExoError
from exo.model.chain import GRAVITY, JOINTS, ChainParams
from exo.sim.case import SimCase

INSTALL_HINT = "pip install 'exo[mujoco]'"
"""What makes the MuJoCo engine available."""


CHAINS = ("human", "robot")


def require_mujoco():
    """The ``mujoco`` module, or an :class:`~exo.core.errors.ExoError` naming the fix."""
    try:
        import mujoco  # the optional extra (pyproject's mujoco)
    except ImportError:
        raise ExoError(f"the MuJoCo cross-check needs the mujoco package: {INSTALL_HINT}") from None
    return mujoco


def check_case(case: SimCase) -> None:
    """One line when ``case`` is not a plant this check mirrors (the ideal world only)."""
    if case.world is not None:
        raise ExoError("crosscheck: the config has a world: section (sensors, actuator lag, "
                       "friction); the MuJoCo cross-check mirrors the ideal plant of SPEC §1–4 "
                       "only: remove world: or use another config")


def _num(x: float) -> str:
    """A float as MJCF text that reads back to the same double."""
    return repr(float(x))


def _chain_xml(prefix: str, p: ChainParams, rgba: str, radius: float, indent: str) -> list[str]:
    names = ("shank", "thigh", "hat")
    lines: list[str] = []
    pad = indent
    for i, (link, joint) in enumerate(zip(names, JOINTS, strict=True)):
        pos = "0 0 0" if i == 0 else f"{_num(p.length[i - 1])} 0 0"
        inertia = _num(p.inertia[i])
        lines += [
            f'{pad}<body name="{prefix}_{link}" pos="{pos}">',
            f'{pad}  <joint name="{prefix}_{joint}"/>',
            f'{pad}  <inertial pos="{_num(p.com[i])} 0 0" mass="{_num(p.mass[i])}" '
            f'diaginertia="{inertia} {inertia} {inertia}"/>',
            f'{pad}  <geom fromto="0 0 0 {_num(p.length[i])} 0 0" size="{radius}" rgba="{rgba}"/>',
        ]
        pad += "  "
    for _ in range(3):
        pad = pad[:-2]
        lines.append(f"{pad}</body>")
    return lines


def mjcf(case: SimCase, with_robot: bool = True) -> str:
    """The coupled plant of ``case`` as MJCF text (the module docstring has the mapping);
    ``with_robot=False``: the human alone (no robot, no straps, no felt torque)."""
    h, r = case.human, case.robot
    substep = case.substep
    out = [
        '<mujoco model="exo coupled plant: human + straps + exoskeleton">' if with_robot else
        '<mujoco model="exo: the human alone">',
        "  <!-- written by exo.sim.mjcf.mjcf from the case's numbers (docs/crosscheck.md).",
        "       x forward, z up (exo's y), hinges about -y: theta1 is the shank's angle from",
        "       the horizontal, theta2 and theta3 relative to the link below (SPEC 1).",
        f"       body: {case.body[0]:g} kg, {case.body[1]:g} m; control step "
        f"{case.control_step:g} s = {case.plant_calls} x {case.substeps} RK4 substeps of "
        f"{substep:.6g} s -->",
        '  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>',
        f'  <option timestep="{_num(substep)}" integrator="RK4" gravity="0 0 {_num(-GRAVITY)}">',
        '    <flag contact="disable"/>',
        "  </option>",
        "  <default>",
        '    <joint type="hinge" axis="0 -1 0" damping="0" armature="0" stiffness="0" '
        'frictionloss="0"/>',
        '    <geom type="capsule" contype="0" conaffinity="0"/>',
        "  </default>",
        "  <worldbody>",
        "    <!-- the human: Winter's segments (SPEC 2); both shanks are hinged at the ankle -->",
        *_chain_xml("human", h, "0.8 0.6 0.4 1", 0.04, "    "),
    ]
    if with_robot:
        out += ["    <!-- the exoskeleton (SPEC 3) -->",
                *_chain_xml("robot", r, "0.3 0.3 0.8 0.6", 0.02, "    ")]
    out.append("  </worldbody>")
    K, B = case.strap[0:3], case.strap[3:6]
    if with_robot:
        out += ["  <tendon>",
                "    <!-- the straps (SPEC 4): length theta_h - theta_R; force -K len - B vel:",
                "         -T_int on the human joint, +T_int on the robot joint -->"]
        for i, joint in enumerate(JOINTS):
            out += [f'    <fixed name="strap_{joint}" stiffness="{_num(K[i])}" '
                    f'damping="{_num(B[i])}" springlength="0">',
                    f'      <joint joint="human_{joint}" coef="1"/>',
                    f'      <joint joint="robot_{joint}" coef="-1"/>',
                    "    </fixed>"]
        out.append("  </tendon>")
    out += ["  <actuator>"]
    if with_robot:
        out.append("    <!-- T_R: the controller's torque, held over the control step -->")
        out += [f'    <motor name="robot_{j}" joint="robot_{j}" gear="1"/>' for j in JOINTS]
    out.append("    <!-- the brain's M_h v + C_h dtheta_h + G_h, set at every RK4 stage -->")
    out += [f'    <motor name="brain_{j}" joint="human_{j}" gear="1"/>' for j in JOINTS]
    if with_robot:
        out.append("    <!-- the felt interaction torque: d act/dt = (T_int - act) / tau_s, "
                   "applied as it is -->")
        out += [f'    <general name="felt_{j}" joint="human_{j}" dyntype="filter" '
                f'dynprm="{_num(case.sensing_delay)}" gaintype="fixed" gainprm="1" '
                f'biastype="none"/>' for j in JOINTS]
    out.append("  </actuator>")
    kp, kd = case.brain[0:3], case.brain[3:6]
    out.append(f"  <!-- set outside the model at every RK4 stage (exo.sim.crosscheck.MujocoPlant): the "
               f"brain's v = thetadd_ref + Kd e' + Kp e, Kp = {' '.join(f'{x:g}' for x in kp)} 1/s2, "
               f"Kd = {' '.join(f'{x:g}' for x in kd)} 1/s")
    if with_robot:
        terms = [f"{a:g} sin({w:g} t + {p:g})" for a, w, p in case.dist.reshape(-1, 3) if a != 0]
        out.append(f"       and -d(t) on every robot joint (qfrc_applied), d(t) = "
                   f"{' + '.join(terms) or '0'} N m")
    out[-1] += " -->"
    out += ["</mujoco>", ""]
    return "\n".join(out)


@dataclass(frozen=True)
class ReadBack:
    """What the compiled MuJoCo model holds, per chain and joint (SI units): what the tests
    hold to the config's numbers."""

    mass: dict[str, np.ndarray]
    com: dict[str, np.ndarray]  # along the link, from its lower joint
    inertia: dict[str, np.ndarray]  # about the COM, about the hinge axis
    length: dict[str, np.ndarray]
    stiffness: np.ndarray
    damping: np.ndarray
    springlength: np.ndarray
    sensing_delay: np.ndarray
    timestep: float
    gravity: np.ndarray


def read_back(model) -> ReadBack:
    """The model's parameters through MuJoCo's API (``model``: a compiled ``MjModel``)."""
    mujoco = require_mujoco()

    def body(name):
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)

    mass, com, inertia, length = {}, {}, {}, {}
    for c in CHAINS:
        ids = [body(f"{c}_{link}") for link in ("shank", "thigh", "hat")]
        if min(ids) < 0:
            continue
        mass[c] = np.array([model.body_mass[i] for i in ids])
        com[c] = np.array([model.body_ipos[i][0] for i in ids])
        inertia[c] = np.array([model.body_inertia[i][1] for i in ids])
        length[c] = np.array([model.body_pos[i][0] for i in ids[1:]]
                             + [model.geom_size[model.body_geomadr[ids[2]]][1] * 2])
    n = model.ntendon
    felt = [i for i in range(model.nu) if model.actuator_dyntype[i] != 0]
    return ReadBack(mass, com, inertia, length,
                    np.array(model.tendon_stiffness[:n]).ravel(),
                    np.array(model.tendon_damping[:n]).ravel(),
                    np.array(model.tendon_lengthspring[:n]).reshape(n, -1)[:, 0],
                    np.array([model.actuator_dynprm[i][0] for i in felt]),
                    float(model.opt.timestep), np.array(model.opt.gravity))
