"""The offset-free NMPC's disturbance estimate (``nmpc.disturbance_observer``).

The NMPC predicts the robot with ``T_int`` held at its measured value and no
disturbance (SPEC §5), so a constant torque it does not know of — an actuator offset, an
unmodelled friction, a mismatched mass — leaves a steady error in ``T_int − T_intd``.
The standard remedy (Pannocchia & Rawlings 2003; Maeder, Borrelli & Morari 2009) adds an
input disturbance ``d`` (one per joint, constant in the model) to the prediction and
estimates it from the one-step prediction error of the robot model:

    x̂(k) = f(x(k−1), T_R(k−1) + T_int(k−1) + d̂(k−1))          (the NMPC's RK4 step)
    d̂(k) = d̂(k−1) + ℓ · argmin_δ ‖W (x(k) − x̂(k) − G δ)‖,   G = ∂x̂/∂d̂,

with ``W`` the observed outputs and ``ℓ = 1 − exp(−2π f h)`` (``f`` the bandwidth): for a
constant ``d`` the linearised estimation error shrinks by ``1 − ℓ`` per step, the same time
constant at every control step.  The robot state is measured, so the augmented model
``(x, d)`` is detectable exactly when the observed outputs see every estimated
disturbance: ``W G S`` (``S`` the estimated joints) has full column rank
(:func:`detectability_problem`, checked before any run).  The update is one generated C
function (``nmpc_observer`` in the kernels), as the solver.
"""

from __future__ import annotations

import numpy as np

from exo.config.schema import DisturbanceObserver
from exo.core.errors import ExoError
from exo.model.chain import JOINTS, ChainParams
from exo.native.layout import NMPC_OBSERVER
from exo.nmpc.kernels import Kernels

SIGNALS = tuple(f"{j}_angle" for j in JOINTS) + tuple(f"{j}_velocity" for j in JOINTS)
"""The state's six signals in the order of ``x = (θ_R, θ̇_R)``."""


def masks(obs: DisturbanceObserver) -> tuple[np.ndarray, np.ndarray]:
    """``(wout, jmask)``: 0/1 per state signal observed and per joint estimated."""
    wout = np.array([float(s in obs.outputs) for s in SIGNALS])
    jmask = np.array([float(j in obs.joints) for j in JOINTS])
    return wout, jmask


def step_gain(obs: DisturbanceObserver, control_step: float) -> float:
    """``ℓ = 1 − exp(−2π f h)``: the share of the explained error taken per step."""
    return float(1.0 - np.exp(-2.0 * np.pi * obs.bandwidth_hz * control_step))


def detectability_problem(obs: DisturbanceObserver, G: np.ndarray) -> str | None:
    """Why the disturbance on the estimated joints cannot be told from the observed
    outputs' prediction errors (``G = ∂x̂/∂d``, 6 × 3), or None: the rank test of
    ``W G S``, relative to its largest singular value."""
    wout, jmask = masks(obs)
    cols = [i for i, m in enumerate(jmask) if m]
    sub = (wout[:, None] * G)[:, cols]
    sv = np.linalg.svd(sub, compute_uv=False) if sub.size else np.zeros(0)
    rank = int(np.sum(sv > 1e-9 * max(float(sv.max()) if sv.size else 0.0, 1e-300)))
    if rank == len(cols):
        return None
    seen = np.abs(sub).max(axis=0) if sub.size else np.zeros(0)
    blind = [JOINTS[c] for c, s in zip(cols, seen, strict=True) if s == 0.0]
    which = f" (nothing observed moves with the {' or '.join(blind)} disturbance)" if blind else ""
    return (f"nmpc.disturbance_observer: the outputs {list(obs.outputs)} do not determine a "
            f"disturbance on {list(obs.joints)}: rank {rank} < {len(cols)}{which}, so the "
            "offset-free model is not detectable; observe those joints or estimate fewer")


def check_detectable(obs: DisturbanceObserver, kernels: Kernels, robot: ChainParams,
                     posture: np.ndarray, control_step: float) -> None:
    """Refuse (:class:`ExoError`, one line) an observer whose disturbance is not
    detectable, judged for ``robot`` at rest in ``posture`` (the rank of ``W G S`` does not
    depend on the posture: ``G`` is the robot's input map, of full rank at every one)."""
    x0 = np.concatenate([posture, np.zeros(3)])
    est = DisturbanceEstimator(obs, kernels, robot, control_step)
    _, G = est.predict(x0, np.zeros(3), np.zeros(3), np.zeros(3))
    if (why := detectability_problem(obs, G)) is not None:
        raise ExoError(why)


class DisturbanceEstimator:
    """The estimator in Python, the reference of the compiled ``exo_observer_update``
    (``csrc/gnsqp.c``, the same steps on the same :data:`~exo.native.layout.NMPC_OBSERVER`
    buffer): the interpreted solver's, the replays' (benchmark, IPOPT comparison) and the
    checks'.  :meth:`update` once per control step, before the solve."""

    def __init__(self, obs: DisturbanceObserver, kernels: Kernels, robot: ChainParams,
                 control_step: float):
        self.config = obs
        self.control_step = control_step
        self.buffer = NMPC_OBSERVER.zeros()
        self.view = v = NMPC_OBSERVER.views(self.buffer)
        fill_constants(v, obs, control_step)
        self._call = kernels.nmpc_observer
        a = self._call.arg
        a["h"][:], a["pr"][:] = control_step, robot.vector()
        a["gain"][:], a["wout"][:], a["jmask"][:] = v["gain"], v["wout"], v["jmask"]
        self.recorded = False  # a state is recorded: the next step can learn from it

    @property
    def dhat(self) -> np.ndarray:
        return self.view["dh"]

    def reset(self) -> None:
        fill_constants(self.view, self.config, self.control_step)
        self.recorded = False

    def predict(self, xp, up, tp, dh) -> tuple[np.ndarray, np.ndarray]:
        """The model's one-step prediction and ``G = ∂x̂/∂d`` (for checks and tests)."""
        a = self._call.arg
        a["xp"][:], a["up"][:], a["tp"][:], a["dh"][:] = xp, up, tp, dh
        a["x"][:] = 0.0
        self._call()
        r = self._call.res
        return r["xpred"].copy(), r["G"].reshape(3, 6).T.copy()

    def update(self, follows: bool, x, tint, applied) -> np.ndarray:
        """``d̂(k)`` from the state ``x`` and ``T_int`` measured now and the ``T_R``
        ``applied`` over the last step; ``follows=False`` (the first step, or one after
        another controller ran) only records the state."""
        v = self.view
        if follows and self.recorded:
            a = self._call.arg
            a["xp"][:], a["up"][:], a["tp"][:], a["dh"][:], a["x"][:] = (
                v["xp"], applied, v["tp"], v["dh"], x)
            self._call()
            lim = v["limit"][0]
            np.clip(self._call.res["d_next"], -lim, lim, out=v["dh"])
        v["xp"][:], v["tp"][:] = x, tint
        self.recorded = True
        return v["dh"]


def fill_constants(v: dict[str, np.ndarray], obs: DisturbanceObserver, control_step: float) -> None:
    """A fresh :data:`~exo.native.layout.NMPC_OBSERVER` buffer (through its views ``v``): the
    config's constants, d̂ = 0, nothing recorded."""
    for name in ("xp", "tp", "dh"):
        v[name][:] = 0.0
    v["gain"][:] = step_gain(obs, control_step)
    v["wout"][:], v["jmask"][:] = masks(obs)
    v["limit"][:] = np.inf if obs.limit is None else obs.limit
    v["follows"][:] = 0.0


def replay(obs: DisturbanceObserver, kernels: Kernels, robot: ChainParams, control_step: float,
           series: dict) -> np.ndarray:
    """The estimate the offset-free NMPC used at every step of a recorded run (``d̂(k)``,
    N·m, one row per step): the Python estimator on the run's states and torques."""
    est = DisturbanceEstimator(obs, kernels, robot, control_step)
    x = np.concatenate([series["theta_r"], series["dtheta_r"]], axis=1)
    out = np.zeros((len(x), 3))
    for k in range(len(x)):
        out[k] = est.update(k > 0, x[k], series["T_int"][k],
                            series["T_R"][k - 1] if k else np.zeros(3))
    return out
