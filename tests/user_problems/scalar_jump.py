"""A user's file: a one-state plant ``x' = a x + sin x + u`` tracking a triangle wave (``xd' = v``,
``v = +-0.5`` switching every pi s: jumps of ``J_v = 1``), with the exact ``L``
(``|dgamma/dxt| <= k + a + 1`` at ``cos x = 1``, ``|dgamma/dxd| <= a + 1``, ``|dgamma/dv| = 1``).

The threshold ``sigma alpha3(s) / beta(s) = 2 s`` is below ``L_v J_v = 1`` for ``s < 0.5``: there
a jump alone fires the trigger, so no positive bound holds on every inter-event time.
"""
import math

import jax.numpy as jnp
import numpy as np

from etverify.problem import Problem, Reference
from etverify.problem._lyapunov import quadratic_lyapunov

a, k = 0.5, 4.0
AMP = 0.5  # v = +-AMP: jumps of 2 AMP (tests make them smaller)


def plant(x, u):
    return a * x + jnp.sin(x) + u


def controller(xi):
    xt, xd, v = xi[0:1], xi[1:2], xi[2:3]
    x = xt + xd
    return -k * xt + v - a * x - jnp.sin(x)


def lipschitz(R):
    one = jnp.ones_like(R)
    return jnp.stack([(k + a + 1.0) * one, (a + 1.0) * one, one])


def initial(phase):
    phase = jnp.asarray(phase, jnp.float64)
    period = 2 * math.pi
    rem = phase - jnp.floor(phase / period) * period
    xd = jnp.where(rem <= math.pi, AMP * rem, AMP * (period - rem))
    w0 = jnp.stack([jnp.sin(phase), jnp.cos(phase)])
    mode = jnp.where(rem < math.pi, 1.0, -1.0)
    return jnp.reshape(xd, (1,)), w0, mode


REF = Reference(
    name="triangle",
    description="xd' = AMP sign(sin t)",
    dynamics=lambda xd, v: v,
    exo_dynamics=lambda w: jnp.stack([w[1], -w[0]]),
    exo_output=lambda w, mode: jnp.reshape(AMP * mode, (1,)),
    initial=initial,
    bounds=(np.array([0.0, -AMP]), np.array([AMP * math.pi, AMP])),
    exo_bounds=(np.array([-1.0, -1.0]), np.array([1.0, 1.0])),
    switch=lambda w, mode: -mode * w[0],
    next_mode=lambda w, mode: -mode,
    jump_size=2 * AMP,
    dwell_time=math.pi,
)

lyap = quadratic_lyapunov(np.array([[-k]]), np.array([[1.0]]), np.array([1.0]))

SCALAR = Problem(
    name="scalar_jump", n=1, m=1, q=1, plant=plant, controller=controller, lyapunov=lyap,
    lipschitz=lipschitz, sigma=0.5, r=0.01, x0=np.array([1.0]), references={"triangle": REF},
)
