"""The perturbed closed loop as the engine integrates it (docs/perturbation.md): the state
``y = [x; xd; w; t]`` with a clock, a disturbance in the plant, noise on what the trigger and the
controller see, and a transmission delay between an event and the control update.

The nominal loop never comes here (``_make_model`` builds this model only for an active
:class:`~etverify.loop.Perturbation`), so its compiled program is unchanged.

What a step holds fixed (:class:`~etverify.loop._perturbation.StepSignals`, from the step's
start): the piecewise signals' values and their next jump, and the in-flight update. The
jump and the update's arrival are folded into the switching component of the event function
(like the input's switches), so the locator lands on them to ``event_tol``; at the landing
(:func:`land_perturbed`) the update arrives, the trigger is evaluated with the new values, and
the next step holds those.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from etverify.engine._config import _FAR


class PerturbedLane(NamedTuple):
    """A perturbed lane's own state: its signals' ``seeds`` (disturbance, noise), the update
    in flight (``pending``, arriving at ``t_arrival`` with ``u_pending``) and, for a searched
    perturbation (:attr:`~etverify.loop.Perturbation.searched`), the lane's own ``table``
    values (``w_table``, ``n_table``; empty otherwise) and ``delay``."""

    seeds: jnp.ndarray
    pending: jnp.ndarray
    t_arrival: jnp.ndarray
    u_pending: jnp.ndarray
    w_table: jnp.ndarray
    n_table: jnp.ndarray
    delay: jnp.ndarray


def initial_lane_state(problem, seeds, delay: float = 0.0) -> PerturbedLane:
    """``seeds``: the ``(2,)`` seeds, or for a searched perturbation the tuple ``(seeds,
    w_table, n_table, delay)`` of the lane's run-time values."""
    if isinstance(seeds, tuple):
        seeds, w_table, n_table, lane_delay = seeds
    else:
        w_table = n_table = jnp.zeros((0,), jnp.float64)
        lane_delay = delay
    return PerturbedLane(jnp.asarray(seeds, jnp.uint32), jnp.bool_(False),
                         jnp.asarray(_FAR, jnp.float64), jnp.zeros((problem.m,), jnp.float64),
                         jnp.asarray(w_table, jnp.float64), jnp.asarray(n_table, jnp.float64),
                         jnp.asarray(lane_delay, jnp.float64))


def perturbed_model(problem, reference, loop):
    """The engine's :class:`~etverify.engine._model._Model` of a perturbed ``loop``."""
    from etverify.engine._model import _Model

    n = problem.n
    lyap = problem.lyapunov
    sigma = float(problem.sigma)
    layout = loop.layout
    parts = layout.split_state
    delay = float(loop.perturbation.delay)

    def signals(lane):
        p = lane.pert
        return loop.step_signals(lane.y, p.seeds, p.pending, p.t_arrival,
                                 (p.w_table, p.n_table))

    def rhs(y, u, mode, started=None, xi_hold=None, L=None, side=None, held=None):
        return loop.perturbed_flow_y(y, u, mode, held)

    def measured(y, mode, held):
        return loop.measured_xi_y(y, mode, held)

    def components(y, mode, started, xi_hold, L, signs=None, held=None, fold=True):
        """``(h1, h2, s)`` on the measured ``xi``; ``h1 = -1`` while an update is in flight
        (the trigger waits for it); with ``fold``, ``s`` also reaches 0 at the held signals'
        next jump and at the update's arrival."""
        xi = measured(y, mode, held)
        h1, h2, s = loop.event_parts(xi, started, xi_hold, L, layout.trigger_state(y), _FAR)
        if delay > 0.0:
            h1 = jnp.where(held.pending, -jnp.ones_like(h1), h1)
        if reference.switch is None:
            sw = -jnp.ones_like(s)
        else:
            sw = reference.switch(parts(y)[2], mode)
        if fold:
            t = layout.time(y)
            sw = jnp.maximum(sw, t - held.boundary)
            if delay > 0.0:
                sw = jnp.maximum(sw, jnp.where(held.pending, t - held.t_arrival, -1.0))
        return jnp.stack([h1, h2, sw])

    gamma = iss_gain(problem, loop.perturbation)

    def decrease(y, y_dot):
        """``Vdot + (1 - sigma) alpha3(||xt||) - gamma(xt)``: the input-to-state decrease of
        docs/theory.md section 11 holds where it is ``<= 0`` (``gamma = 0`` without an
        additive disturbance: then the margin is the nominal one, an observation)."""
        x, xd, _ = parts(y)
        xt = x - xd
        xt_dot = y_dot[:n] - y_dot[n:2 * n]
        s = jnp.sqrt(jnp.sum(xt * xt))
        dV = jax.grad(lyap.V)(xt)
        return dV @ xt_dot + (1.0 - sigma) * lyap.alpha3(s) - gamma(dV)

    def next_mode(y, mode):
        if reference.next_mode is None:
            return mode
        return reference.next_mode(parts(y)[2], mode)

    def sample_check(y, mode, started, xi_hold, L):  # not a sampled rule
        return -jnp.ones(())

    return _Model(rhs, parts, loop.xi_y, components, sample_check, decrease, next_mode,
                  problem.lipschitz, reference.has_jumps, loop, False, None,
                  signals=signals, measured=measured)


def iss_gain(problem, perturbation):
    """``dV -> gamma = sum_j |(E^T dV)_j| w_max,j``, the most an additive disturbance
    ``E w`` with ``|w_j| <= w_max,j`` adds to ``Vdot`` at a point with gradient ``dV``
    (docs/theory.md section 11); 0 without one (``disturbed_plant``: no bound is known)."""
    dist = perturbation.disturbance
    if dist is None or not dist.active or problem.disturbed_plant is not None:
        return lambda dV: jnp.zeros((), jnp.float64)
    E = (np.eye(problem.n) if problem.disturbance_matrix is None
         else np.asarray(problem.disturbance_matrix, np.float64))
    w_max = jnp.asarray(dist.bound(), jnp.float64)
    Et = jnp.asarray(E.T)
    return lambda dV: jnp.sum(jnp.abs(Et @ dV) * w_max)


def land_perturbed(model, problem, config, lane, t_new, y_new, check_switch=True, force=False):
    """:func:`etverify.engine._lane._land` for a perturbed loop: at a located point, switch
    the input if due, let an update in flight arrive if due, then fire an event if the
    trigger (on the measured ``xi``) holds. At an event ``xi(t_i) + n(t_i)`` is held and
    ``gamma`` of it is sent: applied at once without delay, else ``delay`` later."""
    from etverify.engine._lane import _event

    loop = model.loop
    delay = float(loop.perturbation.delay)
    lane_delay = bool(loop.perturbation.lane_delay)
    p = lane.pert
    mode = lane.mode
    held = model.signals(lane._replace(y=y_new))  # the signals from this point on
    if check_switch and model.has_jumps:
        switch = model.components(y_new, mode, lane.started, lane.xi_hold, lane.L, held=held,
                                  fold=False)[2] >= 0.0
        mode = jnp.where(switch, model.next_mode(y_new, mode), mode)
        lane = lane._replace(mode=mode, jumps=lane.jumps + switch.astype(jnp.int32))
    clock = loop.layout.time(y_new)
    u_hold = lane.u_hold
    if delay > 0.0:
        arrive = p.pending & (clock >= p.t_arrival)
        u_hold = jnp.where(arrive, p.u_pending, u_hold)
        held = held._replace(pending=p.pending & ~arrive)
    comp = model.components(y_new, mode, lane.started, lane.xi_hold, lane.L, held=held,
                            fold=False)
    fire = (jnp.minimum(comp[0], comp[1]) >= 0.0) | force

    xi = model.measured(y_new, mode, held)
    s = jnp.sqrt(jnp.sum(xi[:problem.n] ** 2))
    record, L_next, write, counts = _event(model, problem, config, lane, t_new, y_new, mode,
                                           fire, s)
    u_new = problem.controller(xi)
    if delay > 0.0 and lane_delay:  # the lane's own delay in [0, delay]: 0 applies at once
        now, later = record & (p.delay <= 0.0), record & (p.delay > 0.0)
        pert = p._replace(pending=held.pending | later,
                          t_arrival=jnp.where(later, clock + p.delay, p.t_arrival),
                          u_pending=jnp.where(later, u_new, p.u_pending))
        u_hold = jnp.where(now, u_new, u_hold)
    elif delay > 0.0:
        pert = p._replace(pending=held.pending | record,
                          t_arrival=jnp.where(record, clock + delay, p.t_arrival),
                          u_pending=jnp.where(record, u_new, p.u_pending))
    else:
        pert = p
        u_hold = jnp.where(record, u_new, u_hold)
    lane = lane._replace(
        t=t_new,
        y=y_new,
        started=lane.started | record,
        xi_hold=jnp.where(record, xi, lane.xi_hold),
        u_hold=u_hold,
        L=jnp.where(record, L_next, lane.L),
        pert=pert,
        **counts,
    )
    return lane, write
