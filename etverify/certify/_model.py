"""The closed loop as certify encloses it, in ``z = (xt, xd, w)`` (:mod:`etverify.loop`)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from etverify.bounds import Interval, affine_inclusion, natural_inclusion, sub_jaxprs
from etverify.loop import ClosedLoop

# ================================================================ the model in z = (xt, xd, w)


class _Model:
    """Natural interval inclusions of the held-control flow ``z'``, ``gamma(xi)``, ``xi'`` (in
    coordinates ``z = [xt; xd; w]``), the static rule's threshold and ``L(R)``; for the
    second-order bound of ``|e|`` (:func:`etverify.certify._box._no_trigger`) ``xi''`` along the
    held-control flow and ``xi'`` at the event state itself."""

    def __init__(self, problem, reference):
        loop = ClosedLoop(problem, reference)
        self.loop = loop
        self.zdot = natural_inclusion(loop.flow_z)
        self.threshold = natural_inclusion(lambda s: loop.trigger.threshold(s))
        self.control = natural_inclusion(loop.control_z)
        self.xi_dot = natural_inclusion(loop.xi_rate_z)
        self.lipschitz = natural_inclusion(lambda R: problem.lipschitz(R))
        # xi'' = d/dt xi'(z(t), u) = (d xi'/dz) z' with u held.
        self.xi_accel = natural_inclusion(lambda z, u, mode: jax.jvp(
            lambda zz: loop.xi_rate_z(zz, u, mode), (z,), (loop.flow_z(z, u, mode),))[1])
        # The same under an additive disturbance: the nominal xi' = F(z, u) differentiated
        # along z' = F(z, u) + [E w; 0], with ``ew`` (n entries) the box of E w.
        n = problem.n
        self.xi_accel_disturbed = natural_inclusion(lambda z, u, mode, ew: jax.jvp(
            lambda zz: loop.xi_rate_z(zz, u, mode), (z,),
            (loop.flow_z(z, u, mode) + jnp.concatenate([ew, jnp.zeros(z.shape[0] - n,
                                                                      jnp.float64)]),))[1])
        # Taylor's formula needs xi' continuous along the flow (xi'' bounded): not where the
        # closed loop's rates hold a step (sign, a comparison, a select, rounding).
        self.smooth = _smooth(problem, reference, loop)
        affine_rate = affine_inclusion(_event_rate(loop))
        # xi' just after an event, u = gamma(xi(t_i)) of the same state: one affine form of
        # the whole closed loop, so that the controller's cancellation of the plant's terms
        # (flexible_joint: alpha(z) exactly) survives the enclosure, up to second order.
        self.xi_rate_event = lambda B, mode: affine_rate(Interval(
            jnp.concatenate([B.lower, jnp.atleast_1d(mode.lower)]),
            jnp.concatenate([B.upper, jnp.atleast_1d(mode.upper)])))
        # eqn:Vdot_neg's margin with a held control (PETC's period): one affine form over
        # [z; u; mode], so that dV/dxt and xt' keep their correlation within a box.
        affine_margin = affine_inclusion(_held_decrease_margin(problem, loop))
        self.decrease_held = lambda Z, U, mode: affine_margin(Interval(
            jnp.concatenate([Z.lower, U.lower, jnp.atleast_1d(mode.lower)]),
            jnp.concatenate([Z.upper, U.upper, jnp.atleast_1d(mode.upper)])))


def _held_decrease_margin(problem, loop):
    """``y = [z; u; mode] -> Vdot + (1 - sigma) alpha3(||xt||)`` with the control ``u`` held
    (eqn:Vdot_neg holds where it is ``<= 0``)."""
    n, m = problem.n, problem.m
    lyap, sigma = problem.lyapunov, float(problem.sigma)

    def margin(y):
        z, u, mode = y[:-1 - m], y[-1 - m:-1], y[-1]
        xt = z[:n]
        vdot = jnp.dot(jax.grad(lyap.V)(xt), loop.flow_z(z, u, mode)[:n])
        return vdot + (1.0 - sigma) * lyap.alpha3(jnp.sqrt(jnp.sum(xt * xt)))

    return margin


def _event_rate(loop):
    """``y = [z; mode] -> xi'`` with the control of the same state (certify's mode: a scalar)."""
    def rate(y):
        z, mode = y[:-1], y[-1]
        return loop.xi_rate_z(z, loop.control_z(z, mode), mode)

    return rate


# Primitives whose output jumps (or whose derivative does, for the jvp that xi'' takes):
# with any of them in xi', the second-order bound is not used.
_STEPS = frozenset({"sign", "floor", "ceil", "round", "select_n", "lt", "gt", "le", "ge",
                    "eq", "ne", "abs", "max", "min", "reduce_max", "reduce_min", "clamp",
                    "rem", "argmax", "argmin", "top_k", "cond", "while", "sort", "nextafter",
                    "is_finite"})


def _primitives(jaxpr) -> set:
    """Every primitive name in ``jaxpr`` and in the jaxprs its equations hold (closed, as
    pjit's and cond's, or open, as remat's)."""
    names = set()
    for eqn in jaxpr.eqns:
        names.add(eqn.primitive.name)
        for sub, _ in sub_jaxprs(eqn):
            names |= _primitives(sub)
    return names


def _smooth(problem, reference, loop) -> bool:
    """Whether the closed loop's ``xi'`` (with the control of the event state, and held) and
    its derivative along the flow are free of step primitives (:data:`_STEPS`)."""
    xd, w, mode = reference.initial(0.0)
    z = jnp.concatenate([jnp.zeros(problem.n), jnp.asarray(xd), jnp.asarray(w)])
    y = jnp.concatenate([z, jnp.atleast_1d(jnp.asarray(mode, jnp.float64))])
    u = jnp.zeros(problem.m)

    def accel(zz, uu, mm):
        return jax.jvp(lambda a: loop.xi_rate_z(a, uu, mm), (zz,),
                       (loop.flow_z(zz, uu, mm),))[1]

    try:
        names = (_primitives(jax.make_jaxpr(_event_rate(loop))(y).jaxpr)
                 | _primitives(jax.make_jaxpr(accel)(z, u, jnp.asarray(mode, jnp.float64))
                               .jaxpr))
    except Exception:  # noqa: BLE001 - a function that does not trace here: first order only
        return False
    return not (names & _STEPS)
