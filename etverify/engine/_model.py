"""The closed loop as the engine integrates it: ``y = [x; xd; w]`` (:mod:`etverify.loop`) and
the event function's components.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from etverify.engine._config import _FAR, EngineConfig
from etverify.loop import ClosedLoop, DynamicTrigger, PeriodicTrigger, StaticTrigger
from etverify.problem import Problem, Reference


class _Model(NamedTuple):
    """The closed loop's functions, specialised to one problem, reference and config."""

    rhs: Callable  # (y, u, mode, started, xi_hold, L[, side]) -> y'
    parts: Callable  # y -> (x, xd, w)
    xi: Callable  # (y, mode) -> xi
    components: Callable  # (y, mode, started, xi_hold, L[, signs]) -> (h1, h2, s)
    sample_check: Callable  # (y, mode, started, xi_hold, L) -> min(h1, h2) of the rule
    decrease: Callable  # (y, y') -> Vdot (+ eta' for a rule with state) + (1 - sigma) alpha3
    next_mode: Callable  # (y, mode) -> mode after a switch
    lipschitz: Callable
    has_jumps: bool
    loop: ClosedLoop
    sampled: bool  # the rule is checked only at t = k h (PETC)
    kink_signs: Callable | None  # (y, mode, started, xi_hold, L) -> signs (rules with state)
    # a perturbed loop (engine/_perturbed.py): lane -> the step's held signals, and the
    # measured xi (y, mode, held) -> xi + noise; None for the paper's loop
    signals: Callable | None = None
    measured: Callable | None = None


def make_trigger(problem: Problem, config: EngineConfig):
    """The rule of ``config.trigger`` (docs/theory.md section 10). PETC's period here is
    nominal: the engine reads it as a runtime value (see ``_driver._cache_key``)."""
    if config.trigger == "dynamic":
        return DynamicTrigger(problem, config.eta_rate, config.theta)
    if config.trigger == "petc":
        return PeriodicTrigger(problem, config.trigger_period, config.trigger_sigma_check)
    return StaticTrigger(problem)


def _make_model(problem: Problem, reference: Reference, periodic: bool = False,
                trigger=None, perturbation=None) -> _Model:
    """The engine's view of :class:`etverify.loop.ClosedLoop` with ``trigger`` (default: the
    static rule, eqn:trig_con).

    Components: ``h1`` and ``h2`` of the trigger (eqn:trig_con, ``h1 = _FAR`` before ``t_0``)
    and ``s``, the exogenous input's switching function (``-1`` for a smooth input). With
    ``periodic`` (the sampling baseline) or a rule with a ``period`` (PETC) the instants are
    placed by the step rule, so ``h1 = -1`` between them; ``sample_check`` gives the rule's
    ``min(h1, h2)`` at a sampling instant. A rule with state (the dynamic rule) has ``eta`` as
    the last entries of ``y``: ``rhs`` integrates it with the held ``xi(t_i)`` and ``L_i``
    (and holds it before ``t_0``), and ``components`` read it, so its time derivative (the
    jvp along the flow) includes ``eta'``. Its rate has kinks (``|e_j|`` through 0, ``s`` through
    ``r``): given the ``signs`` at a step's start (``kink_signs``), ``components`` folds them
    into ``s`` (:func:`_kinks`), so that the locator lands on them (no event fires there).
    An active ``perturbation`` gives the perturbed model (:mod:`etverify.engine._perturbed`).
    """
    if perturbation is not None and perturbation.active:
        from etverify.engine._perturbed import perturbed_model

        return perturbed_model(problem, reference, ClosedLoop(problem, reference, trigger,
                                                              perturbation))
    loop = ClosedLoop(problem, reference, trigger)
    sampled = loop.trigger.period is not None
    n = problem.n
    lyap = problem.lyapunov
    sigma = float(problem.sigma)
    parts = loop.layout.split_state
    extra = loop.layout.extra

    def rhs(y, u, mode, started=None, xi_hold=None, L=None, side=None):
        if extra == 0:
            return loop.flow_y(y, u, mode)
        # side (kink_signs' sign of ||xt|| - r at the step's start): the rule's rate keeps
        # that side of the r-sphere for the whole step; the locator stops steps at the sphere.
        outside = None if side is None else side >= 0
        y_dot = loop.flow_y(y, u, mode, xi_hold, L, outside)
        # eta stays at eta(0) until t_0: no control is held yet.
        return jnp.concatenate([y_dot[:-extra], jnp.where(started, y_dot[-extra:], 0.0)])

    def sample_check(y, mode, started, xi_hold, L):
        xi = loop.xi_y(y, mode)
        h1, h2, _ = loop.event_parts(xi, started, xi_hold, L, loop.layout.trigger_state(y),
                                     _FAR)
        return jnp.minimum(h1, h2)

    def kink_signs(y, mode, started, xi_hold, L):
        """At a step's start: the signs of the watched ``e_j`` (those with ``L_j > 0``) and of
        ``||xt|| - r``, 0 (not watched) before ``t_0``."""
        xi = loop.xi_y(y, mode)
        e = xi_hold - xi
        side = jnp.sign(_norm(xi[:n]) - loop.r)
        return (jnp.where(started & (L > 0), jnp.sign(e), 0.0), jnp.where(started, side, 0.0))

    def components(y, mode, started, xi_hold, L, signs=None):
        xi = loop.xi_y(y, mode)
        h1, h2, s = loop.event_parts(xi, started, xi_hold, L, loop.layout.trigger_state(y),
                                     _FAR)
        if periodic or sampled:  # sampling instants are placed by the step rule
            h1 = -jnp.ones_like(s)
        if reference.switch is None:
            sw = -jnp.ones_like(s)
        else:
            sw = reference.switch(parts(y)[2], mode)
        if signs is not None:  # the kinks of eta's rate are located like a switch
            sw = jnp.maximum(sw, _kinks(signs, xi_hold - xi, h2))
        return jnp.stack([h1, h2, sw])

    def decrease(y, y_dot):
        x, xd, _ = parts(y)
        xt = x - xd
        xt_dot = y_dot[:n] - y_dot[n:2 * n]
        s = jnp.sqrt(jnp.sum(xt * xt))
        margin = jax.grad(lyap.V)(xt) @ xt_dot + (1.0 - sigma) * lyap.alpha3(s)
        if extra:  # a rule with state: the decrease of V + eta (docs/theory.md section 10)
            margin = margin + jnp.sum(y_dot[-extra:])
        return margin

    def next_mode(y, mode):
        if reference.next_mode is None:
            return mode
        return reference.next_mode(parts(y)[2], mode)

    return _Model(rhs, parts, loop.xi_y, components, sample_check, decrease, next_mode,
                  problem.lipschitz, reference.has_jumps, loop, sampled,
                  kink_signs if extra else None)


def _norm(v):
    return jnp.sqrt(jnp.sum(v * v))


def _kinks(signs, e, h2):
    """``>= 0`` once some watched ``e_j`` or ``||xt|| - r`` has changed sign since the step's
    start (``signs``): the points where the rate of a rule's state (the dynamic rule's
    ``eta' = -lambda eta + g``, with ``g`` through ``|e|`` and the switch at ``s = r``) has a
    kink, which RK4 must not step over (its error there is O(h^2) per step). ``-1`` where
    nothing is watched."""
    e_sign, side = signs
    watched = jnp.concatenate([e_sign != 0, (side != 0)[None]])
    values = jnp.concatenate([-e_sign * e, (-side * h2)[None]])
    return jnp.max(jnp.where(watched, values, -1.0))
