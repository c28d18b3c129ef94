"""The fast/slow schedule of the batch's loop: plain steps for every lane that can, the full body
on a compacted set of lanes.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from etverify.engine._config import DONE, STEP, EngineConfig, _Lane, _Write
from etverify.engine._events import _event_value
from etverify.engine._integrators import rk4_step
from etverify.engine._lane import _computed_once, _norm_xt, _select
from etverify.engine._model import _Model
from etverify.problem import Problem

_FAST_PATH = True

# Sizes of the fast/slow split (per device; see _rollout_batch).
_SLOW_SLOTS = 128  # lanes the slow path handles at once
_SLOW_ITERATIONS = 5  # full loop iterations per slow round: a hit, ~2 trials, a restart
_FAST_STEPS = 8  # most fast steps per round

# The lane fields that a plain step changes (the fast path's loop state).
_FAST_FIELDS = ("t", "y", "k1", "comp0", "dcomp0", "status", "n_steps", "n_iter", "xt_max_after",
                "t_xt_max_after", "decrease_max", "t_decrease_max", "blocked")


def _surely_quiet(comp0, dcomp0, comp1, dcomp1, tau, side=None):
    """True where no candidate point of :func:`_hermite_suspect` can have ``c >= 0``.

    On ``[0, 1]`` a cubic lies below its Bernstein control points ``c0, c0 + m0/3, c1 - m1/3,
    c1`` (``m = tau * d``), so ``max(min(B_h1, B_h2), B_s) < 0`` for the largest control
    points ``B`` of each component's interpolant means the probe test would find nothing, and
    since ``c1`` is a control point, that the step has no hit either. The slack (1e-12 of the
    coefficients' size, ~100 times their rounding error) keeps this conservative in floating
    point: a doubtful step is left to the full loop body, which decides as before. ``side``
    (rules with state, :func:`etverify.engine._events._hermite_suspect`): also none where
    ``-side h2`` can reach 0 (a grazing pass through the r-sphere).
    """
    m0, m1 = tau * dcomp0, tau * dcomp1
    slack = 1e-12 * (jnp.abs(comp0) + jnp.abs(comp1) + jnp.abs(m0) + jnp.abs(m1))
    top = jnp.maximum(jnp.maximum(comp0, comp1), jnp.maximum(comp0 + m0 / 3.0, comp1 - m1 / 3.0))
    quiet = jnp.maximum(jnp.minimum(top[0] + slack[0], top[1] + slack[1]),
                        top[2] + slack[2]) < 0.0
    if side is not None:
        low = jnp.minimum(jnp.minimum(comp0[1], comp1[1]),
                          jnp.minimum(comp0[1] + m0[1] / 3.0, comp1[1] - m1[1] / 3.0))
        graze = jnp.where(side > 0, -low, jnp.where(side < 0, top[1], -1.0)) + slack[1]
        quiet = quiet & (graze < 0.0)
    return quiet


def _fast_step(model: _Model, problem: Problem, config: EngineConfig, horizon, period, cap,
               lane: _Lane):
    """One plain step of a lane, exactly as :func:`_lane_body` takes it, if it is plain.

    A step is plain if the lane is at a STEP (and not blocked), the step hits nothing and is
    surely quiet (:func:`_surely_quiet`), stays finite and within the divergence bound, stays
    below the iteration cap, and does not enter the r-
    or r1-ball for the first time (which happens once per trajectory: left to the full body
    so that the entry statistics need no work here). A plain step's other effects in
    :func:`_lane_body` (the REFINE bracket's ``width_ref``/``stall`` and the last trial point)
    are overwritten before they are read. A lane whose step is not plain stays where it is,
    ``blocked``, for the full body to take that step.
    """
    h = float(config.step)

    signs = None if model.kink_signs is None else model.kink_signs(
        lane.y, lane.mode, lane.started, lane.xi_hold, lane.L)
    side = None if signs is None else signs[1]
    held = {} if model.signals is None else {"held": model.signals(lane)}

    def rhs(y):
        return model.rhs(y, lane.u_hold, lane.mode, lane.started, lane.xi_hold, lane.L, side,
                         **held)

    def comps(y):
        return model.components(y, lane.mode, lane.started, lane.xi_hold, lane.L, signs, **held)

    tau = jnp.minimum(h, horizon - lane.t)
    eligible = (lane.status == STEP) & ~lane.blocked & (lane.n_iter < cap)
    y_try = rk4_step(rhs, lane.y, tau, lane.k1)
    f_try = rhs(y_try)
    comp1, dcomp1 = jax.jvp(comps, (y_try,), (f_try,))
    if config.interpolant_check:
        quiet = _surely_quiet(lane.comp0, lane.dcomp0, comp1, dcomp1, tau,
                              None if signs is None else signs[1])
    else:
        quiet = _event_value(comp1) < 0.0
    sane = jnp.sqrt(jnp.sum(y_try ** 2)) <= config.divergence_bound  # False for NaN
    s_new = _norm_xt(model, y_try)
    entry = (~lane.entered & (s_new < problem.r)) | (~lane.entered_r1 & (s_new < problem.r1))
    ok = _computed_once(eligible & quiet & sane & ~entry)

    # The statistics of an accepted plain step, as in _lane_body (_record_entry without an
    # entry, and the decrease margin).
    t_new = lane.t + tau
    new_xt_max = lane.entered & (s_new > lane.xt_max_after)
    margin = model.decrease(y_try, f_try)
    new_max = lane.started & (comp1[1] >= 0.0) & (margin > lane.decrease_max)
    moved = lane._replace(
        t=t_new, y=y_try, k1=f_try, comp0=comp1, dcomp0=dcomp1,
        status=jnp.where(t_new >= horizon, jnp.int32(DONE), jnp.int32(STEP)),
        n_steps=lane.n_steps + 1, n_iter=lane.n_iter + 1,
        xt_max_after=jnp.where(lane.entered, jnp.maximum(lane.xt_max_after, s_new),
                               lane.xt_max_after),
        t_xt_max_after=jnp.where(new_xt_max, t_new, lane.t_xt_max_after),
        decrease_max=jnp.where(new_max, margin, lane.decrease_max),
        t_decrease_max=jnp.where(new_max, t_new, lane.t_decrease_max))
    lane = _select(ok, moved, lane)
    return lane._replace(blocked=lane.blocked | (eligible & ~ok)), ok


def _fast_phase(step, lanes: _Lane, active_of, max_steps: int, enough: int):
    """Plain steps (:func:`_fast_step`) for every lane that can take them, until ``enough``
    lanes wait for the slow path, no lane can step, or ``max_steps`` steps."""

    def body(carry):
        i, _, state = carry
        lane = lanes._replace(**dict(zip(_FAST_FIELDS, state)))
        lane, ok = step(lane)
        waiting = active_of(lane) & ((lane.status != STEP) | lane.blocked)
        go = (jnp.sum(waiting.astype(jnp.int32)) < enough) & jnp.any(ok)
        return i + 1, go, tuple(getattr(lane, f) for f in _FAST_FIELDS)

    init = (jnp.int32(0), jnp.bool_(True), tuple(getattr(lanes, f) for f in _FAST_FIELDS))
    _, _, state = jax.lax.while_loop(lambda c: c[1] & (c[0] < max_steps), body, init)
    return lanes._replace(**dict(zip(_FAST_FIELDS, state)))


def _slow_phase(body_lane, body_lane_unprobed, lanes: _Lane, events, active_of, slots: int,
                iterations: int):
    """The full loop body (:func:`_lane_body`) for up to ``slots`` lanes that need it (not at
    a STEP, or blocked by the fast path), ``iterations`` times, gathered into a small batch so
    that its cost is not paid by every lane.

    Only the first iteration can meet a STEP: a blocked lane's step is taken there, and a lane
    that comes back to a STEP later (after a restart) is no longer blocked, so it waits for
    the fast path. The later iterations therefore use ``body_lane_unprobed``, the body without
    the Hermite probe test, which only a STEP reads.
    """
    batch = lanes.t.shape[0]
    needs = lambda lane: active_of(lane) & ((lane.status != STEP) | lane.blocked)  # noqa: E731
    (rows,) = jnp.nonzero(needs(lanes), size=slots, fill_value=batch)
    used = rows < batch
    sub = jax.tree.map(lambda a: a[jnp.minimum(rows, batch - 1)], lanes)

    def iterate(body):
        def run(sub, events):
            active = used & needs(sub)
            new, write = body(sub)
            new = new._replace(blocked=jnp.zeros_like(sub.blocked))
            sub = _select(active, new, sub)
            events = _apply_event_writes(events, rows, write, write.event & active)
            return sub, events
        return run

    sub, events = iterate(body_lane)(sub, events)
    later = iterate(body_lane_unprobed)
    sub, events = jax.lax.fori_loop(0, iterations - 1, lambda _, c: later(*c), (sub, events))
    lanes = jax.tree.map(lambda a, b: a.at[rows].set(b, mode="drop"), lanes, sub)
    return lanes, events


def _apply_event_writes(events, rows, write: _Write, mask):
    """Write the recorded events; ``rows`` past the batch (unused slow-path slots) are
    dropped, so that they cannot overwrite a real row's write."""
    max_events = events.shape[1]
    idx = jnp.clip(write.event_index, 0, max_events - 1)
    ok = mask & (write.event_index < max_events)
    old = events[jnp.minimum(rows, events.shape[0] - 1), idx]
    return events.at[rows, idx].set(jnp.where(ok, write.event_t, old), mode="drop")


def _empty_traces(batch: int, length: int):
    if length <= 0:
        return ()
    nan = jnp.full((batch, length), jnp.nan)
    return (nan, nan, nan, nan, jnp.zeros((batch, length), jnp.int8))


def _apply_trace_writes(traces, rows, write: _Write, mask):
    if not traces:
        return traces
    length = traces[0].shape[1]
    idx = jnp.clip(write.point_index, 0, length - 1)
    ok = mask & (write.point_index < length)
    values = (write.t, write.xt, write.lhs, write.rhs, write.is_event.astype(jnp.int8))
    return tuple(buf.at[rows, idx].set(jnp.where(ok, val, buf[rows, idx]))
                 for buf, val in zip(traces, values))
