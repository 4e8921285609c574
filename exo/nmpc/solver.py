"""Solvers of :class:`~exo.nmpc.problem.NmpcProblem`, each returning a :class:`SolveResult`.

* :class:`GaussNewtonSolver` — Gauss–Newton SQP with box-constrained QPs.  Compiled, it
  runs entirely in generated C (``csrc/gnsqp.c``) behind one ctypes call per control step;
  interpreted, the same iteration runs in Python on the CasADi function with SciPy's
  bounded least squares (``lsq_linear``, BVLS) as QP solver.
* :class:`IpoptSolver` — the same problem through CasADi's IPOPT, the reference that the
  tests and the benchmark compare against.
"""

from __future__ import annotations

import ctypes
import time

import casadi as ca
import numpy as np
from scipy.optimize import lsq_linear

from exo.native.layout import LINE_SEARCH, NMPC_OUT, NMPC_STAT, NMPC_STEP
from exo.nmpc.kernels import Kernels, kernels_for
from exo.nmpc.observer import DisturbanceEstimator, replay
from exo.nmpc.problem import NmpcProblem, nmpc_syms, residual_expr
from exo.nmpc.result import LINESEARCH, MAX_ITER, NONFINITE, QP_FAILED, SOLVED, SolveResult

LS = LINE_SEARCH  # the same constants as csrc/gnsqp.c (exo/native/layout.py)


class GaussNewtonSolver:
    """Gauss–Newton SQP, compiled when the kernels are compiled.

    Parameters
    ----------
    problem
        The NMPC problem.
    kernels
        The loop's functions (:func:`exo.nmpc.kernels.kernels_for` the config), built for this
        problem's horizons.
    """

    def __init__(self, problem: NmpcProblem, kernels: Kernels):
        P, M = problem.prediction_horizon, problem.control_horizon
        self.kernels = kernels
        if (self.kernels.prediction_horizon, self.kernels.control_horizon) != (P, M):
            raise ValueError("kernels were built for other horizons")
        self.problem = problem
        self.compiled = self.kernels.mode == "compiled"
        w, r2s = problem.sqrt_weights()
        pr = problem.robot.vector()
        self._stat = NMPC_STAT.zeros()
        st = NMPC_STAT.views(self._stat)
        st["h"][:], st["pr"][:], st["w"][:], st["r2s"][:] = problem.control_step, pr, w, r2s
        st["c1"][:], st["c2"][:], st["lever"][:] = problem.c1, problem.c2, problem.lever_arm
        st["du_max"][:], st["tol"][:], st["max_iter"][:] = (problem.du_max, problem.tol,
                                                            problem.max_iter)
        st["lag"][:] = problem.lag
        self._step = NMPC_STEP.zeros()
        self._in = NMPC_STEP.views(self._step)
        self._z = np.zeros(problem.n_z)
        self._out = NMPC_OUT.zeros()
        self._res = NMPC_OUT.views(self._out)
        self.observer = problem.observer
        self.estimator: DisturbanceEstimator | None = None
        """The offset-free NMPC's disturbance estimator (None: the plain NMPC)."""
        if self.observer is not None:
            self.estimator = DisturbanceEstimator(self.observer, self.kernels, problem.robot,
                                             problem.control_step)
        if self.compiled:
            bufs = (self._stat, self._step, self._z, self._out)
            name = "exo_nmpc_solve"
            if self.estimator is not None:  # the estimator's buffer, updated in C before the solve
                bufs, name = (*bufs, self.estimator.buffer), "exo_nmpc_solve_offset_free"
            fn = getattr(self.kernels.lib, name)
            fn.argtypes = [ctypes.c_void_p] * len(bufs)
            fn.restype = ctypes.c_int
            self._fn = fn
            self._ptrs = tuple(a.ctypes.data for a in bufs)
        else:
            self._rj = self.kernels.nmpc_rj
            self._tg = self.kernels.nmpc_target
            # written before each solve: the kernels' buffers are shared by every solver
            self._rj_consts = (problem.control_step, pr, w, r2s, np.asarray(problem.lag))
        self._update = getattr(self.kernels.lib, "exo_observer_update", None)
        if self._update is not None:
            self._update.argtypes = [ctypes.c_void_p] * 3
            self._update.restype = ctypes.c_int
            self._solve_only = self.kernels.lib.exo_nmpc_solve
            self._solve_only.argtypes = [ctypes.c_void_p] * 4
            self._solve_only.restype = ctypes.c_int

    def native_buffers(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The buffers the compiled solve reads and writes, ``(stat, step, z, out)``
        (:data:`~exo.native.layout.NMPC_STAT`, :data:`~exo.native.layout.NMPC_STEP`, the moves,
        :data:`~exo.native.layout.NMPC_OUT`): the compiled loop solves in them."""
        return self._stat, self._step, self._z, self._out

    @property
    def inputs(self) -> dict[str, np.ndarray]:
        """Named views of the step buffer (:data:`~exo.native.layout.NMPC_STEP`)."""
        return self._in

    def reset(self) -> None:
        self._z[:] = 0.0
        if self.estimator is not None:
            self.estimator.reset()

    @property
    def dhat(self) -> np.ndarray | None:
        """The offset-free NMPC's disturbance estimate after the last solve, N·m."""
        return None if self.estimator is None else self.estimator.dhat.copy()

    def solve(self, x0, uprev, tint, tintd, follows: bool = True, applied=None,
              ahead: tuple[list[np.ndarray], np.ndarray] | None = None) -> SolveResult:
        """Solve at robot state ``x0 = (θ_R, θ̇_R)`` with previous input ``uprev`` and the
        measured ``T_int`` and desired ``T_intd``; warm-started from the last solution.
        With the observer on, the disturbance estimate is first updated from the step
        since the last solve (``follows``; False: only record the state), from the torque
        ``applied`` over it (default ``uprev``), and added to ``T_int`` in the prediction;
        the target of Eqs. 8–9 stays the measured one's.

        ``ahead`` (an actuator model's :meth:`~exo.model.world.ActuatorModel.through_delay`): the
        mean torques the joints get over the steps before this solve's first move takes
        effect, and the torque on them then; the solve starts from the state the model
        predicts there (the delay compensation of embedded MPC) and its lagged prediction
        from that torque."""
        s = self._in
        s["x0"][:], s["uprev"][:], s["tint"][:], s["tintd"][:] = x0, uprev, tint, tintd
        est = self.estimator
        if ahead is not None:
            self._update_estimate(follows, uprev if applied is None else applied)
            self._carry(ahead)
        elif est is None:
            s["tpred"][:] = s["tint"]
        elif self.compiled:  # the C solve updates the estimate, then records the state
            s["applied"][:] = uprev if applied is None else applied
            est.view["follows"][0] = float(follows and est.recorded)
            est.recorded = True
        else:
            est.update(follows, s["x0"], s["tint"], uprev if applied is None else applied)
            np.add(s["tint"], est.dhat, out=s["tpred"])
        z = self._z
        z[:-3] = z[3:].copy()  # shift the last solution one step
        z[-3:] = 0.0
        t0 = time.perf_counter()
        if self.compiled and ahead is not None:  # the estimate is updated: the solve alone
            self._solve_only(*self._ptrs[:4])
        elif self.compiled:
            self._fn(*self._ptrs)
        else:
            self._solve_python()
        return self._result(time.perf_counter() - t0)

    def resolve(self, step: np.ndarray, z0: np.ndarray) -> SolveResult:
        """One solve from a recorded step buffer (:data:`exo.native.layout.NMPC_STEP`: the state,
        T_R before, T_int, T_int,d, the prediction's torque with any estimate already
        added, ...) and warm start ``z0``, the estimate left as it is: how the tests and
        the bench re-solve the states a run visited."""
        self._step[:] = step
        self._z[:] = z0
        t0 = time.perf_counter()
        if self.compiled:
            self._solve_only(*self._ptrs[:4])
        else:
            self._solve_python()
        return self._result(time.perf_counter() - t0)

    def _result(self, solve_time: float) -> SolveResult:
        res = self._res
        return SolveResult(u=res["u0"].copy(), status=int(res["status"][0]),
                           iterations=int(res["iterations"][0]), solve_time=solve_time,
                           cost=float(res["cost"][0]), z=self._z.copy())

    def _update_estimate(self, follows: bool, applied) -> None:
        """The disturbance estimate's update from the measured state (as the solve would
        do it), and ``tpred`` = T_int + d̂; T_int alone without an observer."""
        s, est = self._in, self.estimator
        if est is None:
            s["tpred"][:] = s["tint"]
            return
        s["applied"][:] = applied
        if self.compiled:
            est.view["follows"][0] = float(follows and est.recorded)
            est.recorded = True
            self._update(self._ptrs[0], self._ptrs[1], est.buffer.ctypes.data)
        else:
            est.update(follows, s["x0"], s["tint"], applied)
            np.add(s["tint"], est.dhat, out=s["tpred"])

    def _carry(self, ahead: tuple[list[np.ndarray], np.ndarray]) -> None:
        """``x0`` carried over the delay by the NMPC's own model (one RK4 step of the
        observer's kernel per pending command: the prediction's model, T_int held, the
        estimate added) and ``ta`` set to the torque on the joints then."""
        s = self._in
        means, ta = ahead
        if means:
            ob = self.kernels.nmpc_observer
            a = ob.arg
            a["h"][:], a["pr"][:] = self.problem.control_step, self.problem.robot.vector()
            a["tp"][:], a["dh"][:] = s["tint"], s["tpred"] - s["tint"]
            x = s["x0"].copy()
            for m in means:
                a["xp"][:], a["up"][:], a["x"][:] = x, m, x
                ob()
                x = ob.res["xpred"].copy()
            s["x0"][:] = x
        s["ta"][:] = ta

    # -- interpreted path: the same iteration as csrc/gnsqp.c ---------------------------
    def _eval(self, z):
        self._rj.arg["z"][:] = z
        self._rj()
        r = self._rj.res["r"].copy()
        J = self._rj.res["J"].reshape(-1, z.size, order="F").copy()
        return r, J

    def _solve_python(self) -> None:
        p, s, z = self.problem, self._in, self._z
        rj = self._rj.arg
        rj["h"][:], rj["pr"][:], rj["w"][:], rj["r2s"][:], rj["lag"][:] = self._rj_consts
        tg = self._tg.arg
        tg["x0"][:], tg["tint"][:], tg["tintd"][:] = s["x0"], s["tint"], s["tintd"]
        tg["c1"][:], tg["c2"][:], tg["lever"][:] = p.c1, p.c2, p.lever_arm
        self._tg()
        rj = self._rj.arg
        rj["x0"][:], rj["uprev"][:], rj["tint"][:] = s["x0"], s["uprev"], s["tpred"]
        rj["ta"][:] = s["ta"]
        rj["yd"][:] = self._tg.res["yd"]
        z[:], iters, cost, status = gauss_newton(self._eval, z, p.du_max, p.tol, p.max_iter)
        out = self._res
        out["u0"][:] = s["uprev"] + z[0:3]
        out["iterations"][:], out["cost"][:], out["status"][:] = iters, cost, status


def box_qp(H: np.ndarray, g: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> np.ndarray | None:
    """``argmin ½ pᵀHp + gᵀp`` subject to ``lb ≤ p ≤ ub`` (``lb ≤ 0 ≤ ub``, ``H`` positive
    definite) by the primal active-set method of ``csrc/gnsqp.c``'s ``box_qp``, from
    ``p = 0``; None when it does not finish."""
    n = len(g)
    p, state = np.zeros(n), np.zeros(n, int)  # 0 free, −1 at lb, +1 at ub
    for _ in range(4 * n + 20):
        free = state == 0
        cand = p.copy()
        if free.any():
            rhs = -g[free] - H[np.ix_(free, ~free)] @ p[~free]
            try:
                cand[free] = np.linalg.solve(H[np.ix_(free, free)], rhs)
            except np.linalg.LinAlgError:
                return None
        d = cand - p
        with np.errstate(divide="ignore", invalid="ignore"):
            t_up = np.where(free & (d > 1e-14) & (cand > ub), (ub - p) / d, np.inf)
            t_lo = np.where(free & (d < -1e-14) & (cand < lb), (lb - p) / d, np.inf)
        t = np.minimum(t_up, t_lo)
        block = int(np.argmin(t))
        alpha = min(1.0, float(t[block]))
        p = p + alpha * d * free
        if alpha < 1.0:
            state[block] = 1 if t_up[block] <= t_lo[block] else -1
            p[block] = ub[block] if state[block] > 0 else lb[block]
            continue
        grad = g + H @ p
        lam = np.where(state < 0, grad, -grad)  # ≥ 0 at the optimum on the bounds
        lam[free] = np.inf
        worst = int(np.argmin(lam))
        if lam[worst] >= -1e-12:
            return p
        state[worst] = 0
    return None


def gauss_newton(evaluate, z: np.ndarray, du_max: float, tol: float, max_iter: int,
                 qp=None) -> tuple[np.ndarray, int, float, int]:
    """The Gauss–Newton SQP of ``csrc/gnsqp.c`` in Python: ``min ‖r(z)‖²`` subject to
    ``|z_i| ≤ du_max`` from the warm start ``z`` (clipped into the box), ``evaluate(z) ->
    (r, ∂r/∂z)``; each step's box QP by SciPy's bounded least squares (BVLS), or by
    ``qp(H, g, lb, ub) -> p | None`` on ``H = JᵀJ``, ``g = Jᵀr`` (:func:`box_qp`, or its C
    twin: several times faster at this size), then an Armijo line search.  Returns ``(z,
    iterations, cost, status)``."""
    z = np.clip(z, -du_max, du_max)
    r, J = evaluate(z)
    cost = float(r @ r)
    status, iters = MAX_ITER, 0
    while iters < max_iter:
        if not np.isfinite(cost):
            status = NONFINITE
            break
        iters += 1
        if qp is None:
            x = lsq_linear(J, -r, bounds=(-du_max - z, du_max - z), method="bvls",
                           tol=1e-14, lsmr_tol=None).x
        else:
            x = qp(J.T @ J, J.T @ r, -du_max - z, du_max - z)
        if x is None or not np.all(np.isfinite(x)):
            status = QP_FAILED
            break
        step_dir = np.clip(x, -du_max - z, du_max - z)
        pmax = float(np.max(np.abs(step_dir)))
        if pmax < tol:
            z += step_dir
            status = SOLVED
            break
        slope = float((J.T @ r) @ step_dir)
        alpha, accepted = 1.0, False
        # below the cost's rounding: see csrc/gnsqp.c
        full = pmax < LS["LS_FREE_STEP"] or -slope <= LS["LS_FREE_DECREASE"] * cost
        for _ in range(LS["LS_MAX_HALVINGS"]):
            zn = z + alpha * step_dir
            rn, Jn = evaluate(zn)
            cn = float(rn @ rn)
            if np.isfinite(cn) and (full or cn <= cost + LS["LS_ARMIJO"] * alpha * slope):
                accepted = True
                break
            alpha *= 0.5
        if not accepted:
            status = SOLVED if pmax < LS["LS_STALL_FACTOR"] * tol else LINESEARCH
            break
        z[:] = zn
        r, J, cost = rn, Jn, cn
    return z, iters, cost, status


class IpoptSolver:
    """The same problem by IPOPT (exact Hessian), the independent reference.

    ``tol`` is IPOPT's own (scaled) tolerance; the default is tight enough that the first
    move agrees with the Gauss–Newton solution to well under 1e-6 N·m.  ``warm``: IPOPT's
    warm-start options (the initial point and bound multipliers passed to :meth:`solve`
    are used as given, pushed off the bounds by 1e-9, with the barrier started at 1e-6),
    as a solver running in the loop would use its last solution.
    """

    def __init__(self, problem: NmpcProblem, tol: float = 1e-12, warm: bool = False):
        self.problem = problem
        P, M = problem.prediction_horizon, problem.control_horizon
        z, x0, uprev, tint, yd, h, pr, w, r2s, ta, lag = nmpc_syms(M)
        r = residual_expr(z, x0, uprev, tint, yd, h, pr, w, r2s, ta, lag, M=M, P=P)
        par = ca.vertcat(x0, uprev, tint, yd, ta)
        wv, r2v = problem.sqrt_weights()
        r = ca.substitute(r, ca.vertcat(h, pr, w, r2s, lag),
                          ca.vertcat(problem.control_step, problem.robot.vector(), wv, r2v,
                                     problem.lag))
        nlp = {"x": z, "p": par, "f": ca.sumsqr(r)}
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": tol,
                "ipopt.sb": "yes", "ipopt.mu_strategy": "adaptive"}
        if warm:
            opts.update({"ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-6,
                         "ipopt.warm_start_bound_push": 1e-9,
                         "ipopt.warm_start_mult_bound_push": 1e-9})
        self._solver = ca.nlpsol("nmpc_ipopt", "ipopt", nlp, opts)
        self._lb = -problem.du_max * np.ones(problem.n_z)
        self._ub = problem.du_max * np.ones(problem.n_z)

    def reset(self) -> None:
        pass

    def solve(self, x0, uprev, tint, tintd, dhat=None, ta=None, z0=None, lam0=None
              ) -> SolveResult:
        """``ta``: the applied torque at the start of a lagged prediction (default 0);
        ``z0``, ``lam0``: the initial point and bound multipliers (default zeros; the
        result's :attr:`lam_x` holds this solve's)."""
        p = self.problem
        yd = p.target(np.asarray(x0)[0:3], np.asarray(x0)[3:6], tint, tintd)
        tpred = np.asarray(tint, float) + (0.0 if dhat is None else np.asarray(dhat, float))
        par = np.concatenate([x0, uprev, tpred, yd, np.zeros(3) if ta is None else ta])
        t0 = time.perf_counter()
        sol = self._solver(x0=np.zeros(p.n_z) if z0 is None else z0, p=par, lbx=self._lb,
                           ubx=self._ub, lam_x0=np.zeros(p.n_z) if lam0 is None else lam0)
        dt = time.perf_counter() - t0
        stats = self._solver.stats()
        z = np.array(sol["x"]).ravel()
        self.lam_x = np.array(sol["lam_x"]).ravel()
        return SolveResult(u=np.asarray(uprev) + z[0:3], status=SOLVED if stats["success"] else MAX_ITER,
                           iterations=int(stats.get("iter_count", -1)), solve_time=dt,
                           cost=float(sol["f"]), z=z)


def ipopt_replay(cfg, case, series: dict, samples: int, kernels=None, tol: float = 1e-12,
                 warm: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Re-solve the NMPC problem with IPOPT at ``samples`` states an NMPC run visited (with
    the disturbance estimate it used, replayed: :func:`exo.nmpc.observer.replay`): solve times
    (s) and the largest first-move difference to the run's T_R (N·m).

    Cold (the default), each solve starts from zero moves.  ``warm``: as IPOPT would run in
    the loop, from its own solution at the step before (solved first, untimed), shifted one
    step like the Gauss–Newton warm start, with its bound multipliers."""
    problem = NmpcProblem.from_config(cfg, case.robot, case.control_step)
    ip = IpoptSolver(problem, tol=tol, warm=warm)
    dhat = None
    if problem.observer is not None:
        kernels = kernels or kernels_for(cfg)
        dhat = replay(problem.observer, kernels, case.robot, case.control_step, series)
    n = len(series["t"])
    idx = np.linspace(2, n - 1, min(samples, n - 2)).astype(int)
    times, diff = [], []

    def at(k, **kw):
        x0 = np.concatenate([series["theta_r"][k], series["dtheta_r"][k]])
        return ip.solve(x0, series["T_R"][k - 1], series["T_int"][k], series["T_intd"][k],
                        None if dhat is None else dhat[k], **kw)

    for k in idx:
        start = {}
        if warm:
            before = at(k - 1)
            z, lam = before.z.copy(), ip.lam_x.copy()
            start = {"z0": np.concatenate([z[3:], np.zeros(3)]),
                     "lam0": np.concatenate([lam[3:], np.zeros(3)])}
        res = at(k, **start)
        times.append(res.solve_time)
        diff.append(np.max(np.abs(res.u - series["T_R"][k])))
    return np.asarray(times), np.asarray(diff)


IPOPT_TOLERANCES = (1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-12)
"""IPOPT's tolerances tried for the warm-started reference, loosest first."""


def loosest_ipopt_tol(cfg, case, series: dict, samples: int, kernels=None,
                      agree: float = 1e-6) -> tuple[float, float]:
    """The loosest of :data:`IPOPT_TOLERANCES` at which warm-started IPOPT's first move
    agrees with the run's to ``agree`` N·m at ``samples`` states, and that agreement."""
    for tol in IPOPT_TOLERANCES:
        _, diff = ipopt_replay(cfg, case, series, samples, kernels, tol=tol, warm=True)
        if float(np.max(diff)) <= agree:
            return tol, float(np.max(diff))
    return tol, float(np.max(diff))
