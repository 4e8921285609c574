"""The coupled NMPC's prediction (exo/control/coupled.py holds the derivation): the robot
on its straps under the person's motion, one generated step with tangents, the cost's rows,
the residual and Jacobian over the horizon, and the one library they are compiled into with
the C step (``csrc/coupled.c``).  Scanned with the controller package: CasADi and the
build tools are imported inside the functions that use them."""

from __future__ import annotations

from functools import cache

import numpy as np


def _human_at(hum, t):
    """The person's ``(θ_h, θ̇_h)`` at ``t`` from ``hum = (θ, θ̇, θ̈)`` now, acceleration held."""
    th, v, a = hum[0:3], hum[3:6], hum[6:9]
    return th + v * t + 0.5 * a * t * t, v + a * t


def strap_torque(x, hum, t, strap):
    """``T_int = K_s (θ_h(t) − θ_R) + B_s (θ̇_h(t) − θ̇_R)`` for the robot state ``x``."""
    th, v = _human_at(hum, t)
    return strap[0:3] * (th - x[0:3]) + strap[3:6] * (v - x[3:6])


def imex_step(x, tau, hum, t0, pr, strap, hs):
    """One step of ``hs`` of the robot on its straps: the straps' linear, stiff part
    implicit (trapezoidal), the rest (the applied torque ``tau``, gravity, Coriolis; the
    mass matrix at the step's start) explicit:

        (M + hs² K/4 + hs B/2) θ̇⁺ = M θ̇ + hs [τ − C θ̇ − G + K (θ_h(½) − θ − hs θ̇/4)
                                            + B (θ̇_h(½) − θ̇/2)],   θ⁺ = θ + hs (θ̇ + θ̇⁺)/2,

    with the person's motion at the step's middle.  The strap damping on the robot's
    lightest link is a mode of ~0.2 ms (``B/M``; ~5,500 1/s on a 1.45 m body), which an
    explicit RK4 at the 2 ms control step does not survive; this step is A-stable on it
    and second order on the straps' part."""
    import casadi as ca

    from exo.model.chain import chain_functions

    cf = chain_functions()
    th, v = x[0:3], x[3:6]
    K, B = ca.diag(strap[0:3]), ca.diag(strap[3:6])
    thh, vh = _human_at(hum, t0 + hs / 2)
    Mm = cf.M(th, pr)
    rhs = Mm @ v + hs * (tau - cf.C(th, v, pr) @ v - cf.G(th, pr)
                         + K @ (thh - th - hs * v / 4) + B @ (vh - v / 2))
    v1 = ca.solve(Mm + hs * hs / 4 * K + hs / 2 * B, rhs)
    return ca.vertcat(th + hs * (v + v1) / 2, v1)


@cache
def _step_function(n: int, substeps: int):
    """``coupled_step(x, dx, tau, dtau, hum, t0, pr, strap, h) -> (x⁺, dx⁺)``: one control
    step ``h`` of the robot (``substeps`` :func:`imex_step` s) under ``tau``, with its
    tangents ``dx`` (6 × n) along the directions in which ``tau`` moves by ``dtau``
    (3 × n)."""
    import casadi as ca

    x, tau, hum, t0 = ca.SX.sym("x", 6), ca.SX.sym("tau", 3), ca.SX.sym("hum", 9), ca.SX.sym("t0")
    dx, dtau = ca.SX.sym("dx", 6, n), ca.SX.sym("dtau", 3, n)
    pr, strap, h = ca.SX.sym("pr", 12), ca.SX.sym("strap", 6), ca.SX.sym("h")
    hs = h / substeps
    y = x
    for i in range(substeps):
        y = imex_step(y, tau, hum, t0 + i * hs, pr, strap, hs)
    dy = ca.jacobian(y, x) @ dx + ca.jacobian(y, tau) @ dtau
    return ca.Function(f"coupled_step_{n}_{substeps}", [x, dx, tau, dtau, hum, t0, pr, strap, h],
                       ca.cse([y, dy]),
                       ["x", "dx", "tau", "dtau", "hum", "t0", "pr", "strap", "h"],
                       ["x_next", "dx_next"])


@cache
def _row_function(n: int):
    """``coupled_row(x, dx, hum, t, ph, strap, wf) -> (row, drow)``: ``w_f ∘ (T_int −
    T_intd(θ_R))`` at the robot state ``x`` and time ``t``, and its tangents along ``dx``."""
    import casadi as ca

    from exo.model.dynamics import desired_interaction_torque

    x, dx, hum, t = ca.SX.sym("x", 6), ca.SX.sym("dx", 6, n), ca.SX.sym("hum", 9), ca.SX.sym("t")
    ph, strap, wf = ca.SX.sym("ph", 12), ca.SX.sym("strap", 6), ca.SX.sym("wf", 3)
    err = strap_torque(x, hum, t, strap) - desired_interaction_torque(x[0:3], ph)
    row = wf * err
    drow = ca.diag(wf) @ ca.jacobian(err, x) @ dx
    return ca.Function(f"coupled_row_{n}", [x, dx, hum, t, ph, strap, wf], ca.cse([row, drow]),
                       ["x", "dx", "hum", "t", "ph", "strap", "wf"], ["row", "drow"])


def _scale_rows(v, m):
    """``diag(v) @ m`` for a 3-vector ``v`` (MX)."""
    import casadi as ca

    return ca.repmat(v, 1, m.shape[1]) * m


@cache
def build_coupled_functions(M: int, P: int, d: int, substeps: int):
    """``(coupled_rj, coupled_step)``: the residual ``r`` of the cost (module doc) and its
    Jacobian ``∂r/∂z``, and the one-step robot model the disturbance estimate learns from
    (``xpred``, ``G = ∂xpred/∂d`` and ``F = ∂xpred/∂(x, d, hum)``, the person's motion in
    it as in the prediction).

    Steps ``j < d`` apply the known means ``pre`` (the delay line's,
    :meth:`exo.model.world.ActuatorModel.through_delay`); after them the moves ``z`` act through
    the lag from ``ta`` (``lag = (e, β)``; zeros: none).  The prediction is a graph of
    calls to one generated RK4 step with tangents (:func:`_step_function`) and one cost row
    (:func:`_row_function`), so its C stays small at any horizon."""
    import casadi as ca

    n = 3 * M
    step, row = _step_function(n, substeps), _row_function(n)
    z = ca.MX.sym("z", n)
    x0, hum, ta, uprev, dh = (ca.MX.sym(nm, k) for nm, k in
                              (("x0", 6), ("hum", 9), ("ta", 3), ("uprev", 3), ("dh", 3)))
    pre = ca.MX.sym("pre", 3 * max(d, 1))
    pr, ph, strap, lag = (ca.MX.sym(nm, k) for nm, k in (("pr", 12), ("ph", 12), ("strap", 6),
                                                         ("lag", 6)))
    h, wf, rm = ca.MX.sym("h"), ca.MX.sym("wf", 3), ca.MX.sym("rm")
    e, beta = lag[0:3], lag[3:6]
    x, dx, t = x0, ca.MX(6, n), 0.0
    u, du, lagged, dta = uprev, ca.MX(3, n), ta, ca.MX(3, n)
    rows, drows = [], []
    for j in range(P):
        if j < d:
            tau, dtau = pre[3 * j:3 * j + 3] + dh, ca.MX(3, n)
        else:
            i = j - d
            if i < M:
                u = u + z[3 * i:3 * i + 3]
                du = du + ca.horzcat(*[ca.MX.eye(3) if k == i else ca.MX(3, 3) for k in range(M)])
            tau = u + (lagged - u) * beta + dh
            dtau = _scale_rows(1 - beta, du) + _scale_rows(beta, dta)
            lagged = u + (lagged - u) * e
            dta = _scale_rows(1 - e, du) + _scale_rows(e, dta)
        x, dx = step(x, dx, tau, dtau, hum, t, pr, strap, h)
        t = t + h
        if j >= d:
            r_j, dr_j = row(x, dx, hum, t, ph, strap, wf)
            rows.append(r_j)
            drows.append(dr_j)
    r = ca.vertcat(*rows, rm * z)
    J = ca.vertcat(*drows, rm * ca.MX.eye(n))
    names = ["z", "x0", "hum", "pre", "ta", "uprev", "dh", "pr", "ph", "strap", "lag", "h",
             "wf", "rm"]
    rj = ca.Function(f"coupled_rj_{M}_{P}_{d}_{substeps}", [z, x0, hum, pre, ta, uprev, dh, pr, ph, strap,
                                                 lag, h, wf, rm], [r, ca.densify(J)],
                     names, ["r", "J"])
    # the disturbance's one-step model: the last step, from its recorded state and person
    xs, hs, applied = ca.SX.sym("x0", 6), ca.SX.sym("hum", 9), ca.SX.sym("applied", 3)
    dhs, prs, straps, hh = ca.SX.sym("dh", 3), ca.SX.sym("pr", 12), ca.SX.sym("strap", 6), ca.SX.sym("h")
    x1 = xs
    for i in range(substeps):
        x1 = imex_step(x1, applied + dhs, hs, i * hh / substeps, prs, straps, hh / substeps)
    G = ca.jacobian(x1, dhs)
    F = ca.horzcat(ca.jacobian(x1, xs), G, ca.jacobian(x1, hs))  # ∂x⁺/∂(x, d, hum)
    model = ca.Function(f"coupled_model_{substeps}", [xs, hs, applied, dhs, prs, straps, hh],
                        ca.cse([x1, ca.densify(G), ca.densify(F)]),
                        ["x0", "hum", "applied", "dh", "pr", "strap", "h"], ["xpred", "G", "F"])
    return rj, model



# -- the compiled calls -----------------------------------------------------------------

class CBoxQp:
    """``csrc/boxqp.h``'s box QP through one ctypes call (the signature of
    :func:`exo.nmpc.solver.box_qp`)."""

    def __init__(self, lib):
        import ctypes

        f = lib.exo_box_qp
        f.argtypes = [ctypes.c_int] + [ctypes.c_void_p] * 5
        f.restype = ctypes.c_int
        self._f = f

    def __call__(self, H, g, lb, ub):
        H = np.ascontiguousarray(H, float)  # symmetric: column-major is the same
        g, lb, ub = (np.ascontiguousarray(v, float) for v in (g, lb, ub))
        p = np.zeros(len(g))
        rc = self._f(len(g), H.ctypes.data, g.ctypes.data, lb.ctypes.data, ub.ctypes.data,
                     p.ctypes.data)
        return p if rc > 0 else None


class CStep:
    """``csrc/coupled.c``'s ``exo_coupled_step`` through one ctypes call, and its address for
    the compiled loop's node."""

    def __init__(self, lib):
        import ctypes

        f = lib.exo_coupled_step
        f.argtypes = [ctypes.c_void_p, ctypes.c_double] + [ctypes.c_void_p] * 3
        f.restype = ctypes.c_int
        self._f = f
        self.address = ctypes.cast(f, ctypes.c_void_p).value

    def __call__(self, buf: np.ndarray, t: float, obs: np.ndarray, applied, out: np.ndarray
                 ) -> int:
        return self._f(buf.ctypes.data, t, obs.ctypes.data,
                       None if applied is None else applied.ctypes.data, out.ctypes.data)


def _library_dims(funcs, M: int, P: int, d: int) -> str:
    """``exo_dims.h`` of the coupled library: its functions' names and sizes, the buffer's
    layout (:func:`exo.native.layout.coupled_layout`), the result's, the observation's."""
    from exo.native.layout import CPL_OUT, LINE_SEARCH, OBS, c_header, coupled_layout
    from exo.nmpc.kernels import work_defines

    rj, model = funcs
    lines = [f"#define CPL_RJ {rj.name()}", f"#define CPL_MODEL {model.name()}",
             f"#define CPL_NZ {3 * M}", f"#define CPL_NR {3 * (P - d) + 3 * M}",
             f"#define CPL_D {d}", *work_defines("CPL_RJ", rj), *work_defines("CPL_MD", model)]
    return "\n".join(lines) + "\n" + c_header(coupled_layout(M, d), CPL_OUT, OBS,
                                               constants=LINE_SEARCH)


@cache
def compiled_calls(M: int, P: int, d: int, substeps: int):
    """The compiled calls of :func:`build_coupled_functions`, the C box QP and the C step
    (:class:`CStep`), or without a compiler the interpreted ones, :func:`exo.nmpc.solver.box_qp`
    and None (the step in Python)."""
    from exo.native.cbuild import CSRC, find_compiler, load_library
    from exo.nmpc.kernels import CompiledCall, InterpretedCall
    from exo.nmpc.solver import box_qp

    funcs = build_coupled_functions(M, P, d, substeps)
    if find_compiler() is None:
        return (*(InterpretedCall(f) for f in funcs), box_qp, None)
    lib = load_library(list(funcs), "kernels-coupled",
                       tuple(CSRC / f for f in ("boxqp.h", "boxqp.c", "gn.h", "coupled.c")),
                       _library_dims(funcs, M, P, d), fast=True)
    return (*(CompiledCall(f, lib) for f in funcs), CBoxQp(lib), CStep(lib))
