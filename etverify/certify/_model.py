"""The closed loop as certify encloses it, in ``z = (xt, xd, w)``."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from etverify.bounds._interpreter import natural_inclusion

# ================================================================ the model in z = (xt, xd, w)


class _Model:
    """Flow, ``xi`` and ``xi'`` in coordinates ``z = [xt; xd; w]`` with the control held."""

    def __init__(self, problem, reference):
        n = problem.n

        def v_of(w, mode):
            return reference.exo_output(w, mode)

        def zdot(z, u, mode):
            xt, xd, w = z[:n], z[n:2 * n], z[2 * n:]
            v = v_of(w, mode)
            xd_dot = reference.dynamics(xd, v)
            x_dot = problem.plant(xt + xd, u)
            return jnp.concatenate([x_dot - xd_dot, xd_dot, reference.exo_dynamics(w)])

        def control(z, mode):
            xt, xd, w = z[:n], z[n:2 * n], z[2 * n:]
            return problem.controller(jnp.concatenate([xt, xd, v_of(w, mode)]))

        def xi_dot(z, u, mode):
            dz = zdot(z, u, mode)
            w = z[2 * n:]
            _, v_dot = jax.jvp(lambda ww: v_of(ww, mode), (w,), (dz[2 * n:],))
            return jnp.concatenate([dz[:2 * n], v_dot])

        self.zdot = natural_inclusion(zdot)
        self.threshold = natural_inclusion(lambda s: problem.trigger_threshold(s))
        self.control = natural_inclusion(control)
        self.xi_dot = natural_inclusion(xi_dot)
        self.lipschitz = natural_inclusion(lambda R: problem.lipschitz(R))
