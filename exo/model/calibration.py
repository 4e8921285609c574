"""The person's gravity, identified from static poses (``exo calibrate``, docs/calibration.md).

The chain's gravity torque is linear in three base parameters, the first mass moments
along the chain (from ``V = g Σ m_i y_i``, absolute segment angles ``φ_i = θ_1 + … + θ_i``):

    p_1 = m_1 c_1 + (m_2 + m_3) L_1     (shank, with everything it carries)
    p_2 = m_2 c_2 + m_3 L_2             (thigh, with the trunk)
    p_3 = m_3 c_3                        (head-arms-trunk)

    G_j(θ) = g Σ_{i ≥ j} p_i cos φ_i,   i.e. G(θ) = Y(θ) p

and nothing else of the segments' masses and centres of mass is seen by gravity: these
three are the identifiable set (:func:`regressor` has rank 3 wherever the cosines vary).
T_intd = −G_e(θ) needs exactly them, so a calibrated person is the table's chain with its
centres of mass moved to carry the identified moments (:func:`with_base_params`).

The manoeuvre (:func:`calibrate`): the robot holds the relaxed person in static poses
picked from the squat's own postures for conditioning (greedy D-optimal).  In each, the
person's joints settle where the straps, their gravity, a passive stiffness and a residual
muscle tone balance (:func:`equilibrium`); the robot's sensors (the world's: the encoder,
the cuff torque through its lever-arm factor, filter, bias and noise) are read over
``hold`` seconds after ``settle``.  The fit (:func:`identify`): least squares of the mean
cuff torques on the regressor at the person's angles (the encoder plus the straps'
deflection at their nominal stiffness), with the sensor's bias and, with ``fit_passive``,
a linear passive stiffness per joint as unknowns; standard errors from the residuals;
outlier poses dropped with their reason.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from exo.config.cache_keys import content_hash
from exo.core.errors import ExoError
from exo.model.chain import GRAVITY, ChainParams
from exo.model.world import Sensors

BASE_NAMES = ("shank m1 c1 + (m2 + m3) L1", "thigh m2 c2 + m3 L2", "trunk m3 c3")
PERSON_FORMAT = 1
STANDING = np.array([np.pi / 2, 0.0, 0.0])
"""The joint angles the passive stiffness is taken about (standing upright)."""
MAX_CONDITION = 1e6
"""A pose set whose column-scaled regressor is worse conditioned than this is refused."""


def base_params(p: ChainParams) -> np.ndarray:
    """The three base parameters of ``p`` (kg·m)."""
    m, L, c = np.asarray(p.mass), np.asarray(p.length), np.asarray(p.com)
    return np.array([m[0] * c[0] + (m[1] + m[2]) * L[0], m[1] * c[1] + m[2] * L[1], m[2] * c[2]])


def regressor(theta: np.ndarray) -> np.ndarray:
    """``Y(θ)`` (3 × 3) with ``G(θ) = Y(θ) p``."""
    phi = np.cumsum(np.asarray(theta, float))
    Y = np.zeros((3, 3))
    for j in range(3):
        Y[j, j:] = GRAVITY * np.cos(phi[j:])
    return Y


def gravity(theta: np.ndarray, base: np.ndarray) -> np.ndarray:
    return regressor(theta) @ base


def gravity_jacobian(theta: np.ndarray, base: np.ndarray) -> np.ndarray:
    """``∂G/∂θ``: ``∂G_j/∂θ_l = −g Σ_{i ≥ max(j, l)} p_i sin φ_i``."""
    phi = np.cumsum(np.asarray(theta, float))
    s = GRAVITY * np.asarray(base) * np.sin(phi)
    tail = np.cumsum(s[::-1])[::-1]  # tail[i] = Σ_{k ≥ i} s_k
    return -np.array([[tail[max(j, l)] for l in range(3)] for j in range(3)])


def with_base_params(p: ChainParams, base: np.ndarray) -> ChainParams:
    """``p`` with its centres of mass moved so that its base parameters are ``base``
    (masses, lengths and inertias kept).  Only gravity is asked of it (T_intd), and
    gravity sees only the moments: the shank's light mass makes its COM move far for a
    small change of ``p_1`` (which is mostly the thigh and trunk riding on it), even out of
    the segment, which changes nothing that is computed from it."""
    m, L = np.asarray(p.mass), np.asarray(p.length)
    c = np.array([(base[0] - (m[1] + m[2]) * L[0]) / m[0], (base[1] - m[2] * L[1]) / m[1],
                  base[2] / m[2]])
    return replace(p, com=tuple(float(v) for v in c))


def candidate_poses(trajectory, lower: np.ndarray, upper: np.ndarray,
                    phases: int = 40) -> np.ndarray:
    """Postures to choose from: the squat's own over one cycle, each also with the trunk
    leant ±0.3 rad and the shank ±0.15 rad, kept 5° inside the joint limits."""
    t = np.linspace(0.0, trajectory.cycle_time, phases, endpoint=False)
    base = np.asarray(trajectory.evaluate(t)[0], float)
    out = []
    for da in (-0.15, 0.0, 0.15):
        for dh in (-0.3, 0.0, 0.3):
            out.append(base + np.array([da, 0.0, dh]))
    poses = np.concatenate(out)
    margin = np.radians(5.0)
    keep = np.all((poses > lower + margin) & (poses < upper - margin), axis=1)
    return poses[keep]


def design_matrix(theta_h: np.ndarray, fit_passive: bool, gain: np.ndarray | None = None
                  ) -> np.ndarray:
    """The model's linear part at the person's angles ``theta_h`` (N × 3): rows (pose,
    joint), columns the base parameters, the sensor's bias (3) and, with ``fit_passive``,
    the stiffness (3).  The cuff torque is ``T_int = s ∘ (−G(θ_h) − k (θ_h − standing)) + b``
    with the cuffs' gains ``s`` (none: 1, as for the pose design)."""
    s = np.ones(3) if gain is None else np.asarray(gain, float)
    n = len(theta_h)
    A = np.zeros((3 * n, 9 if fit_passive else 6))
    for k, th in enumerate(theta_h):
        rows = slice(3 * k, 3 * k + 3)
        A[rows, 0:3] = -s[:, None] * regressor(th)
        A[rows, 3:6] = np.eye(3)
        if fit_passive:
            A[rows, 6:9] = -np.diag(s * (th - STANDING))
    return A


def _nonlinear(nl: np.ndarray, theta_s: np.ndarray, tint: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """The person's angles and the cuffs' gains at ``nl = (c, s_knee, s_hip)``: the encoder
    plus the straps' deflection under compliance c; the ankle's gain 1."""
    return theta_s + nl[0:3] * tint, np.array([1.0, nl[3], nl[4]])


def predicted(x: np.ndarray, theta_s: np.ndarray, tint: np.ndarray, fit_passive: bool
              ) -> np.ndarray:
    """The model's cuff torques (N × 3) at ``x = (p, b[, k], c, s_knee, s_hip)``: the
    person at ``θ_s + c ∘ T_int`` (the encoder plus the straps' deflection under compliance
    c), the knee's and hip's readings in units of the ankle's (gains ``s``: a cuff's lever
    arm is known to a few per cent, and one sensor's gain cannot be told from the person's
    mass, so the ankle's sets the scale)."""
    th_h, gain = _nonlinear(x[-5:], theta_s, tint)
    return (design_matrix(th_h, fit_passive, gain) @ x[:-5]).reshape(-1, 3)


def condition(A: np.ndarray) -> float:
    """The condition number of ``A`` with its columns scaled to unit norm."""
    norms = np.linalg.norm(A, axis=0)
    if np.any(norms == 0):
        return float("inf")
    return float(np.linalg.cond(A / norms))


def design(cands: np.ndarray, n: int, fit_passive: bool, path: np.ndarray) -> np.ndarray:
    """Indices of ``n`` poses of ``cands`` chosen greedily (starting from the most upright)
    for the smallest mean variance of the predicted T_intd over the squat's postures
    ``path``, each joint relative to its RMS there (I-optimal: the ankle's T_intd is a
    small difference of large terms, so what counts is the prediction where the squat
    goes, not the parameters alone)."""
    if len(cands) < n:
        raise ExoError(f"calibration.poses: {n} poses asked for, the squat offers "
                       f"{len(cands)} inside the joint limits that a relaxed person can be "
                       f"held in (calibration.max_deflection)")
    n_par = 9 if fit_passive else 6
    scale = np.sqrt(np.mean([np.sum(regressor(th) ** 2, axis=1) for th in path], axis=0))
    W = np.zeros((n_par, n_par))  # Σ over the path of gᵀg, g = ∂(T_intd / scale)/∂x
    for th in path:
        g = np.zeros((3, n_par))
        g[:, 0:3] = regressor(th) / scale[:, None]
        W += g.T @ g
    W /= len(path)
    chosen = [int(np.argmin(np.abs(cands - STANDING).sum(axis=1)))]
    ridge = 1e-6 * np.eye(n_par)
    rows = [design_matrix(cands[i:i + 1], fit_passive) for i in range(len(cands))]
    while len(chosen) < n:
        A = design_matrix(cands[chosen], fit_passive)
        base = A.T @ A + ridge
        best, score = -1, np.inf
        for i in range(len(cands)):
            if i in chosen:
                continue
            info = base + rows[i].T @ rows[i]
            s = np.trace(W @ np.linalg.pinv(info))
            if s < score:
                best, score = i, s
        chosen.append(best)
    return np.array(chosen)


def equilibrium(theta_r: np.ndarray, base: np.ndarray, stiffness: np.ndarray,
                tone: np.ndarray, passive: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The relaxed person's angles and the strap torque with the robot held at
    ``theta_r``: ``K (θ_h − θ_R) + G(θ_h) + k (θ_h − standing) − tone = 0`` (Newton, with
    halved steps while the residual grows).  NaN where it finds no equilibrium within 0.5
    rad (gravity's pull beats the straps: the relaxed person would slide out)."""
    th = np.asarray(theta_r, float).copy()
    K = np.asarray(stiffness, float)

    def f(x):
        return K * (x - theta_r) + gravity(x, base) + passive * (x - STANDING) - tone

    r = f(th)
    for _ in range(100):
        if np.max(np.abs(r)) < 1e-10:
            break
        J = np.diag(K + passive) + gravity_jacobian(th, base)
        step = np.linalg.solve(J, r)
        a, norm = 1.0, np.linalg.norm(r)
        while True:
            trial = th - a * step
            rt = f(trial)
            if np.linalg.norm(rt) < norm:
                break
            a /= 2
            if a < 1e-3:  # no descent: no equilibrium near here
                return np.full(3, np.nan), np.full(3, np.nan)
        th, r = trial, rt
        if np.max(np.abs(th - theta_r)) > 0.5:
            break
    if np.max(np.abs(r)) > 1e-8 or np.max(np.abs(th - theta_r)) > 0.5:
        nan = np.full(3, np.nan)
        return nan, nan
    return th, K * (th - theta_r)


def _weighted_residual(x, th, t, sigma, fit_passive, prior) -> np.ndarray:
    r = ((t - predicted(x, th, t, fit_passive)) / sigma).ravel()
    if prior is None:
        return r
    mean, sd = prior  # the passive stiffness's prior, as three more measurements
    return np.concatenate([r, (x[6:9] - mean) / sd])


def _linear_part(nl: np.ndarray, th, t, sigma, fit_passive, prior) -> tuple[np.ndarray, np.ndarray]:
    """With the compliance and the gains ``nl = (c, s_knee, s_hip)`` fixed, the model is
    linear in ``(p, b[, k])``: their weighted least squares (the prior's rows included)
    and its residual."""
    th_h, gain = _nonlinear(nl, th, t)
    w = np.tile(1.0 / sigma, len(th))
    A, y = design_matrix(th_h, fit_passive, gain) * w[:, None], t.ravel() * w
    if prior is not None and fit_passive:
        mean, sd = prior
        P = np.zeros((3, A.shape[1]))
        P[:, 6:9] = np.diag(1.0 / sd)
        A, y = np.vstack([A, P]), np.concatenate([y, mean / sd])
    x, *_ = np.linalg.lstsq(A, y, rcond=None)
    return x, y - A @ x


def _projected(nl, th, t, sigma, fit_passive, prior) -> np.ndarray:
    return _linear_part(nl, th, t, sigma, fit_passive, prior)[1]


def _jacobian(f, x: np.ndarray, *args) -> np.ndarray:
    """Central differences of ``f(x, *args)`` at ``x`` (steps scaled to each entry)."""
    cols = []
    for i in range(len(x)):
        h = 1e-6 * max(abs(x[i]), 1e-3)
        e = np.zeros_like(x)
        e[i] = h
        cols.append((f(x + e, *args) - f(x - e, *args)) / (2 * h))
    return np.array(cols).T


def identify(theta_s: np.ndarray, tint: np.ndarray, stiffness: np.ndarray, fit_passive: bool,
             outlier: float, prior: tuple[np.ndarray, np.ndarray] | None = None) -> dict:
    """Least squares of the mean cuff torques ``tint`` (N × 3) at the encoder angles
    ``theta_s``: the base parameters, the sensor's bias, the passive stiffness
    (``fit_passive``), the straps' compliance (from the nominal ``stiffness``: a worn strap
    is not its datasheet's, and its deflection is where the person is) and the knee's and
    hip's cuff gains.  Given the compliance and the gains the model is linear in the rest,
    so only those five are searched (variable projection), each evaluation solving the
    linear part exactly.  Weighted by each joint's residual spread; the covariance from
    the whole model's Jacobian at the solution; poses whose standardised residual passes
    ``outlier`` dropped one at a time.

    ``prior`` (mean, sd) of the passive stiffness: at the ankle, ``k (θ − 90°)`` and
    ``g p_1 cos θ`` differ only in the cube of the angle near upright, so static poses
    alone hardly tell the shank's moment from the ankle's stiffness; a prior of the
    stiffness's spread settles it (docs/calibration.md)."""
    keep = np.arange(len(theta_s))
    dropped: list[dict] = []
    n_par = (9 if fit_passive else 6) + 5
    nl0 = np.concatenate([1.0 / np.asarray(stiffness, float), [1.0, 1.0]])
    use_prior = prior if fit_passive else None
    for _ in range(len(theta_s)):
        if 3 * len(keep) <= n_par or len(keep) < 3:
            raise ExoError(f"calibration: {len(keep)} poses left, too few for {n_par} "
                           f"unknowns (raise calibration.poses)")
        th, t = theta_s[keep], tint[keep]
        A = design_matrix(th + nl0[0:3] * t, fit_passive)
        cond = condition(A)
        if cond > MAX_CONDITION:
            raise ExoError(f"calibration: the poses do not determine the person (condition "
                           f"number {cond:.3g} > {MAX_CONDITION:.0e}); raise "
                           f"calibration.poses or vary the squat")
        sigma, nl = np.ones(3), nl0
        for _pass in range(2):  # unit weights, then each joint's residual spread
            fit = least_squares(_projected, nl, method="lm", x_scale=np.abs(nl0),
                                args=(th, t, sigma, fit_passive, use_prior))
            nl = fit.x
            lin, _ = _linear_part(nl, th, t, sigma, fit_passive, use_prior)
            x = np.concatenate([lin, nl])
            r = t - predicted(x, th, t, fit_passive)
            dof = max(3 * len(keep) - n_par + (3 if use_prior is not None else 0), 1)
            sigma = np.maximum(np.sqrt(3 * np.sum(r**2, axis=0) / dof), 1e-9)
        z = np.abs(r) / sigma
        worst = int(np.argmax(z.max(axis=1)))
        if z[worst].max() > outlier and len(keep) > 3:
            dropped.append({"pose": int(keep[worst]), "reason":
                            f"standardised residual {z[worst].max():.1f} > {outlier:g} "
                            f"at the {('ankle', 'knee', 'hip')[int(np.argmax(z[worst]))]}"})
            keep = np.delete(keep, worst)
            continue
        J = _jacobian(_weighted_residual, x, th, t, sigma, fit_passive, use_prior)
        cov = np.linalg.inv(J.T @ J)
        return {"x": x, "cov": cov, "residuals": r, "sigma": sigma, "kept": keep,
                "dropped": dropped, "condition": condition(J)}
    raise ExoError("calibration: every pose was dropped as an outlier")  # pragma: no cover


def _sensors(world, step: float):
    return None if world is None else Sensors(world, step)


def calibrate(cfg, case) -> dict:
    """Run the manoeuvre on ``case``'s person (its world's when it has one) and fit them;
    returns the person file's content."""
    c = cfg.calibration
    t0 = time.perf_counter()
    world = case.world
    person = case.human if world is None else world.human
    strap_true = case.strap if world is None else world.strap
    truth = base_params(person)
    cands = candidate_poses(case.trajectory, case.lower, case.upper)
    # a relaxed person hangs in the straps: only where gravity's pull is small against their
    # stiffness does the table's person settle within max_deflection of the robot
    table = base_params(case.human)
    sag = np.array([np.max(np.abs(equilibrium(q, table, case.strap[0:3], np.zeros(3),
                                              np.asarray(c.passive_stiffness))[0] - q))
                    for q in cands])
    cands = cands[np.nan_to_num(sag, nan=np.inf) <= c.max_deflection]
    path = np.asarray(case.trajectory.evaluate(
        np.linspace(0.0, case.trajectory.cycle_time, 50, endpoint=False))[0], float)
    # this person's tone and passive stiffness: drawn per person (per world draw)
    rng = np.random.default_rng(c.seed if world is None else [c.seed, int(draw_id(world)[:8], 16)])
    assumed = np.asarray(c.passive_stiffness, float)
    passive = assumed * rng.uniform(1 - c.passive_spread, 1 + c.passive_spread, 3)
    prior = (assumed, np.maximum(assumed * c.passive_spread / np.sqrt(3), 1e-3))
    # the design, and poses this person cannot stay relaxed in skipped (as an operator
    # would, seeing them slide) and the design redone without them
    skipped: list[np.ndarray] = []
    for _ in range(10):
        idx = design(cands, c.poses, c.fit_passive, path)
        poses = cands[idx]
        tones = c.tone * rng.standard_normal((len(poses), 3))
        held = [equilibrium(q, truth, strap_true[0:3], tn, passive)
                for q, tn in zip(poses, tones, strict=True)]
        bad = [i for i, (_, t) in enumerate(held) if np.isnan(t).any()]
        if not bad:
            break
        skipped += [poses[i] for i in bad]
        cands = np.delete(cands, idx[bad], axis=0)
    else:
        raise ExoError(f"calibration: the person slid out of the straps in {len(skipped)} "
                       f"poses; lower calibration.max_deflection")
    h = case.control_step
    sensors = _sensors(world, h)
    n_settle, n_hold = round(c.settle / h), max(round(c.hold / h), 1)
    K_nom = case.strap[0:3]
    th_hat, t_mean = [], []
    for k, (pose, (_, tint)) in enumerate(zip(poses, held, strict=True)):
        if sensors is None:
            th_s, ts = pose, tint
        else:
            if k == 0:
                sensors.reset(pose, tint)
            reads = [sensors.read(pose, np.zeros(3), tint) for _ in range(n_settle + n_hold)]
            th_s = np.mean([r[0] for r in reads[n_settle:]], axis=0)
            ts = np.mean([r[2] for r in reads[n_settle:]], axis=0)
        th_hat.append(th_s)
        t_mean.append(ts)
    th_hat, t_mean = np.array(th_hat), np.array(t_mean)
    fit = identify(th_hat, t_mean, K_nom, c.fit_passive, c.outlier, prior)
    x, cov = fit["x"], fit["cov"]
    se = np.sqrt(np.diag(cov))
    est = x[0:3]
    scale = 1.0 if world is None else float(world.lever_factor[0])
    out = {
        "format": PERSON_FORMAT,
        "body": {"mass": float(case.body[0]), "height": float(case.body[1])},
        "table": {"mass": list(case.human.mass), "length": list(case.human.length),
                  "com": list(case.human.com)},
        "base_names": list(BASE_NAMES),
        "base_params": est.tolist(), "base_se": se[0:3].tolist(),
        "base_ci95": [[float(v - 1.96 * s), float(v + 1.96 * s)] for v, s in zip(est, se[0:3],
                                                                                strict=True)],
        "table_base_params": base_params(case.human).tolist(),
        "sensor_bias": x[3:6].tolist(), "sensor_bias_se": se[3:6].tolist(),
        "passive_stiffness": x[6:9].tolist() if c.fit_passive else None,
        "passive_stiffness_se": se[6:9].tolist() if c.fit_passive else None,
        "passive_stiffness_true": passive.tolist(),
        "strap_stiffness": (1.0 / x[-5:-2]).tolist(),
        "sensor_gain": [1.0, float(x[-2]), float(x[-1])],
        "strap_stiffness_nominal": K_nom.tolist(),
        "residual_sigma": fit["sigma"].tolist(),
        "condition_number": fit["condition"],
        "poses_deg": np.degrees(poses).tolist(),
        "kept": fit["kept"].tolist(), "dropped": fit["dropped"],
        "skipped_poses_deg": np.degrees(skipped).tolist() if skipped else [],
        "manoeuvre_s": float(len(poses) * (c.settle + c.hold) + (len(poses) - 1) * c.move),
        "world": None if world is None else world.summary(),
        "world_draw": None if world is None else draw_id(world),
        # what a simulation knows: the true person, and in the ankle cuff's units (its
        # lever-arm factor, which no static pose can tell from the person's mass)
        "truth": {"base_params": truth.tolist(),
                  "error_pct": (100 * (est - truth) / truth).tolist(),
                  "ankle_cuff_scale": scale,
                  "error_pct_in_cuff_units": (100 * (est - truth / scale) / (truth / scale)).tolist(),
                  "covered_95": [bool(abs(e - t / scale) <= 1.96 * s) for e, t, s in
                                 zip(est, truth, se[0:3], strict=True)]},
    }
    out["compute_s"] = time.perf_counter() - t0
    return out


def draw_id(world) -> str:
    """A fingerprint of one draw of the world (the person, straps and sensors of one
    session): a person file is valid for the runs that meet the same draw."""
    return content_hash({**world.summary(), "human": [list(world.human.mass),
                                                       list(world.human.com)],
                         "noise_seed": int(world.noise_seed)})


def read_person(path: str | Path) -> dict:
    """A person file, checked: one line naming the file when it is not one."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise ExoError(f"person: {p} not found (write one with `exo calibrate`)",
                       argument="person") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ExoError(f"person: {p} is not a person file ({type(exc).__name__}: {exc})",
                       argument="person") from None
    if not isinstance(data, dict) or data.get("format") != PERSON_FORMAT:
        raise ExoError(f"person: {p} is not a person file of format {PERSON_FORMAT} "
                       f"(write one with `exo calibrate`)", argument="person")
    try:
        base = np.asarray(data["base_params"], float)
        body = (float(data["body"]["mass"]), float(data["body"]["height"]))
        length = np.asarray(data["table"]["length"], float)
    except (KeyError, TypeError, ValueError):
        raise ExoError(f"person: {p} lacks base_params, body or table (a damaged person file)",
                       argument="person") from None
    if base.shape != (3,) or not np.all(np.isfinite(base)) or np.any(base <= 0):
        raise ExoError(f"person: {p}: base_params must be 3 positive numbers", argument="person")
    if length.shape != (3,):
        raise ExoError(f"person: {p}: table.length must be 3 numbers", argument="person")
    return {**data, "_base": base, "_body": body, "_length": length, "_path": str(p)}


def assisted_person(data: dict, human: ChainParams, body: tuple[float, float]) -> ChainParams:
    """The controllers' person from a person file: the table's ``human`` carrying the
    identified moments; the file must be of this body and this chain."""
    p = data["_path"]
    if not np.allclose(data["_body"], body, rtol=0, atol=1e-9):
        raise ExoError(f"person: {p} was calibrated for {data['_body'][0]:g} kg / "
                       f"{data['_body'][1]:g} m, the run is {body[0]:g} kg / {body[1]:g} m",
                       argument="person")
    if not np.allclose(data["_length"], human.length, rtol=1e-9, atol=1e-12):
        raise ExoError(f"person: {p} was calibrated on another chain (segment lengths "
                       f"{np.round(data['_length'], 4).tolist()} m, the config's "
                       f"{np.round(human.length, 4).tolist()} m)", argument="person")
    return with_base_params(human, data["_base"])


def check_draw(data: dict, world) -> None:
    """A person file of a calibration in a world holds for that draw (that session) only."""
    want = data.get("world_draw")
    if want is not None and want != draw_id(world):
        raise ExoError(f"person: {data['_path']} was calibrated on another draw of the world "
                       f"(another session: person, straps and sensors drawn anew); calibrate "
                       f"with this run's case options (exo calibrate takes exo simulate's)",
                       argument="person")
