"""A matched design with ``|x1| x1`` and ``sin(x2)`` in the plant, cancelled by the controller;
two exogenous inputs, one of them decaying (a reference that is not periodic).

Plant ``x' = A x + B (phi(x) + u)``, ``phi(x) = -2 |x1| x1 + 0.5 sin(x2)``; reference
``xd1 = exp(-2t) + sin 2t`` with ``xd1' = xd2``, ``xd2' = -xd2 + v1 + v2``,
``v = [2 exp(-2t), -4 sin 2t + 2 cos 2t]`` from ``w = [exp(-2t), sin 2t, cos 2t]``;
``gamma = K xt - phi(x) + v1 + v2`` so that ``xt' = (A + B K) xt`` exactly.

``L`` on ``S(R)`` with the ball ``d``: ``|x1| <= h1 R + d`` (``h1`` the ellipsoid's extent),
``dgamma/dxt1 = k1 + 4 |x1|``, ``dgamma/dxt2 = k2 - 0.5 cos x2``, ``dgamma/dxd1 = 4 |x1|``,
``dgamma/dxd2 = -0.5 cos x2``, ``dgamma/dv = [1, 1]``.
"""

import jax.numpy as jnp
import numpy as np

from etverify.problem import Problem, Reference
from etverify.problem._lyapunov import quadratic_lyapunov, solve_lyapunov
from etverify.problem._sums import ordered_sum

A = np.array([[0.0, 1.0], [0.0, -1.0]])
B = np.array([0.0, 1.0])
K = np.array([-6.0, -4.0])
A_TILDE = A + np.outer(B, K)
_P = solve_lyapunov(A_TILDE, np.eye(2))
H1 = float(np.sqrt(np.linalg.eigvalsh(_P).max() * np.linalg.inv(_P)[0, 0]))
LO = np.array([-1.0, -4.0, 0.0, -np.sqrt(20.0)])
HI = np.array([2.0, 2.0, 2.0, np.sqrt(20.0)])
D = float(np.linalg.norm(np.maximum(abs(LO), abs(HI))))


def phi(x):
    return -2.0 * jnp.abs(x[0]) * x[0] + 0.5 * jnp.sin(x[1])


def plant(x, u):
    return jnp.stack([x[1], -x[1] + phi(x) + u[0]])


def controller(xi):
    xt, xd, v = xi[:2], xi[2:4], xi[4:]
    return jnp.reshape(ordered_sum(K * xt) - phi(xt + xd) + v[0] + v[1], (1,))


def lipschitz(R):
    X1 = H1 * R + D
    one = jnp.ones_like(R)
    return jnp.stack([abs(K[0]) + 4 * X1, (abs(K[1]) + 0.5) * one, 4 * X1,
                      0.5 * one, one, one]) * (1 + 1e-8)


def initial(t):
    t = jnp.asarray(t, jnp.float64)
    e, s, c = jnp.exp(-2 * t), jnp.sin(2 * t), jnp.cos(2 * t)
    return jnp.stack([e + s, -2 * e + 2 * c]), jnp.stack([e, s, c]), jnp.zeros(())


DECAY = Reference(
    name="decay", description="xd1 = exp(-2t) + sin 2t (reference times t >= 0)",
    dynamics=lambda xd, v: jnp.stack([xd[1], -xd[1] + v[0] + v[1]]),
    exo_dynamics=lambda w: jnp.stack([-2 * w[0], 2 * w[2], -2 * w[1]]),
    exo_output=lambda w, mode: jnp.stack([2 * w[0], -4 * w[1] + 2 * w[2]]),
    initial=initial, bounds=(LO, HI),
    exo_bounds=(np.array([0.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0])),
)

ABS = Problem(name="abs_matched", n=2, m=1, q=2, plant=plant, controller=controller,
              lyapunov=quadratic_lyapunov(A_TILDE, np.eye(2), B), lipschitz=lipschitz,
              sigma=0.8, r=0.05, x0=np.array([1.0, -1.0]), references={"decay": DECAY})
