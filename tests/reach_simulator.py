"""An independent simulator of the event-triggered loop for checking reach tubes: fixed RK4
steps of the plant alone, the reference read in closed form from ``reference.initial(phi + t)``
at every point, its own event logic (eqn:trig_con checked at each step end, located by
bisection), and per-window summaries of every trajectory (nothing of the engine or of
``etverify.loop`` is used).

Semantics (docs/theory.md section 1): ``u = 0`` before ``t_0`` (first ``t`` with
``||xt|| >= r``); an event when ``L_i^T |xi(t_i) - xi| >= sigma alpha3 / beta`` and
``||xt|| >= r``; ``L_0 = L(||xt(t_0)||)``, adaptive ``L_i = min(L_{i-1}, L(||xt(t_i)||))``.
At most one event per step (steps are shorter than the loop's inter-event times); an event
window shorter than a step can be missed.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

BISECTIONS = 16


def _reference_at(reference, n, theta):
    xd, w, mode = reference.initial(theta)
    v = reference.exo_output(w, mode)
    return xd, w, v


def simulate_windows(problem, reference, x0s, phases, *, horizon, window, step=1e-3,
                     policy="adaptive", chunk=1024):
    """Per trajectory and window ``k`` (``[k window, (k + 1) window]``): the largest
    ``||xt||`` and the box of ``xt`` over the step points in the window, the box of the event
    states ``z = [xt; xd; w]`` at events in it (NaN where none), the event count, and the
    first step point with ``||xt|| < r`` (NaN if none). Returns a dict of numpy arrays."""
    per_window = int(round(window / step))
    assert abs(per_window * step - window) < 1e-12, "window must be a multiple of step"
    windows = int(round(horizon / window))
    fn = _compiled(problem, reference, float(step), per_window, windows, policy)
    x0s = np.asarray(x0s, np.float64)
    phases = np.asarray(phases, np.float64)
    outs = []
    for a in range(0, len(x0s), chunk):
        outs.append(jax.device_get(fn(jnp.asarray(x0s[a:a + chunk]),
                                      jnp.asarray(phases[a:a + chunk]))))
    return {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}


@functools.cache
def _compiled(problem, reference, step, per_window, windows, policy):
    n = problem.n
    r = float(problem.r)

    def rk4(x, u, h):
        f = problem.plant
        k1 = f(x, u)
        k2 = f(x + 0.5 * h * k1, u)
        k3 = f(x + 0.5 * h * k2, u)
        k4 = f(x + h * k3, u)
        return x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)

    def xi_at(x, phi, t):
        xd, w, v = _reference_at(reference, n, phi + t)
        return jnp.concatenate([x - xd, xd, v]), jnp.concatenate([x - xd, xd, w])

    def fire_value(x, phi, t, hold, L, started):
        xi, _ = xi_at(x, phi, t)
        s = jnp.sqrt(jnp.sum(xi[:n] ** 2))
        h2 = s - r
        h1 = jnp.sum(L * jnp.abs(hold - xi)) - problem.trigger_threshold(jnp.maximum(s, r))
        return jnp.where(started, jnp.minimum(h1, h2), h2)

    def event(x, phi, t, L, started):
        xi, z = xi_at(x, phi, t)
        s = jnp.sqrt(jnp.sum(xi[:n] ** 2))
        L_here = problem.lipschitz(s)
        kept = jnp.minimum(L, L_here) if policy == "adaptive" else L
        L_new = jnp.where(started, kept, L_here)
        return xi, problem.controller(xi), L_new, z

    def one(x0, phi):
        xi0, z0 = xi_at(x0, phi, 0.0)
        s0 = jnp.sqrt(jnp.sum(xi0[:n] ** 2))
        start0 = s0 >= r
        m = problem.m
        hold, u, L, _ = event(x0, phi, 0.0, jnp.full(xi0.shape, jnp.inf), False)
        hold = jnp.where(start0, hold, xi0)
        u = jnp.where(start0, u, jnp.zeros(m))
        carry0 = (x0, u, hold, L, start0, jnp.nan * jnp.ones(()))
        ev0 = jnp.where(start0, z0, jnp.nan)

        def one_step(carry, k):
            x, u, hold, L, started, t_entry = carry
            t = k * step
            x_end = rk4(x, u, step)
            c_end = fire_value(x_end, phi, t + step, hold, L, started)

            def locate(_):
                def bis(_, ab):
                    a, b = ab
                    mid = 0.5 * (a + b)
                    hit = fire_value(rk4(x, u, mid), phi, t + mid, hold, L, started) >= 0
                    return jnp.where(hit, a, mid), jnp.where(hit, mid, b)
                _, b = jax.lax.fori_loop(0, BISECTIONS, bis, (0.0, step))
                return b

            s_ev = jnp.where(c_end >= 0, locate(None), step)
            x_ev = rk4(x, u, s_ev)
            hold_n, u_n, L_n, z_ev = event(x_ev, phi, t + s_ev, L, started)
            fired = c_end >= 0
            x_after = rk4(x_ev, u_n, step - s_ev)
            x_new = jnp.where(fired, x_after, x_end)
            carry_new = (x_new, jnp.where(fired, u_n, u), jnp.where(fired, hold_n, hold),
                         jnp.where(fired, L_n, L), started | fired, t_entry)
            xt = x_new - _reference_at(reference, n, phi + t + step)[0]
            s = jnp.sqrt(jnp.sum(xt ** 2))
            t_entry = carry_new[-1]
            t_entry = jnp.where(jnp.isnan(t_entry) & (s < r), t + step, t_entry)
            carry_new = carry_new[:-1] + (t_entry,)
            return carry_new, (xt, s, jnp.where(fired, z_ev, jnp.nan), fired)

        def one_window(carry, kw):
            ks = kw * per_window + jnp.arange(per_window)
            carry, (xt, s, zev, fired) = jax.lax.scan(one_step, carry, ks)
            return carry, (jnp.max(s), jnp.min(xt, 0), jnp.max(xt, 0), jnp.nanmin(zev, 0),
                           jnp.nanmax(zev, 0), jnp.sum(fired))

        t_entry0 = jnp.where(s0 < r, 0.0, jnp.nan)
        carry0 = carry0[:-1] + (t_entry0,)
        carry, (smax, xlo, xhi, zlo, zhi, count) = jax.lax.scan(one_window, carry0,
                                                              jnp.arange(windows))
        # the point t = 0 and an event there belong to the first window
        smax = smax.at[0].max(s0)
        xlo = xlo.at[0].min(xi0[:n])
        xhi = xhi.at[0].max(xi0[:n])
        zlo = zlo.at[0].set(jnp.fmin(zlo[0], ev0))
        zhi = zhi.at[0].set(jnp.fmax(zhi[0], ev0))
        count = count.at[0].add(start0.astype(count.dtype))
        return dict(xt_norm_max=smax, xt_lo=xlo, xt_hi=xhi, event_lo=zlo, event_hi=zhi,
                    events=count, t_entry=carry[-1], x0=x0, phase=phi)

    return jax.jit(jax.vmap(one))


def check_against(tube, sims, t_end, tol=0.0):
    """Counts of simulated quantities outside ``tube`` (windows aligned with the simulator's):
    step points outside the box or above the norm bound, event states outside the window's
    event box (or in a window the tube says has no event), entry times after ``t_entry``."""
    W = len(tube.t_lo)
    s = sims
    out_norm = s["xt_norm_max"][:, :W] > tube.xt_norm_hi[None, :] * (1 + tol)
    out_box = np.any((s["xt_lo"][:, :W] < tube.xt_lo[None])
                     | (s["xt_hi"][:, :W] > tube.xt_hi[None]), -1)
    has = s["events"][:, :W] > 0
    ev_lo = np.where(np.isnan(tube.event_lo), np.inf, tube.event_lo)[None]
    ev_hi = np.where(np.isnan(tube.event_hi), -np.inf, tube.event_hi)[None]
    out_ev = has & np.any((s["event_lo"][:, :W] < ev_lo) | (s["event_hi"][:, :W] > ev_hi), -1)
    entry = s["t_entry"]
    late = ~np.isnan(entry) & (entry > tube.t_entry)
    never = np.isnan(entry) & (tube.t_entry <= t_end)
    return dict(norm=int(out_norm.sum()), box=int(out_box.sum()), event=int(out_ev.sum()),
                late_entry=int(late.sum()), never_entered=int(never.sum()))
