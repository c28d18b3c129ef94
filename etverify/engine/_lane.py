"""One lane's loop body: STEP, REFINE, PROBE and RESTART of one trajectory (the engine's module
docstring describes them).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from etverify.engine._config import DONE, PROBE, REFINE, RESTART, STEP, EngineConfig, _Lane, _Write
from etverify.engine._events import _event_rate, _event_value, _hermite_root, _hermite_suspect
from etverify.engine._integrators import rk4_step
from etverify.engine._model import _Model
from etverify.loop import event_L
from etverify.problem import Problem, Reference


def _lane_init(model: _Model, problem: Problem, reference: Reference, config: EngineConfig,
               x0, phase, seeds=None):
    xd0, w0, mode0 = reference.initial(phase)
    y0 = model.loop.initial_y(x0, xd0, w0)
    dim_xi = problem.xi_dim
    zero = jnp.zeros((), jnp.float64)
    lane = _Lane(
        t=zero, y=y0, mode=jnp.asarray(mode0, jnp.float64), status=jnp.int32(STEP),
        started=jnp.bool_(False), xi_hold=jnp.zeros((dim_xi,)), u_hold=jnp.zeros((problem.m,)),
        L=jnp.zeros((dim_xi,)), lo=zero, hi=zero, c_lo=zero, c_hi=zero, side=jnp.int32(0),
        width_ref=zero, stall=jnp.int32(0), k1=jnp.zeros_like(y0), comp0=jnp.zeros((3,)),
        dcomp0=jnp.zeros((3,)), tau_last=zero, c_last=zero, d_last=zero,
        y_hi=y0, y_full=y0, tau_full=zero, tau_probe=zero, tau_probe2=zero,
        n_events=jnp.int32(0), last_event=jnp.asarray(-jnp.inf), min_gap=jnp.asarray(jnp.inf),
        min_gap_index=jnp.int32(-1), entered=jnp.bool_(False), t_entry=jnp.asarray(jnp.nan),
        entered_r1=jnp.bool_(False), t_entry_r1=jnp.asarray(jnp.nan),
        events_before_entry=jnp.int32(0), xt_max_after=jnp.asarray(-jnp.inf),
        t_xt_max_after=jnp.asarray(jnp.nan), xt_at_t0=jnp.asarray(jnp.nan),
        decrease_max=jnp.asarray(-jnp.inf), t_decrease_max=jnp.asarray(jnp.nan),
        overflow=jnp.bool_(False), diverged=jnp.bool_(False), n_steps=jnp.int32(0),
        n_iter=jnp.int32(0), n_probes=jnp.int32(0), jumps=jnp.int32(0),
        blocked=jnp.bool_(False), n_samples=jnp.int32(0), covered=jnp.bool_(False),
        decrease_max_exit=jnp.asarray(-jnp.inf),
    )
    if model.signals is not None:  # a perturbed loop: its signals' seeds, no update in flight
        from etverify.engine._perturbed import initial_lane_state

        lane = lane._replace(pert=initial_lane_state(problem, seeds,
                                                     float(model.loop.perturbation.delay)))
    # The initial point may already satisfy ||xt|| >= r: then t_0 = 0.
    s0 = _norm_xt(model, y0)
    lane = _record_entry(lane, problem, zero, s0, zero, s0)
    lane, write = _land(model, problem, config, lane, zero, y0, check_switch=False,
                        force=config.sampling_period is not None, sample=model.sampled)
    return lane._replace(status=jnp.int32(RESTART)), write


def _norm_xt(model, y):
    x, xd, _ = model.parts(y)
    return jnp.sqrt(jnp.sum((x - xd) ** 2))


def _record_entry(lane: _Lane, problem: Problem, t_old, s_old, t_new, s_new):
    """First entries into the r- and r1-balls, by linear interpolation of ||xt||."""
    r, r1 = float(problem.r), problem.r1

    def crossing(radius):
        frac = jnp.where(s_old > s_new, (s_old - radius) / jnp.where(s_old > s_new,
                                                                       s_old - s_new, 1.0), 0.0)
        return t_old + jnp.clip(frac, 0.0, 1.0) * (t_new - t_old)

    enter = (~lane.entered) & (s_new < r)
    enter_r1 = (~lane.entered_r1) & (s_new < r1)
    entered = lane.entered | enter
    new_max = entered & (s_new > lane.xt_max_after)
    return lane._replace(
        t_xt_max_after=jnp.where(new_max, t_new, lane.t_xt_max_after),
        entered=entered,
        t_entry=jnp.where(enter, crossing(r), lane.t_entry),
        events_before_entry=jnp.where(enter, lane.n_events, lane.events_before_entry),
        entered_r1=lane.entered_r1 | enter_r1,
        t_entry_r1=jnp.where(enter_r1, crossing(r1), lane.t_entry_r1),
        xt_max_after=jnp.where(entered, jnp.maximum(lane.xt_max_after, s_new), lane.xt_max_after),
    )


def _land(model: _Model, problem: Problem, config: EngineConfig, lane: _Lane, t_new, y_new,
          check_switch=True, force=False, sample=False):
    """At a located point: switch the input if due, then fire an event if the trigger holds.

    ``force``: an event whatever the trigger (the periodic-sampling baseline's instants);
    ``sample``: a sampling instant of a rule with a ``period`` (PETC), the only points where
    that rule is checked (``model.sample_check``). At an event the rule's state becomes
    ``trigger.at_event(eta)``. Returns the lane at ``(t_new, y_new)`` and its :class:`_Write`.
    """
    if model.signals is not None:  # a perturbed loop (not sampled)
        from etverify.engine._perturbed import land_perturbed

        return land_perturbed(model, problem, config, lane, t_new, y_new, check_switch, force)
    mode = lane.mode
    if check_switch and model.has_jumps:
        switch = model.components(y_new, mode, lane.started, lane.xi_hold, lane.L)[2] >= 0.0
        mode = jnp.where(switch, model.next_mode(y_new, mode), mode)
        lane = lane._replace(mode=mode, jumps=lane.jumps + switch.astype(jnp.int32))
    if model.sampled:  # checked at the sampling instants only
        fire = jnp.asarray(sample) & (
            model.sample_check(y_new, mode, lane.started, lane.xi_hold, lane.L) >= 0.0)
    else:
        comp = model.components(y_new, mode, lane.started, lane.xi_hold, lane.L)
        fire = (jnp.minimum(comp[0], comp[1]) >= 0.0) | force

    xi = model.xi(y_new, mode)
    s = jnp.sqrt(jnp.sum(xi[:problem.n] ** 2))
    record, L_next, write, counts = _event(model, problem, config, lane, t_new, y_new, mode,
                                           fire, s)
    extra = model.loop.layout.extra
    if extra:  # the rule's state just after an event
        eta = model.loop.layout.trigger_state(y_new)
        y_new = jnp.concatenate([y_new[:-extra],
                                 jnp.where(record, model.loop.trigger.at_event(eta), eta)])
    if model.sampled:
        # The interval from this sample on is one PETC can guarantee iff it starts outside the
        # r-ball after t_0 (an event here included).
        covered = record | (lane.started & (s >= float(problem.r)))
        lane = lane._replace(n_samples=lane.n_samples + jnp.asarray(sample).astype(jnp.int32),
                             covered=jnp.where(sample, covered, lane.covered))
    lane = lane._replace(
        t=t_new,
        y=y_new,
        started=lane.started | record,
        xi_hold=jnp.where(record, xi, lane.xi_hold),
        u_hold=jnp.where(record, problem.controller(xi), lane.u_hold),
        L=jnp.where(record, L_next, lane.L),
        **counts,
    )
    return lane, write


def _event(model: _Model, problem: Problem, config: EngineConfig, lane: _Lane, t_new, y_new,
           mode, fire, s):
    """What an event asked for at ``(t_new, y_new)`` (``fire``) records, with ``s`` the
    ``||xt||`` the trigger sees there: ``(record, L_next, write, counts)``, ``L_next`` the
    ``L_i`` of Remark rem:Li, ``counts`` the lane's event statistics after it."""
    L_next = event_L(config.L_policy, lane.started, lane.L, model.lipschitz(s))  # Remark rem:Li
    full = lane.n_events >= config.max_events
    record = fire & ~full
    gap = t_new - lane.last_event
    better = record & (lane.n_events >= 1) & (gap < lane.min_gap)
    write = _point_write(model, problem, config, lane, t_new, y_new, mode, fire)._replace(
        event=record, event_index=lane.n_events, event_t=t_new)
    counts = dict(
        n_events=lane.n_events + record.astype(jnp.int32),
        last_event=jnp.where(record, t_new, lane.last_event),
        min_gap=jnp.where(better, gap, lane.min_gap),
        min_gap_index=jnp.where(better, lane.n_events, lane.min_gap_index),
        xt_at_t0=jnp.where(record & ~lane.started, s, lane.xt_at_t0),
        overflow=lane.overflow | (fire & full))
    return record, L_next, write, counts


def _point_write(model: _Model, problem: Problem, config: EngineConfig, lane: _Lane, t, y, mode,
                 is_event) -> _Write:
    """The trace row of an accepted point (``L_i^T|e|`` with the control before any event)."""
    false = jnp.bool_(False)
    if config.trace_length <= 0:  # nothing to trace: skip the work
        zero = jnp.zeros((), jnp.float64)
        return _Write(event=false, event_index=jnp.int32(0), event_t=t, point=jnp.bool_(True),
                      point_index=lane.n_steps, t=t, xt=zero, lhs=zero, rhs=zero,
                      is_event=jnp.asarray(is_event))
    xi = model.xi(y, mode)
    s = jnp.sqrt(jnp.sum(xi[:problem.n] ** 2))
    trigger = model.loop.trigger
    lhs = jnp.where(lane.started, trigger.lhs(lane.xi_hold - xi, lane.L), jnp.nan)
    rhs = trigger.threshold(jnp.maximum(s, 1e-300))
    return _Write(event=false, event_index=jnp.int32(0), event_t=t, point=jnp.bool_(True),
                  point_index=lane.n_steps, t=t, xt=s, lhs=lhs, rhs=rhs,
                  is_event=jnp.asarray(is_event))


def _lane_body(model: _Model, problem: Problem, config: EngineConfig, horizon, period,
               lane: _Lane):
    h = float(config.step)
    tol = float(config.event_tol)
    u = lane.u_hold
    mode = lane.mode

    signs = None if model.kink_signs is None else model.kink_signs(
        lane.y, mode, lane.started, lane.xi_hold, lane.L)
    side = None if signs is None else signs[1]
    # a perturbed loop: the signals held over the step (none for the paper's loop)
    held = {} if model.signals is None else {"held": model.signals(lane)}

    def rhs(y):
        return model.rhs(y, u, mode, lane.started, lane.xi_hold, lane.L, side, **held)

    def comps(y):
        return model.components(y, mode, lane.started, lane.xi_hold, lane.L, signs, **held)

    status = lane.status
    # Newton on the partial step size, with the event function's time derivative at the last
    # trial point, aimed tol/4 past the root so that the next point lands on the other side
    # and closes the bracket. Falls back to Illinois regula falsi, and to bisection whenever
    # two iterations failed to halve the bracket: at most ~3 log2(h / tol) iterations.
    mid = 0.5 * (lane.lo + lane.hi)
    falsi = lane.hi - lane.c_hi * (lane.hi - lane.lo) / (lane.c_hi - lane.c_lo)
    bisect = lane.stall >= 2
    newton = (lane.tau_last - lane.c_last / lane.d_last
              + jnp.where(lane.c_last >= 0.0, -0.25 * tol, 0.25 * tol))
    newton_ok = jnp.isfinite(newton) & (newton > lane.lo) & (newton < lane.hi) & ~bisect
    guess = jnp.where(newton_ok, newton, jnp.where(bisect | ~jnp.isfinite(falsi), mid, falsi))
    guess = jnp.clip(guess, lane.lo + 0.5 * tol, lane.hi - 0.5 * tol)
    tau_step = jnp.minimum(h, horizon - lane.t)
    if config.sampled:  # land exactly on the next sampling instant
        count = lane.n_events if config.sampling_period is not None else lane.n_samples
        next_sample = count.astype(jnp.float64) * period
        # PETC: a sample one rounding error beyond a full step (or the horizon) is still
        # reached, so that no sample (the one at the horizon included) is stepped over.
        slack = 1e-9 * h if model.sampled else 0.0
        reaches_sample = next_sample - lane.t <= tau_step + slack
        tau_step = jnp.where(reaches_sample, next_sample - lane.t, tau_step)
    # RESTART integrates a zero step: it evaluates the start values at a new point.
    tau = jnp.where(status == STEP, tau_step, jnp.where(
        status == REFINE, guess, jnp.where(status == PROBE, lane.tau_probe, 0.0)))

    y_try = rk4_step(rhs, lane.y, tau, lane.k1)
    f_try = rhs(y_try)
    comp1, dcomp1 = jax.jvp(comps, (y_try,), (f_try,))
    # The step's arrays are materialised once: without this barrier XLA on CPU may fuse (and
    # so recompute) the whole RK4 step into every output of the loop state.
    y_try, f_try, comp1, dcomp1 = jax.lax.optimization_barrier((y_try, f_try, comp1, dcomp1))
    comp0, dcomp0 = lane.comp0, lane.dcomp0
    c0 = _event_value(comp0)
    c_try = _event_value(comp1)
    d_try = _event_rate(comp1, dcomp1)
    hit = _computed_once(c_try >= 0.0)

    if config.interpolant_check:
        suspect, theta, theta2 = _hermite_suspect(comp0, dcomp0, comp1, dcomp1, tau,
                                                  None if signs is None else signs[1],
                                                  second=True)
        suspect = _computed_once(suspect)
    else:
        suspect, theta, theta2 = jnp.bool_(False), jnp.asarray(0.5), jnp.asarray(0.5)

    in_step = status == STEP
    in_refine = status == REFINE
    in_probe = status == PROBE
    in_restart = status == RESTART

    # REFINE bracket update (also initialises the bracket when a STEP or PROBE hits).
    start_refine = (in_step | in_probe) & hit
    take_hi = start_refine | (in_refine & hit)
    take_lo = in_refine & ~hit
    new_lo = jnp.where(start_refine, 0.0, jnp.where(take_lo, tau, lane.lo))
    new_hi = jnp.where(take_hi, tau, lane.hi)
    # Illinois: an end kept twice in a row has its stored value halved.
    new_c_lo = jnp.where(start_refine, c0, jnp.where(
        take_lo, c_try, jnp.where(in_refine & (lane.side == -1), 0.5 * lane.c_lo, lane.c_lo)))
    new_c_hi = jnp.where(take_hi, c_try, jnp.where(
        in_refine & (lane.side == 1), 0.5 * lane.c_hi, lane.c_hi))
    new_side = jnp.where(start_refine, 0, jnp.where(in_refine, jnp.where(hit, -1, 1), lane.side))
    new_y_hi = jnp.where(take_hi, y_try, lane.y_hi)
    width = new_hi - new_lo
    halved = start_refine | (width <= 0.5 * lane.width_ref)
    new_width_ref = jnp.where(halved, width, lane.width_ref)
    new_stall = jnp.where(halved, 0, lane.stall + 1)
    converged = _computed_once((start_refine | in_refine) & (new_hi - new_lo <= tol))

    # Accepting a plain step: a STEP with no hit and no suspicion, or a PROBE false alarm
    # with no second point to try (a false alarm at the first retries at the second).
    probe_now = in_step & ~hit & suspect
    step_plain = in_step & ~hit & ~suspect
    retry = _computed_once(in_probe & ~hit & (lane.tau_probe2 > 0.0))
    accept_plain = step_plain | (in_probe & ~hit & ~retry)
    y_plain = jnp.where(in_probe, lane.y_full, y_try)
    tau_plain = jnp.where(in_probe, lane.tau_full, tau)

    lane = lane._replace(
        lo=new_lo, hi=new_hi, c_lo=new_c_lo, c_hi=new_c_hi, side=new_side, y_hi=new_y_hi,
        width_ref=new_width_ref, stall=new_stall,
        # A STEP that hits starts the locator from the root of the event function's Hermite
        # cubic over the step (a virtual trial point with c = 0 there, so that the first real
        # trial lands just short of it and the second just past: two trials where Newton from
        # the step's end takes three or four). Any guess inside the bracket is safe.
        tau_last=jnp.where(in_step & hit, _hermite_root(comp0, dcomp0, comp1, dcomp1, tau) * tau,
                           tau),
        c_last=jnp.where(in_step & hit, 0.0, c_try), d_last=jnp.where(in_step & hit, 1.0, d_try),
        y_full=jnp.where(probe_now, y_try, lane.y_full),
        tau_full=jnp.where(probe_now, tau, lane.tau_full),
        tau_probe=jnp.where(probe_now, theta * tau,
                            jnp.where(retry, lane.tau_probe2, lane.tau_probe)),
        tau_probe2=jnp.where(probe_now & (jnp.abs(theta2 - theta) > 1e-6), theta2 * tau,
                             jnp.where(probe_now | retry, 0.0, lane.tau_probe2)),
        n_iter=lane.n_iter + 1,
        n_probes=lane.n_probes + probe_now.astype(jnp.int32),
    )

    # Where the lane moves to, if anywhere: a plain accepted step or a located point.
    t_new = lane.t + jnp.where(converged, new_hi, tau_plain)
    if config.sampled:
        sample_due = step_plain & reaches_sample
        t_new = jnp.where(sample_due, next_sample, t_new)
        converged = converged | sample_due
        step_plain = step_plain & ~sample_due
    else:
        sample_due = False
    moves = _computed_once(accept_plain | converged)
    y_new = jnp.where(converged & ~sample_due, new_y_hi, y_plain)
    s_old = _norm_xt(model, lane.y)
    s_new = _norm_xt(model, y_new)
    moved = _record_entry(lane, problem, lane.t, s_old, t_new, s_new)
    moved = moved._replace(n_steps=moved.n_steps + 1)
    if model.sampled:
        landed, write_land = _land(model, problem, config, moved, t_new, y_new,
                                   sample=sample_due)
    else:
        landed, write_land = _land(model, problem, config, moved, t_new, y_new,
                                   force=sample_due)
    plain = moved._replace(t=t_new, y=y_new)
    write_plain = _point_write(model, problem, config, moved, t_new, y_new, moved.mode, False)
    after_move = _select(converged, landed, plain)
    write = _select(converged, write_land, write_plain)
    write = write._replace(event=write.event & moves, point=write.point & moves)
    lane = _select(moves, after_move, lane)

    # New start values: after a plain step they are the step's end values; after a located
    # point or a probe's false alarm the next iteration is a RESTART that computes them.
    refresh = _computed_once(step_plain | in_restart)
    lane = lane._replace(k1=_select(refresh, f_try, lane.k1),
                         comp0=_select(refresh, comp1, lane.comp0),
                         dcomp0=_select(refresh, dcomp1, lane.dcomp0))
    # The decrease (eqn:Vdot_neg) on [t_i, t_{i+1}) is checked at each new point with the
    # control in force from it on (after an event there, the new control).
    margin = model.decrease(y_try, f_try)
    counts = refresh & lane.started & (comp1[1] >= 0.0)  # h2 = ||xt|| - r at y_try
    if model.sampled:  # PETC: the intervals that start inside the r-ball apart
        exit_max = _computed_once(counts & ~lane.covered & (margin > lane.decrease_max_exit))
        lane = lane._replace(decrease_max_exit=jnp.where(exit_max, margin,
                                                         lane.decrease_max_exit))
        counts = counts & lane.covered
    new_max = _computed_once(counts & (margin > lane.decrease_max))
    lane = lane._replace(decrease_max=jnp.where(new_max, margin, lane.decrease_max),
                         t_decrease_max=jnp.where(new_max, lane.t, lane.t_decrease_max))

    next_status = jnp.where(
        step_plain | in_restart, STEP,
        jnp.where(moves, RESTART, jnp.where(
            start_refine | in_refine, REFINE, jnp.where(probe_now, PROBE, status))))
    y_norm = jnp.sqrt(jnp.sum(lane.y ** 2))
    diverged = lane.diverged | ~jnp.isfinite(y_norm) | (y_norm > config.divergence_bound)
    finished = (lane.t >= horizon) | diverged | lane.overflow
    return lane._replace(status=jnp.where(finished, DONE, next_status), diverged=diverged), write


def _computed_once(mask):
    """``mask``, computed once rather than in every consumer.

    XLA:CPU fuses a cheap elementwise producer into each of its consumers, so a mask that
    selects many arrays (or every element of a state vector) would be recomputed, with all
    the arithmetic that decides it, in each of them. A square root counts as expensive and
    is never duplicated: ending the mask's computation with one materialises it once
    (``sqrt`` of 0 or 1 is exact).
    """
    return jnp.sqrt(jnp.where(mask, 1.0, 0.0)) > 0.5


def _select(mask, on_true, on_false):
    """Pytree-wise ``where`` with a mask broadcast over each leaf's trailing axes."""
    mask = _computed_once(mask)

    def pick(a, b):
        m = jnp.reshape(mask, jnp.shape(mask) + (1,) * (jnp.ndim(a) - jnp.ndim(mask)))
        return jnp.where(m, a, b)

    return jax.tree.map(pick, on_true, on_false)
