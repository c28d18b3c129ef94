"""An independent scipy simulation of the spring's event-triggered loop under a disturbance,
measurement noise and a transmission delay (docs/perturbation.md), to check the engine against.

Written from the loop's definition, not from the engine: the spring's plant and reference in
numpy, ``solve_ivp`` (DOP853) with a terminal event on ``min(h1, h2)``, and the trigger logic
here. From the problem it takes the controller ``gamma``, the claimed ``L(R)`` (both at events
only), the trigger's threshold slope (quadratic data: ``sigma alpha3(s) / beta(s) = c s``) and
the reference's initial state; from :class:`etverify.loop.Signal` the definition of a signal's
value (``Signal.value``, ``Signal.piece_value``).

The loop: the controller and the trigger see ``xi_m = [x - xd + n(t); xd; v]``; ``t_0`` is the
first time with ``||xt_m|| >= r``; later events where ``L_i^T |xi_m(t_i) - xi_m(t)| >=
c ||xt_m(t)||`` and ``||xt_m(t)|| >= r``; the control ``gamma(xi_m(t_i))`` reaches the plant
``Delta`` later, and no event fires while it is in flight. The integration is split at every
jump of a piecewise signal, of the quantized input (Case II) and at every arrival; at each such
instant the trigger is checked again.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

QUANTUM = 0.1


def _v(reference: str, t, phase):
    raw = -np.sin(t + phase)
    if reference == "case1":
        return raw
    return QUANTUM * np.round(raw / QUANTUM)


def _v_jumps(reference: str, phase, horizon):
    """Case II: the times in (0, horizon) where -sin(t + phase) crosses an odd multiple of
    0.05 (each found by brentq on a fine grid)."""
    if reference == "case1":
        return []
    grid = np.linspace(0.0, horizon, int(horizon * 2000) + 2)
    out = []
    for j in range(-10, 10):
        level = (j + 0.5) * QUANTUM
        g = -np.sin(grid + phase) - level
        for a, b, ga, gb in zip(grid[:-1], grid[1:], g[:-1], g[1:]):
            if ga == 0.0:
                out.append(a)
            elif ga * gb < 0:
                out.append(brentq(lambda t, c=level: -math.sin(t + phase) - c, a, b, xtol=1e-15))
    return sorted(t for t in out if 0.0 < t < horizon)


def _signal_breaks(signal, horizon):
    if signal is None or not signal.piecewise:
        return []
    k = np.arange(1, int(math.ceil(horizon / signal.dwell)) + 1)
    return [float(b) for b in k * signal.dwell if b < horizon]


def _signal(signal, dim, t, seed):
    if signal is None:
        return np.zeros(dim)
    if signal.kind == "sine":
        return np.asarray(signal.amplitude) * np.sin(signal.omega * t + signal.phase)
    if signal.kind == "constant":
        return np.asarray(signal.amplitude, np.float64)
    return np.asarray(signal.value(t, seed), np.float64)


def simulate_perturbed(problem, reference: str, x0, phase, perturbation, horizon=1.0,
                       seeds=(0, 0), max_events=4000, event_states: list | None = None):
    """Event times of one trajectory (list of floats); ``event_states``, when given, gets the
    true tracking error ``xt(t_i)`` at each event appended."""
    ref = problem.reference(reference)
    xd0, _, _ = ref.initial(jnp.float64(phase))
    r = float(problem.r)
    slope = float(problem.trigger_threshold(jnp.float64(1.0)))
    E = np.asarray(problem.disturbance_matrix, np.float64)
    dist, noise = perturbation.disturbance, perturbation.noise
    delay = float(perturbation.delay)
    w_seed, n_seed = seeds

    # A piecewise signal is constant between its breaks, so the segment's value is taken at
    # the segment's midpoint (no rounding question at the break itself).
    breaks = sorted(set(_signal_breaks(dist, horizon) + _signal_breaks(noise, horizon)
                        + _v_jumps(reference, phase, horizon)))

    held = {}  # a piecewise signal's value on a segment, by its midpoint (computed once)

    def _at(signal, dim, t, mid, seed, key):
        if signal is not None and signal.piecewise:
            if (key, mid) not in held:
                held[(key, mid)] = _signal(signal, dim, mid, seed)
            return held[(key, mid)]
        return _signal(signal, dim, t, seed)

    def w_of(t, mid):
        return _at(dist, E.shape[1], t, mid, w_seed, "w")

    def n_of(t, mid):
        return _at(noise, problem.n, t, mid, n_seed, "n")

    def measured(t, y, mid):
        xt = y[:2] - y[2:4] + n_of(t, mid)
        return np.concatenate([xt, y[2:4], [_v(reference, mid if reference == "case2" else t,
                                                phase)]])

    def rhs(t, y, u, mid):
        x1, x2, xd1, xd2 = y
        w = w_of(t, mid)
        dist_force = E @ w
        v = _v(reference, mid if reference == "case2" else t, phase)
        return [x2 + dist_force[0], -x2 - x1 ** 3 + u + dist_force[1], xd2, v]

    state = {"started": False, "hold": None, "L": None, "u": 0.0, "pending": False,
             "t_arr": math.inf, "u_next": 0.0}
    events = []

    def trigger_value(t, y, mid):
        xi = measured(t, y, mid)
        s = math.hypot(xi[0], xi[1])
        h2 = s - r
        if not state["started"]:
            return h2
        if state["pending"]:
            return -1.0
        h1 = float(np.dot(state["L"], np.abs(state["hold"] - xi))) - slope * s
        return min(h1, h2)

    def fire(t, y, mid):
        xi = measured(t, y, mid)
        s = math.hypot(xi[0], xi[1])
        L_here = np.asarray(problem.lipschitz(jnp.float64(s)), np.float64)
        state["L"] = L_here if not state["started"] else np.minimum(state["L"], L_here)
        state["started"] = True
        state["hold"] = xi
        u = float(np.asarray(problem.controller(jnp.asarray(xi)))[0])
        if delay > 0.0:
            state["pending"], state["t_arr"], state["u_next"] = True, t + delay, u
        else:
            state["u"] = u
        events.append(t)
        if event_states is not None:
            event_states.append(np.asarray(y[:2] - y[2:4], np.float64))

    t = 0.0
    y = np.array([x0[0], x0[1], float(xd0[0]), float(xd0[1])])
    while t < horizon and len(events) < max_events:
        nxt = min([b for b in breaks if b > t] + [horizon, state["t_arr"]])
        mid = 0.5 * (t + nxt)
        if state["pending"] and t >= state["t_arr"]:
            state["pending"], state["t_arr"], state["u"] = False, math.inf, state["u_next"]
            nxt = min([b for b in breaks if b > t] + [horizon])
            mid = 0.5 * (t + nxt)
        if trigger_value(t, y, mid) >= 0.0:
            fire(t, y, mid)
            continue  # re-plan the segment (an arrival may now be due)

        def event(tt, yy, u, mid):  # solve_ivp passes rhs's args to events too
            return trigger_value(tt, yy, mid)
        event.terminal = True
        event.direction = 1.0
        sol = solve_ivp(rhs, (t, nxt), y, method="DOP853", rtol=1e-12, atol=1e-13,
                        max_step=1e-4, events=event, args=(state["u"], mid))
        if sol.t_events[0].size:
            t = float(sol.t_events[0][0])
            y = sol.y_events[0][0]
            fire(t, y, mid)
        else:
            t, y = nxt, sol.y[:, -1]
    return events
