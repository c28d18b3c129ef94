"""The closed loop as the engine integrates it: ``y = [x; xd; w]`` (:mod:`etverify.loop`) and
the event function's components.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from etverify.engine._config import _FAR
from etverify.loop import ClosedLoop
from etverify.problem._types import Problem, Reference


class _Model(NamedTuple):
    """The closed loop's functions, specialised to one problem, reference and config."""

    rhs: Callable  # (y, u, mode) -> y'
    parts: Callable  # y -> (x, xd, w)
    xi: Callable  # (y, mode) -> xi
    components: Callable  # (y, mode, started, xi_hold, L) -> (h1, h2, s)
    decrease: Callable  # (y, y') -> Vdot + (1 - sigma) alpha3
    next_mode: Callable  # (y, mode) -> mode after a switch
    lipschitz: Callable
    has_jumps: bool
    loop: ClosedLoop


def _make_model(problem: Problem, reference: Reference, periodic: bool = False) -> _Model:
    """The engine's view of :class:`etverify.loop.ClosedLoop` with the static rule.

    Components: ``h1`` and ``h2`` of the trigger (eqn:trig_con, ``h1 = _FAR`` before ``t_0``)
    and ``s``, the exogenous input's switching function (``-1`` for a smooth input). With
    ``periodic`` (the sampling baseline) the instants are placed by the step rule, so
    ``h1 = -1``. A rule with state or sampled checks (:class:`etverify.loop.Trigger`) would
    also need the held ``xi(t_i)`` and ``L_i`` in ``rhs`` and its own placement of the
    instants; the engine runs the static rule only.
    """
    loop = ClosedLoop(problem, reference)
    n = problem.n
    lyap = problem.lyapunov
    sigma = float(problem.sigma)
    parts = loop.layout.split_state
    no_state = jnp.zeros((0,), jnp.float64)

    def rhs(y, u, mode):
        return loop.flow_y(y, u, mode)

    def components(y, mode, started, xi_hold, L):
        xi = loop.xi_y(y, mode)
        h1, h2, s = loop.event_parts(xi, started, xi_hold, L, no_state, _FAR)
        if periodic:  # sampling instants are placed by the step rule, not by the trigger
            h1 = -jnp.ones_like(s)
        if reference.switch is None:
            sw = -jnp.ones_like(s)
        else:
            sw = reference.switch(parts(y)[2], mode)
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

    return _Model(rhs, parts, loop.xi_y, components, decrease, next_mode, problem.lipschitz,
                  reference.has_jumps, loop)
