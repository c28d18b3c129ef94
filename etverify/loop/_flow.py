"""The closed loop's flows: with the control held (between events, eqn:xt_trig) in the engine's
``y`` and certify's ``z`` coordinates, and with the control continuous (eqn:xt_uc), all from
one pair of building blocks (:func:`held_rates`, ``xi`` of a state).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from etverify.loop._layout import Layout


def held_rates(problem, reference, x, xd, v, u, w=None):
    """``(f(x, u), f_r(xd, v))``: the plant's (eqn:x_sys) and the reference's rates; with a
    disturbance ``w``, the plant's rate is ``problem.plant_disturbed(x, u, w)``."""
    if w is not None:
        return problem.plant_disturbed(x, u, w), reference.dynamics(xd, v)
    return problem.plant(x, u), reference.dynamics(xd, v)


def error_dynamics(problem, reference):
    """``G(xi) = f(xt + xd, gamma(xi)) - f_r(xd, v)``: the error dynamics with the control
    continuous (eqn:xt_uc), ``xt' = G(xi)``."""
    layout = Layout(problem.n, problem.q)

    def G(xi):
        xt, xd, v = layout.split(xi)
        x_dot, xd_dot = held_rates(problem, reference, xt + xd, xd, v, problem.controller(xi))
        return x_dot - xd_dot

    return G


def xi_of_y(reference, layout: Layout):
    """``(y, mode) -> xi`` for the engine's ``y = [x; xd; w]``."""
    def xi(y, mode):
        x, xd, w = layout.split_state(y)
        return layout.join(x - xd, xd, reference.exo_output(w, mode))

    return xi


def xi_of_z(reference, layout: Layout):
    """``(z, mode) -> xi`` for certify's ``z = [xt; xd; w]``."""
    def xi(z, mode):
        xt, xd, w = layout.split_state(z)
        return layout.join(xt, xd, reference.exo_output(w, mode))

    return xi


def held_flow_y(problem, reference, layout: Layout):
    """``(y, u, mode) -> y'`` without the trigger's state: ``[f(x, u); f_r(xd, v); w']`` with
    ``u`` held (eqn:xt_trig in the plant's coordinates)."""
    def flow(y, u, mode):
        x, xd, w = layout.split_state(y)
        v = reference.exo_output(w, mode)
        x_dot, xd_dot = held_rates(problem, reference, x, xd, v, u)
        return jnp.concatenate([x_dot, xd_dot, reference.exo_dynamics(w)])

    return flow


def disturbed_flow_y(problem, reference, layout: Layout):
    """``(y, u, mode, w) -> y'`` of a perturbed loop: ``[f(x, u, w); f_r(xd, v); w'; 1]``
    (the clock last; no trigger state)."""
    def flow(y, u, mode, w):
        x, xd, ex = layout.split_state(y)
        v = reference.exo_output(ex, mode)
        x_dot, xd_dot = held_rates(problem, reference, x, xd, v, u, w)
        return jnp.concatenate([x_dot, xd_dot, reference.exo_dynamics(ex),
                                jnp.ones((1,), jnp.float64)])

    return flow


def held_flow_z(problem, reference, layout: Layout):
    """``(z, u, mode) -> z'``: ``[f(xt + xd, u) - f_r(xd, v); f_r(xd, v); w']`` with ``u`` held
    (eqn:xt_trig)."""
    def flow(z, u, mode):
        xt, xd, w = layout.split_state(z)
        v = reference.exo_output(w, mode)
        x_dot, xd_dot = held_rates(problem, reference, xt + xd, xd, v, u)
        return jnp.concatenate([x_dot - xd_dot, xd_dot, reference.exo_dynamics(w)])

    return flow


def held_xi_rate_z(reference, layout: Layout, flow_z):
    """``(z, u, mode) -> xi'`` between jumps of ``v``: ``[xt'; xd'; v']`` with
    ``v' = d exo_output / dw . w'``."""
    n = layout.n

    def rate(z, u, mode):
        dz = flow_z(z, u, mode)
        w = z[2 * n:z.shape[-1] - layout.extra]
        _, v_dot = jax.jvp(lambda ww: reference.exo_output(ww, mode), (w,),
                           (dz[2 * n:dz.shape[-1] - layout.extra],))
        return jnp.concatenate([dz[:2 * n], v_dot])

    return rate
