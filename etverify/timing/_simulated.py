"""Simulated events against a timing map: the engine's event times, the event states by an
independent replay, and the map's claims checked on each event (the soundness check of
docs/timing_map.md, also the figure's overlay).

The engine (:func:`etverify.engine.simulate`) locates the events; it does not return the
states there. :func:`replay` integrates the held-control loop (eqn:xt_trig) on its own fixed
RK4 grid of step ``h``, splitting the step at each of the engine's event times and updating the
control there, and records ``xt(t_i)`` and the first grid time after ``t_i`` with
``||xt|| < r`` (sampled at the grid: a dip between grid points is missed, which only makes the
check of ``T_upper`` stricter).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from etverify.engine import EngineConfig, rk4_step, simulate
from etverify.loop import ClosedLoop, event_L


class Replay(NamedTuple):
    """Per trajectory: ``xt`` at each event (``(B, E, n)``, NaN past the events),
    ``ball``: the first grid time after ``t_i`` (before ``t_(i+1)``) with ``||xt|| < r``
    (inf: none), ``crowded``: two events within one replay step (the replay is then not
    trusted for that trajectory)."""

    xt: np.ndarray
    ball: np.ndarray
    crowded: np.ndarray
    synced: np.ndarray  # (B, E): the replay is a trajectory of the loop up to this event


def replay(problem, reference, x0s, phases, event_times, t_end: float, h: float = 2e-4,
           policy: str = "adaptive", tol: float = 1e-7) -> Replay:
    """Event states of trajectories whose event times the engine found (see the module
    docstring). References with jumps of ``v`` are not replayed (``ValueError``).

    The replay follows the engine's event times, not its own trigger: where the two
    integrations part (a trajectory that grazes the r-sphere for seconds is sensitive, and
    the engine's RK4 step is 5x coarser), the replayed state is no longer a trajectory of the
    loop. So the replay evaluates the event function of eqn:trig_con on its own state
    (``g = min(h1, h2)``, ``L_i`` by ``policy``): ``synced`` is false from the first event
    where ``g < -tol (1 + threshold)`` (no event there for the replayed state) or the first
    grid point between events where ``g > tol (1 + threshold)`` (an event the engine did not
    have)."""
    if reference.has_jumps:
        raise ValueError("replay: references with jumps of v are not supported")
    loop = ClosedLoop(problem, reference)
    n, m = problem.n, problem.m
    E = event_times.shape[1]
    steps = int(math.ceil(t_end / h))
    r = float(problem.r)

    def lane(x0, phase, times):
        xd0, w0, mode = reference.initial(phase)
        y0 = loop.initial_y(x0, xd0, w0)
        times = jnp.where(jnp.isnan(times), jnp.inf, times)

        def flow(u):
            return lambda y: loop.flow_y(y, u, mode)

        def g_of(xi, xi_hold, L):
            sn = jnp.sqrt(jnp.sum(xi[:n] ** 2))
            h1 = loop.trigger.value(sn, xi_hold - xi, L, jnp.zeros((0,)))
            thr = loop.trigger.threshold(jnp.maximum(sn, r))
            return jnp.minimum(h1, sn - r), tol * (1.0 + jnp.abs(thr))

        def body(carry, k):
            y, ptr, u, xt_buf, ball, crowded, xi_hold, L, ok, ok_buf = carry
            ta, tb = k * h, (k + 1) * h
            te = jnp.where(ptr + 1 < E, times[jnp.minimum(ptr + 1, E - 1)], jnp.inf)
            hit = (te >= ta) & (te < tb)
            y1 = rk4_step(flow(u), y, jnp.where(hit, te - ta, h))
            xi = loop.xi_y(y1, mode)
            u1 = jnp.where(hit, problem.controller(xi), u)
            g_ev, tol_ev = g_of(xi, xi_hold, L)
            ok = ok & ~(hit & (ptr >= 0) & (g_ev < -tol_ev))
            s_ev = jnp.sqrt(jnp.sum(xi[:n] ** 2))
            L_here = problem.lipschitz(jnp.maximum(s_ev, r))
            L1 = jnp.where(hit, event_L(policy, ptr >= 0, L, L_here), L)
            xi_hold = jnp.where(hit, xi, xi_hold)
            ptr1 = jnp.where(hit, ptr + 1, ptr)
            slot = jnp.clip(ptr1, 0, E - 1)
            # a conditional value at one slot (in place), not a select of the whole buffer
            xt_buf = xt_buf.at[slot].set(jnp.where(hit, xi[:n], xt_buf[slot]))
            y2 = rk4_step(flow(u1), y1, jnp.where(hit, tb - te, 0.0))
            nxt = jnp.where(ptr1 + 1 < E, times[jnp.minimum(ptr1 + 1, E - 1)], jnp.inf)
            crowded = crowded | (hit & (nxt < tb))
            xi2 = loop.xi_y(y2, mode)
            s = jnp.sqrt(jnp.sum(xi2[:n] ** 2))
            first = (ptr1 >= 0) & (s < r) & jnp.isinf(ball[slot])
            ball = ball.at[slot].set(jnp.where(first, tb, ball[slot]))
            ok_buf = ok_buf.at[slot].set(jnp.where(hit, ok, ok_buf[slot]))
            g2, tol2 = g_of(xi2, xi_hold, L1)
            nxt_t = jnp.where(ptr1 + 1 < E, times[jnp.minimum(ptr1 + 1, E - 1)], jnp.inf)
            # between events (not at a grid point that is itself an event time)
            ok = ok & ~((ptr1 >= 0) & (g2 > tol2) & (nxt_t > tb))
            return (y2, ptr1, u1, xt_buf, ball, crowded, xi_hold, L1, ok, ok_buf), None

        dim = problem.xi_dim
        init = (y0, jnp.int32(-1), jnp.zeros(m), jnp.full((E, n), jnp.nan), jnp.full(E, jnp.inf),
                jnp.bool_(False), jnp.zeros(dim), jnp.zeros(dim), jnp.bool_(True),
                jnp.zeros(E, bool))
        out, _ = jax.lax.scan(body, init, jnp.arange(steps))
        return out[3], out[4], out[5], out[9]

    fn = jax.jit(jax.vmap(lane))
    out = fn(jnp.asarray(x0s, jnp.float64), jnp.asarray(phases, jnp.float64),
             jnp.asarray(event_times, jnp.float64))
    return Replay(*(np.asarray(a) for a in out))


def primary_cells(cells, xt: np.ndarray, t: np.ndarray) -> np.ndarray:
    """For points ``(xt, t)`` (rows), the index of one cell containing each (-1: none)."""
    n = xt.shape[1]
    p = cells.x_edges.shape[1] - 1
    idx = [np.clip(np.searchsorted(cells.x_edges[j], xt[:, j], side="right") - 1, 0, p - 1)
           for j in range(n)]
    b = np.ravel_multi_index(tuple(idx), (p,) * n)
    first, mb = cells.box_first[b], cells.box_m[b]
    t_lo, t_hi = cells.t_range
    span = max(t_hi - t_lo, 1e-300)
    j = np.clip(np.floor((t - t_lo) / span * mb), 0, np.maximum(mb - 1, 0)).astype(np.int64)
    c = np.where(first >= 0, first + j, -1)
    # The float formula may land one cell off a grid line: step to the neighbour.
    for _ in range(2):
        ok = c >= 0
        cc = np.where(ok, c, 0)
        below = ok & (t < cells.time_lo[cc]) & (j > 0)
        above = ok & (t > cells.time_hi[cc]) & (j < mb - 1)
        j = j - below + above
        c = np.where(first >= 0, first + j, -1)
    cc = np.where(c >= 0, c, 0)
    inside = (c >= 0) & (t >= cells.time_lo[cc]) & (t <= cells.time_hi[cc])
    inside &= np.all((xt >= cells.xt_lo[cc]) & (xt <= cells.xt_hi[cc]), axis=1)
    return np.where(inside, c, -1)


class Check(NamedTuple):
    """Counts of the soundness check (docs/timing_map.md)."""

    trajectories: int
    events: int
    uncovered: int
    below_T_lower: int
    above_T_event: int
    above_T_upper: int
    next_checked: int
    next_missed: int
    crowded: int
    desynced: int  # events t_i <= horizon not checked: the replay parted from the engine
    gaps: np.ndarray  # per checked event: (||xt||, reference time, gap or nan, cell)

    @property
    def violations(self) -> int:
        return (self.uncovered + self.below_T_lower + self.above_T_event + self.above_T_upper
                + self.next_missed)


def check_map(m, problem, reference, x0s, phases, *, h: float = 2e-4,
              tol: float = 1e-9) -> Check:
    """Simulate from ``x0s``, ``phases`` (events over the map's horizon plus its cap) and
    check every event ``t_i <= horizon`` against the primary cell containing its state:
    ``T_lower <= gap <= T_event``, ``min(gap, ball entry) <= T_upper`` and the next event's
    cell in ``next`` (when ``t_(i+1) <= horizon``). ``tol``: the engine's event location
    (``event_tol = 1e-10``) and the replay's rounding."""
    region = m.region
    t_end = region.horizon + m.cap
    ro = simulate(problem, reference, x0s, phases,
                  EngineConfig(horizon=t_end, L_policy=m.policy))
    times = ro.event_times[:, :max(1, int(ro.n_events.max()) + 1)]
    rep = replay(problem, reference, x0s, phases, times, t_end, h, policy=m.policy)
    B, E = times.shape
    ti = times
    tn = np.concatenate([times[:, 1:], np.full((B, 1), np.nan)], 1)
    synced_next = np.concatenate([rep.synced[:, 1:], np.ones((B, 1), bool)], 1)
    considered = np.isfinite(ti) & (ti <= region.horizon)
    valid = considered & ~rep.crowded[:, None] & rep.synced & synced_next
    valid &= ~(ro.overflow | ro.diverged | ro.truncated)[:, None]
    bi, ei = np.nonzero(valid)
    theta = phases[bi] + ti[bi, ei]
    xt = rep.xt[bi, ei]
    cell = primary_cells(m.cells, xt, theta)
    cov = cell >= 0
    c = np.where(cov, cell, 0)
    has_next = np.isfinite(tn[bi, ei])
    gap = np.where(has_next, tn[bi, ei] - ti[bi, ei], np.inf)
    seen = np.where(has_next, gap, ro.t_end[bi] - ti[bi, ei])  # gap >= seen
    below = cov & has_next & (gap < m.T_lower[c] - tol)
    above_ev = cov & (seen > m.T_event[c] + tol)
    first = np.minimum(gap, rep.ball[bi, ei] - ti[bi, ei])
    first_seen = np.where(np.isfinite(first), first, seen)
    above_up = cov & (first_seen > m.T_upper[c] + tol)
    # next: the next event's cell must be listed
    nxt_ok = cov & has_next & (tn[bi, ei] <= region.horizon)
    nxt_ok &= np.array([m.next[k] is not None for k in c], bool) if len(c) else nxt_ok
    missed = 0
    if nxt_ok.any():
        k = np.flatnonzero(nxt_ok)
        xt_n = rep.xt[bi[k], ei[k] + 1]
        cell_n = primary_cells(m.cells, xt_n, phases[bi[k]] + tn[bi[k], ei[k]])
        missed = int(sum(1 for a, b in zip(c[k], cell_n) if b < 0 or not np.isin(b, m.next[a])))
    s = np.linalg.norm(xt, axis=1)
    return Check(trajectories=int(B), events=int(len(bi)), uncovered=int((~cov).sum()),
                 below_T_lower=int(below.sum()), above_T_event=int(above_ev.sum()),
                 above_T_upper=int(above_up.sum()), next_checked=int(nxt_ok.sum()),
                 next_missed=missed, crowded=int(rep.crowded.sum()),
                 desynced=int((considered & ~valid).sum()),
                 gaps=np.stack([s, theta, np.where(has_next, gap, np.nan), cell], 1))
