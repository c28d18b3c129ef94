"""A user-style 2-state polynomial problem for the latency benchmark (benchmarks/latency.py).

    etverify bounds --problem benchmarks/poly2_problem.py:POLY2

Plant ``x1' = x2, x2' = -x2 + x1^2 / 2 + u`` tracking the spring's Case I reference
(``xd1' = xd2, xd2' = v``, ``v = -sin t``, ``|xd1| <= pi/3 + 1 < d1 = 2.5``). The controller
``gamma(xi) = K xt + v - (xt1 + xd1)^2 / 2 + xt2 + xd2`` cancels the nonlinearity, so
``xt' = [[0, 1], [k1, k2]] xt`` with ``K = (-6, -5)`` (poles -2, -3). Its partial derivatives
in ``xi = [xt; xd; v]`` are ``k1 - x1``, ``k2 + 1``, ``-x1``, ``1``, ``1`` with ``x1 = xt1 +
xd1``; on ``||xt|| <= mu(R)`` and the reference box ``|x1| <= mu(R) + d1``, so
``L(R) = [|k1| + mu + d1; |k2 + 1|; mu + d1; 1; 1]`` (eqn:lip_gamma).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from etverify.problem import Problem, quadratic_lyapunov, trigger_weight_scale
from etverify.problem.spring import CASE1


def make_poly2(K=(-6.0, -5.0), sigma: float = 0.9, r: float = 0.05, d1: float = 2.5):
    K = np.asarray(K, dtype=np.float64).reshape(2)
    k1, k2 = float(K[0]), float(K[1])
    A_tilde = np.array([[0.0, 1.0], [k1, k2]])
    lyap = quadratic_lyapunov(A_tilde, np.eye(2), np.array([0.0, 1.0]), field_name="K")

    def plant(x, u):
        return jnp.stack([x[1], -x[1] + 0.5 * x[0] ** 2 + u[0]])

    def controller(xi):
        xt, xd, v = xi[0:2], xi[2:4], xi[4:5]
        x1 = xt[0] + xd[0]
        return jnp.reshape(k1 * xt[0] + k2 * xt[1] + v[0] - 0.5 * x1 ** 2 + xt[1] + xd[1], (1,))

    def lipschitz(R):
        mu = lyap.mu(R)
        one = jnp.ones_like(mu)
        return jnp.stack([abs(k1) + mu + d1, abs(k2 + 1.0) * one, mu + d1, one, one])

    return Problem(
        name="poly2", n=2, m=1, q=1, plant=plant, controller=controller, lyapunov=lyap,
        lipschitz=lipschitz, sigma=float(sigma), r=float(r), x0=np.array([2.0, -1.0]),
        references={"case1": CASE1},
        description="x'' = -x' + x^2 / 2 + u tracking the spring's Case I reference",
        trigger_weight_scale=trigger_weight_scale(lyap, float(sigma)),
    )


POLY2 = make_poly2()
