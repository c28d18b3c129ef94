"""Independent scipy simulation of the flexible-joint arm's event-triggered loop, integrated in
the PHYSICAL coordinates ``x = [q1, q1', q2, q2']`` (adapted from the helper's
check_independent.py). Written from the equations in docs/own-problem.md with numpy/scipy
only: nothing here imports etverify, so the coordinate change, the controller, the claimed
L(R) and the engine are all checked by a comparison.

Trigger (eqn:trig_con with quadratic V, ``alpha3 = s^2``, ``beta = 2 ||P e4|| s``):
``W_i^T |xi(t_i) - xi(t)| >= ||zt||`` and ``||zt|| >= r``, ``W_i = 2 ||P e4|| L_i / sigma``,
``L_i = min(L_{i-1}, L(||zt(t_i)||))``; ``u = 0`` before ``t_0``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp
from scipy.linalg import solve_continuous_lyapunov

I_, J_, MGL, KJ = 1.0, 1.0, 1.0, 10.0
A_, B_, C_ = MGL / I_, KJ / I_, KJ / J_
BETA_U = KJ / (I_ * J_)
AMP, OMEGA, SIGMA, R1 = 0.5, 1.0, 0.9, 0.1
K = -np.real(np.poly([-1.0, -2.0, -3.0, -4.0]))[1:][::-1]  # [-24, -50, -35, -10]
A_CL = np.diag(np.ones(3), 1) + np.outer(np.eye(4)[:, -1], K)
P = solve_continuous_lyapunov(A_CL.T, -np.eye(4))
P = 0.5 * (P + P.T)
LMIN, LMAX = np.linalg.eigvalsh(P)[[0, -1]]
R = R1 * math.sqrt(LMIN / LMAX)
W_FACTOR = 2.0 * np.linalg.norm(P[:, -1]) / SIGMA
H = np.sqrt(LMAX * np.diag(np.linalg.inv(P)))
D = AMP * math.sqrt(sum(OMEGA ** (2 * j) for j in range(5)))
MARGIN = 1e-8


def T(x):
    return np.array([x[0], x[1], -A_ * math.sin(x[0]) - B_ * (x[0] - x[2]),
                     -A_ * math.cos(x[0]) * x[1] - B_ * (x[1] - x[3])])


def T_inv(z):
    return np.array([z[0], z[1], z[0] + (z[2] + A_ * math.sin(z[0])) / B_,
                     z[1] + (z[3] + A_ * math.cos(z[0]) * z[1]) / B_])


def physical_plant(x, u):
    return np.array([x[1], (-MGL * math.sin(x[0]) - KJ * (x[0] - x[2])) / I_,
                     x[3], (KJ * (x[0] - x[2]) + u) / J_])


def reference(t, phi):
    th = OMEGA * (t + phi)
    s, co = math.sin(th), math.cos(th)
    w = OMEGA
    return np.array([AMP * s, AMP * w * co, -AMP * w**2 * s, -AMP * w**3 * co]), AMP * w**4 * s


def alpha(z):
    return (A_ * math.sin(z[0]) * z[1] ** 2 - A_ * math.cos(z[0]) * z[2] - (B_ + C_) * z[2]
            - A_ * C_ * math.sin(z[0]))


def gamma(zt, zd, v):
    return (v + float(K @ zt) - alpha(zt + zd)) / BETA_U


def L(Rad):
    Z1, Z2, Z3 = (H[j] * Rad + D for j in range(3))
    quad = A_ * (max(C_, Z2 * Z2 - C_) + Z3)
    cross = 2 * A_ * math.sin(min(math.pi / 2, Z1)) * Z2
    s3 = K[2] + B_ + C_
    L3 = max(abs(s3 + A_), abs(s3 + A_ * math.cos(min(math.pi, Z1))))
    return (1 + MARGIN) * np.array([abs(K[0]) + quad, abs(K[1]) + cross, L3, abs(K[3]), quad,
                                    cross, B_ + C_ + A_, 0.0, 1.0])


def simulate(x0, phi, horizon, rtol=1e-11, atol=1e-12, max_step=1e-4):
    """Event times of the loop from the physical state ``x0`` at reference phase ``phi``."""
    kw = dict(method="DOP853", rtol=rtol, atol=atol, max_step=max_step)

    def parts(t, x):
        zd, v = reference(t, phi)
        return T(x) - zd, zd, v

    held, L_cur, events = None, None, []

    def fire(t, x):
        nonlocal held, L_cur
        zt, zd, v = parts(t, x)
        Lr = L(float(np.linalg.norm(zt)))
        L_cur = Lr if L_cur is None else np.minimum(L_cur, Lr)
        held = (np.concatenate([zt, zd, [v]]), gamma(zt, zd, v), W_FACTOR * L_cur)
        events.append(t)

    def h(t, x):
        return float(np.linalg.norm(parts(t, x)[0])) - R

    def g(t, x):
        zt, zd, v = parts(t, x)
        return float(held[2] @ np.abs(held[0] - np.concatenate([zt, zd, [v]]))) - float(
            np.linalg.norm(zt))

    t, x = 0.0, np.asarray(x0, float).copy()
    if h(t, x) >= 0:
        fire(t, x)
    while t < horizon:
        u = 0.0 if held is None else held[1]
        ev = (lambda t_, x_: h(t_, x_)) if held is None else (
            lambda t_, x_: min(g(t_, x_), h(t_, x_)))
        ev.terminal, ev.direction = True, 1.0
        sol = solve_ivp(lambda t_, x_, u=u: physical_plant(x_, u), (t, horizon), x,
                        events=[ev], **kw)
        assert sol.success, sol.message
        if sol.status == 1 and len(sol.t_events[0]):
            t, x = float(sol.t_events[0][0]), sol.y_events[0][0].copy()
            fire(t, x)
        else:
            break
    return np.array(events)
