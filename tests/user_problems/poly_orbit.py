"""A 2-state polynomial problem whose reference runs on the unit circle, for the verdicts of
``bounds`` on the trajectory reference set.

Plant ``x' = [x2, phi(x) + u]``, ``phi(x) = x1^2 x2``; reference ``xd = [cos t, -sin t]``
(``xd1' = xd2``, ``xd2' = v``, ``v = -cos t`` from ``w = [cos t, sin t]``, ``w' = [-w2, w1]``);
``gamma(xi) = K xt - phi(xt + xd) + v``, so that ``xt' = (A + B K) xt`` exactly.

With ``x = xt + xd``: ``dgamma/dxt1 = k1 - 2 x1 x2``, ``dgamma/dxt2 = k2 - x1^2``,
``dgamma/dxd1 = -2 x1 x2``, ``dgamma/dxd2 = -x1^2``, ``dgamma/dv = 1``. On
``S(R) = {V(xt) <= lambda_max(P) R^2} x W``:

- ``|x1| <= h1 R + 1`` for every ``W`` here (``h1 = sqrt(lambda_max(P) (P^-1)_11)``, the
  ellipsoid's extent along ``xt1``; ``xd1 = 1`` at ``t = 0``), attained at the edge of
  ``S(R)``: ``L2 = |k2| + (h1 R + 1)^2`` and ``L4 = (h1 R + 1)^2`` are the exact suprema;
- ``|2 x1 x2| <= ||x||^2 <= (1 + m R)^2`` (``m = sqrt(lambda_max / lambda_min)``, the
  ellipsoid's largest radius over ``R``) when ``[xd1, xd2]`` lies in the unit disc, the
  convex hull of the orbit: ``L1 = |k1| + (1 + m R)^2``, ``L3 = (1 + m R)^2`` hold on the
  orbit's hull, but not on boxes around it (at the corner ``xd = [1, 1]``, ``|2 x1 x2| = 2``).

:func:`make` builds the problem with other claims (``hull`` as above, ``box``: valid on the
reference's box, ``exact_scale``: the exact components times a factor).
"""

import math

import jax.numpy as jnp
import numpy as np

from etverify.problem import Problem, Reference
from etverify.problem._lyapunov import quadratic_lyapunov, solve_lyapunov
from etverify.problem._sums import ordered_sum

A = np.array([[0.0, 1.0], [0.0, 0.0]])
B = np.array([0.0, 1.0])
K = np.array([-2.0, -3.0])
A_TILDE = A + np.outer(B, K)
P = solve_lyapunov(A_TILDE, np.eye(2))
LAM = np.linalg.eigvalsh(P)
H1 = float(np.sqrt(LAM[-1] * np.linalg.inv(P)[0, 0]))
H2 = float(np.sqrt(LAM[-1] * np.linalg.inv(P)[1, 1]))
M = float(np.sqrt(LAM[-1] / LAM[0]))
LYAPUNOV = quadratic_lyapunov(A_TILDE, np.eye(2), B)  # one object: the variants share kernels


def phi(x):
    return x[0] ** 2 * x[1]


def plant(x, u):
    return jnp.stack([x[1], phi(x) + u[0]])


def controller(xi):
    xt, xd, v = xi[:2], xi[2:4], xi[4:]
    return jnp.reshape(ordered_sum(K * xt) - phi(xt + xd) + v[0], (1,))


def exact_x1(R):
    """The exact suprema ``[L2, L4] = [|k2| + (h1 R + 1)^2, (h1 R + 1)^2]``."""
    X1 = H1 * R + 1.0
    return abs(K[1]) + X1 ** 2, X1 ** 2


def hull_claim(R):
    """``L(R)`` valid on the orbit's convex hull (and tight in L2, L4, L5)."""
    rho2 = (1.0 + M * R) ** 2
    L2, L4 = exact_x1(R)
    return jnp.stack([abs(K[0]) + rho2, L2, rho2, L4, jnp.ones_like(R)])


def box_claim(R):
    """``L(R)`` valid on the reference box ``[-1, 1]^3`` (over-estimates in L1, L3)."""
    prod = 2.0 * (H1 * R + 1.0) * (H2 * R + 1.0)
    L2, L4 = exact_x1(R)
    return jnp.stack([abs(K[0]) + prod, L2, prod, L4, jnp.ones_like(R)])


def initial(t):
    t = jnp.asarray(t, jnp.float64)
    c, s = jnp.cos(t), jnp.sin(t)
    return jnp.stack([c, -s]), jnp.stack([c, s]), jnp.zeros(())


CIRCLE = Reference(
    name="circle", description="xd = [cos t, -sin t], v = -cos t",
    dynamics=lambda xd, v: jnp.stack([xd[1], v[0]]),
    exo_dynamics=lambda w: jnp.stack([-w[1], w[0]]),
    exo_output=lambda w, mode: w[:1] * -1.0,
    initial=initial, bounds=(np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0])),
    exo_bounds=(np.array([-1.0, -1.0]), np.array([1.0, 1.0])),
)


def make(claim="hull", scale=(1.0, 1.0)):
    """The problem with claim ``hull`` or ``box``; ``scale = (s2, s4)`` multiplies the exact
    components L2 and L4 (``1 - 1e-6``: a claim just below the supremum)."""
    base = {"hull": hull_claim, "box": box_claim}[claim]
    s = np.array([1.0, scale[0], 1.0, scale[1], 1.0])

    def lipschitz(R):
        return base(R) * jnp.asarray(s) if np.any(s != 1.0) else base(R)

    return Problem(name=f"poly_orbit_{claim}", n=2, m=1, q=1, plant=plant,
                   controller=controller, lyapunov=LYAPUNOV,
                   lipschitz=lipschitz, sigma=0.8, r=0.005, x0=np.array([1.02, 0.0]),
                   references={"circle": CIRCLE})


HULL = make("hull")
BOX = make("box")
EXACT_LOW = make("hull", (1.0, 1.0 - 1e-6))
R_DEMO = 0.02
PERIOD = 2 * math.pi
