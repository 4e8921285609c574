"""The coupled NMPC's observers (exo/control/coupled.py holds the derivation): the person's
steady-state filters read from the straps' deflection, and the joint extended Kalman filter
of the robot, its disturbance and the person (the Python references of ``csrc/coupled.c``'s)."""

from __future__ import annotations

import numpy as np


def human_filter(K: float, B: float, h: float, jerk: float, noise: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(F, Hm, L)``: the discrete triple integrator ``(θ, θ̇, θ̈)`` at step ``h``, its output
    row ``(K, B, 0)`` and the steady-state Kalman gain for white jerk of spectral density
    ``jerk`` and output noise ``σ = noise`` (SciPy's discrete Riccati solver)."""
    from scipy.linalg import solve_discrete_are

    F = np.array([[1.0, h, h * h / 2], [0.0, 1.0, h], [0.0, 0.0, 1.0]])
    Q = jerk * np.array([[h**5 / 20, h**4 / 8, h**3 / 6], [h**4 / 8, h**3 / 3, h**2 / 2],
                         [h**3 / 6, h**2 / 2, h]])
    Hm = np.array([[K, B, 0.0]])
    R = np.array([[noise**2]])
    S = solve_discrete_are(F.T, Hm.T, Q, R)  # the prior covariance
    L = S @ Hm.T / (Hm @ S @ Hm.T + R)[0, 0]
    return F, Hm[0], L[:, 0]


def jerk_noise(h: float, jerk: float) -> np.ndarray:
    """The process noise of a triple integrator ``(θ, θ̇, θ̈)`` over ``h`` under white jerk
    of spectral density ``jerk``."""
    return jerk * np.array([[h**5 / 20, h**4 / 8, h**3 / 6], [h**4 / 8, h**3 / 3, h**2 / 2],
                            [h**3 / 6, h**2 / 2, h]])


class JointObserver:
    """The robot and the person together, ``s = (θ_R, θ̇_R, d, θ_h, θ̇_h, θ̈_h)`` (18), from the
    encoders and the cuff torque: an extended Kalman filter on the model's own step
    (the robot on its straps under the torque the joints got plus ``d``; the person a
    triple integrator driven by white jerk).  Its measurements are the encoder angle
    (``σ = resolution / √12``) and ``T_int = K_s (θ_h − θ_R) + B_s (θ̇_h − θ̇_R)``
    (``σ = torque_noise``); the sensor's velocity, a difference of the quantised angle, is
    never read.  Process noise: white acceleration ``accel`` on the robot's velocities, a
    drifting disturbance ``drift`` and the person's jerk."""

    def __init__(self, strap, h: float, accel: float, drift: float, jerk: float,
                 resolution: float, torque_noise: float):
        K, B = np.diag(strap[0:3]), np.diag(strap[3:6])
        self.H = np.zeros((6, 18))
        self.H[0:3, 0:3] = np.eye(3)
        self.H[3:6, 0:3], self.H[3:6, 3:6] = -K, -B
        self.H[3:6, 9:12], self.H[3:6, 12:15] = K, B
        self.Q = np.zeros((18, 18))
        self.Q[3:6, 3:6] = np.eye(3) * accel * h
        self.Q[6:9, 6:9] = np.eye(3) * drift * h
        J = jerk_noise(h, jerk)
        for i in range(3):
            idx = [9 + i, 12 + i, 15 + i]
            self.Q[np.ix_(idx, idx)] = J
        self.R = np.diag([max(resolution, 1e-9) ** 2 / 12] * 3 + [torque_noise**2] * 3)
        self.Fh = np.eye(9)  # the person's triple integrator over h
        for i in range(3):
            self.Fh[i, 3 + i], self.Fh[i, 6 + i], self.Fh[3 + i, 6 + i] = h, h * h / 2, h
        self.s = np.zeros(18)
        self.P = np.zeros((18, 18))
        self.started = False

    def reset(self) -> None:
        self.started = False

    def start(self, theta, dtheta, tint, strap) -> None:
        """The first reading: the person moves with the robot, the straps hold ``T_int``."""
        self.s[:] = 0.0
        self.s[0:3], self.s[3:6] = theta, dtheta
        self.s[9:12] = theta + tint / strap[0:3]
        self.s[12:15] = dtheta
        self.P = np.diag([1e-8] * 3 + [1e-2] * 3 + [25.0] * 3 + [1e-6] * 3 + [1e-2] * 3
                         + [1.0] * 3)
        self.started = True

    def update(self, xpred: np.ndarray, F: np.ndarray, theta: np.ndarray, tint: np.ndarray
               ) -> np.ndarray:
        """The estimate after the model's step (``xpred``, ``F = ∂xpred/∂(x, d, hum)``) and
        the readings ``(θ_R, T_int)``."""
        s = self.s
        Phi = np.eye(18)
        Phi[0:6, :] = F
        Phi[9:18, 9:18] = self.Fh
        prior = np.concatenate([xpred, s[6:9], self.Fh @ s[9:18]])
        P = Phi @ self.P @ Phi.T + self.Q
        HP = self.H @ P
        S = HP @ self.H.T + self.R
        Kg = np.linalg.solve(S, HP).T
        innov = np.concatenate([theta, tint]) - self.H @ prior
        self.s = prior + Kg @ innov
        # Joseph's form, symmetrised: P − K H P loses positive definiteness over a run
        # whose entries span 1e-8 (the angle) to 25 (the disturbance)
        A = np.eye(18) - Kg @ self.H
        P = A @ P @ A.T + Kg @ self.R @ Kg.T
        self.P = 0.5 * (P + P.T)
        return self.s


class HumanObserver:
    """The person's ``(θ_h, θ̇_h, θ̈_h)`` per joint from the robot's encoders and the cuff
    torque (module doc)."""

    def __init__(self, strap: np.ndarray, h: float, jerk: float, noise: float):
        self.strap = np.asarray(strap, float)
        self.filters = [human_filter(self.strap[i], self.strap[3 + i], h, jerk, noise)
                        for i in range(3)]
        self.s = np.zeros((3, 3))  # per joint (θ, θ̇, θ̈)
        self.started = False

    def reset(self) -> None:
        self.started = False

    def update(self, theta, dtheta, tint) -> np.ndarray:
        """The estimate after the measurement ``(θ_R, θ̇_R, T_int)``, as ``(θ, θ̇, θ̈)`` (9)."""
        K, B = self.strap[0:3], self.strap[3:6]
        y = tint + K * theta + B * dtheta
        if not self.started:  # the first reading: the person moves with the robot
            self.s[:, 1] = dtheta
            self.s[:, 0] = (y - B * dtheta) / K
            self.s[:, 2] = 0.0
            self.started = True
        else:
            for i, (F, Hm, L) in enumerate(self.filters):
                prior = F @ self.s[i]
                self.s[i] = prior + L * (y[i] - Hm @ prior)
        return self.s.T.reshape(-1).copy()
