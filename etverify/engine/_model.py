"""The closed loop as the engine integrates it: ``y = [xt; xd; w; u_held]`` and the event
function's components.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from etverify.engine._config import _FAR
from etverify.problem._types import Problem, Reference


class _Model(NamedTuple):
    """The closed loop's functions, specialised to one problem, reference and config."""

    rhs: Callable  # (y, u, mode) -> y'
    parts: Callable  # y -> (x, xd, w)
    xi: Callable  # (y, mode) -> xi
    components: Callable  # (y, mode, lane) -> (h1, h2, s)
    decrease: Callable  # (y, y') -> Vdot + (1 - sigma) alpha3
    next_mode: Callable  # (y, mode) -> mode after a switch
    lipschitz: Callable
    has_jumps: bool


def _make_model(problem: Problem, reference: Reference, periodic: bool = False) -> _Model:
    n, q = problem.n, problem.q
    lyap = problem.lyapunov
    r = float(problem.r)
    sigma = float(problem.sigma)

    def parts(y):
        return y[:n], y[n:2 * n], y[2 * n:]

    def xi_of(y, mode):
        x, xd, w = parts(y)
        return jnp.concatenate([x - xd, xd, reference.exo_output(w, mode)])

    def rhs(y, u, mode):
        x, xd, w = parts(y)
        v = reference.exo_output(w, mode)
        return jnp.concatenate([problem.plant(x, u), reference.dynamics(xd, v),
                                reference.exo_dynamics(w)])

    def components(y, mode, started, xi_hold, L):
        xi = xi_of(y, mode)
        xt = xi[:n]
        s = jnp.sqrt(jnp.sum(xt * xt))
        # The threshold is only used where ||xt|| >= r; evaluating it at max(s, r) keeps
        # alpha3 / beta finite at xt = 0.
        threshold = problem.trigger_threshold(jnp.maximum(s, r))
        h1 = jnp.where(started, jnp.sum(L * jnp.abs(xi_hold - xi)) - threshold, _FAR)
        h2 = s - r
        if periodic:  # sampling instants are placed by the step rule, not by the trigger
            h1 = -jnp.ones_like(s)
        if reference.switch is None:
            sw = -jnp.ones_like(s)
        else:
            x, xd, w = parts(y)
            sw = reference.switch(w, mode)
        return jnp.stack([h1, h2, sw])

    def decrease(y, y_dot):
        x, xd, _ = parts(y)
        xt = x - xd
        xt_dot = y_dot[:n] - y_dot[n:2 * n]
        s = jnp.sqrt(jnp.sum(xt * xt))
        return jax.grad(lyap.V)(xt) @ xt_dot + (1.0 - sigma) * lyap.alpha3(s)

    def next_mode(y, mode):
        if reference.next_mode is None:
            return mode
        return reference.next_mode(parts(y)[2], mode)

    del q
    return _Model(rhs, parts, xi_of, components, decrease, next_mode, problem.lipschitz,
                  reference.has_jumps)
