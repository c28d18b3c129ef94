"""Batched rollout of the event-triggered closed loop (eqn:xt_trig, eqn:trig_con).

One trajectory is one lane of a ``jax.vmap`` over a ``lax.while_loop``; batches are cut into
chunks and the chunks are sharded over all JAX devices with ``shard_map``. Every loop iteration
of a lane integrates exactly one RK4 step from the lane's current point and then does one of:

- STEP: a full step of size ``h`` (clipped to the horizon). If the event function
  ``c = max(min(h1, h2), s)`` is ``>= 0`` at its end, the lane switches to REFINE on that
  step; if ``c < 0`` at both ends but the cubic Hermite interpolant of ``h1``, ``h2`` and ``s``
  (values and time derivatives at both ends) reaches ``c >= 0`` inside the step, the lane PROBEs
  the suspected point first (this catches short windows, e.g. a graze of the r-sphere). Else
  the step is accepted.
- REFINE: one trial on the bracket ``[lo, hi]`` of the partial step size (Newton, falling
  back to Illinois regula falsi and bisection; the first aimed just short of the root of the
  step's Hermite cubic of ``c``), re-integrating the partial step from the step's start each
  time (no interpolation), until ``hi - lo <= event_tol``; the event is placed at ``hi``,
  where ``c >= 0`` holds. Two trials usually close the bracket.
- PROBE: integrate to the suspected point; if ``c >= 0`` there, REFINE on ``[0, probe]``,
  else accept the stored full step.
- RESTART: a zero step after a located point (or a probe's false alarm), which evaluates the
  step-start values (``y'``, the event function's components and their time derivatives) with
  the control now in force; after a plain step they are the step's end values, reused.

Here ``h1 = L_i^T |e| - sigma alpha3(||xt||) / beta(||xt||)`` (eqn:trig_con),
``h2 = ||xt|| - r`` and ``s`` is the exogenous input's switching function (negative between
jumps, ``-1`` for a smooth input). Before ``t_0`` the control is 0 and only ``h2`` counts.
At a located point the input switches (if ``s >= 0``) and then the trigger is evaluated with
the new ``v``: an event happens if ``min(h1, h2) >= 0``. ``L_i`` follows Remark rem:Li
(``L_i = min(L_{i-1}, L(||xt(t_i)||))``) or stays ``L_0`` (constant policy).

How the iterations are scheduled does not change what they compute. Without a trace and with
the adaptive policy, each round of the batch's loop first takes plain STEPs for every lane that
can (a cheap test shows the step has no hit and nothing for the probe to find), stopping a lane
at its first step that needs more; then the full loop body runs, for a few iterations, only on
the few lanes gathered there (at a hit, a refinement, a probe or a restart). Events are tens of
Hz at a 1 kHz step, so most iterations are plain steps and most of the body's cost is saved.

Per-trajectory statistics are accumulated in the loop (nothing but the optional event buffer
and trace grows with time): see :class:`Rollout`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec

from etverify.errors import InputError
from etverify.integrators import rk4_step
from etverify.problem import Problem, Reference

STEP, REFINE, PROBE, DONE, RESTART = 0, 1, 2, 3, 4
_FAR = 1e30  # stands for +infinity in h1 before t_0 (finite, so the interpolant stays finite)
L_POLICIES = ("adaptive", "constant")


class EngineConfig(NamedTuple):
    """Static settings of a rollout (hashable: a config keys the compilation cache).

    **Arguments:**
    - ``horizon``: simulated time in seconds.
    - ``step``: RK4 step ``h`` in seconds; also the spacing of the trigger checks.
    - ``event_tol``: width in seconds of the final bracket around each located event.
    - ``L_policy``: ``"adaptive"`` (Remark rem:Li) or ``"constant"`` (``L_i = L_0``).
    - ``max_events``: size of the per-trajectory event-time buffer; a trajectory that would
      exceed it stops there and is flagged ``overflow``.
    - ``interpolant_check``: probe steps whose Hermite interpolant suggests a short event window.
    - ``divergence_bound``: a state norm beyond this (or a non-finite state) stops the lane and
      flags it ``diverged``.
    - ``trace_length``: if > 0, record every accepted point (t, ||xt||, L_i^T|e|, threshold) of
      each trajectory into buffers of this length (for figures; use for a few trajectories).
    - ``max_iterations``: loop cap per lane (default from horizon, step and max_events); a lane
      that hits it is flagged ``truncated``.
    - ``sampling_period``: if set, the baseline of periodic sampling instead of the trigger:
      the control is updated at ``t = k * sampling_period`` (k = 0, 1, ...) whatever the state.
    """

    horizon: float = 10.0
    step: float = 1e-3
    event_tol: float = 1e-10
    L_policy: str = "adaptive"
    max_events: int = 4096
    interpolant_check: bool = True
    divergence_bound: float = 1e8
    trace_length: int = 0
    max_iterations: int | None = None
    sampling_period: float | None = None

    def validated(self) -> EngineConfig:
        def positive(name, value):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise InputError(name, "a finite number > 0", value)

        positive("horizon", self.horizon)
        positive("step", self.step)
        positive("event_tol", self.event_tol)
        if self.event_tol >= self.step:
            raise InputError("event_tol", f"a number smaller than the step {self.step}",
                             self.event_tol)
        if self.L_policy not in L_POLICIES:
            raise InputError("L_policy", f"one of {L_POLICIES}", self.L_policy)
        if not (isinstance(self.max_events, int) and self.max_events >= 1):
            raise InputError("max_events", "an integer >= 1", self.max_events)
        if self.sampling_period is not None:
            positive("sampling_period", self.sampling_period)
        return self

    def iteration_cap(self, horizon, period=None):
        """Loop cap per lane for ``horizon`` and the sampling ``period`` (traced scalars inside
        the engine; ``period`` only with ``sampling_period`` set)."""
        if self.max_iterations is not None:
            return jnp.int32(self.max_iterations)
        steps = jnp.ceil(horizon / self.step)
        if self.sampling_period is not None:
            steps = steps + jnp.ceil(horizon / (self.sampling_period if period is None
                                                else period))
        # A located point costs at most ~3 log2(h / tol) ~ 75 iterations (bisection safeguard;
        # usually 2 trials) plus a restart; steps are doubled for probes.
        return (2 * steps + 80 * self.max_events + 100).astype(jnp.int32)


class Rollout(NamedTuple):
    """Per-trajectory results (leading axis: trajectory). Times in seconds.

    - ``n_events``: control updates in ``[0, t_end]`` (including ``t_0``).
    - ``event_times``: ``(batch, max_events)``, NaN past ``n_events``.
    - ``min_inter_event`` / ``min_inter_event_index``: smallest ``t_i - t_{i-1}`` and its ``i``
      (inf / -1 with fewer than two events).
    - ``t_first_entry`` / ``t_first_entry_r1``: first time ``||xt|| < r`` (``< r1``), NaN if
      never; located by linear interpolation of ``||xt||`` between step points.
    - ``events_before_entry``: events before ``t_first_entry`` (all events if never entered).
    - ``xt_final``: ``||xt(t_end)||``; ``xt_max_after_entry``: max of ``||xt||`` over step and
      event points after the first entry (NaN if never entered); ``xt_at_t0``: ``||xt(t_0)||``.
    - ``decrease_margin_max``: max over step points with ``||xt|| >= r`` after ``t_0`` of
      ``Vdot + (1 - sigma) alpha3(||xt||)`` (eqn:Vdot_neg holds where it is <= 0);
      ``t_decrease_margin_max`` and ``t_xt_max_after_entry``: where the maxima occur.
    - ``overflow``, ``diverged``, ``truncated``: the lane stopped early for that reason.
    - ``t_end``: where the lane stopped (the horizon unless flagged); ``n_steps``: accepted
      points; ``n_iterations``: loop iterations (steps + refinements + probes); ``n_probes``.
    - ``jumps``: switches of the exogenous input; ``x_final``: the plant state at ``t_end``.
    - ``trace_*``: present when ``trace_length > 0``: ``trace_t``, ``trace_xt``,
      ``trace_lhs`` (``L_i^T|e|``, just before a point's event), ``trace_rhs`` (the threshold),
      ``trace_event`` (1 at event points), ``trace_count`` (rows filled).
    """

    n_events: np.ndarray
    event_times: np.ndarray
    min_inter_event: np.ndarray
    min_inter_event_index: np.ndarray
    t_first_entry: np.ndarray
    t_first_entry_r1: np.ndarray
    events_before_entry: np.ndarray
    xt_final: np.ndarray
    xt_max_after_entry: np.ndarray
    t_xt_max_after_entry: np.ndarray
    xt_at_t0: np.ndarray
    decrease_margin_max: np.ndarray
    t_decrease_margin_max: np.ndarray
    overflow: np.ndarray
    diverged: np.ndarray
    truncated: np.ndarray
    t_end: np.ndarray
    n_steps: np.ndarray
    n_iterations: np.ndarray
    n_probes: np.ndarray
    jumps: np.ndarray
    x_final: np.ndarray
    trace_t: np.ndarray | None = None
    trace_xt: np.ndarray | None = None
    trace_lhs: np.ndarray | None = None
    trace_rhs: np.ndarray | None = None
    trace_event: np.ndarray | None = None
    trace_count: np.ndarray | None = None


class _Lane(NamedTuple):
    """Loop state of one trajectory."""

    t: jnp.ndarray
    y: jnp.ndarray  # [x; xd; w]
    mode: jnp.ndarray  # exogenous input's discrete mode
    status: jnp.ndarray
    started: jnp.ndarray  # t_0 has happened
    xi_hold: jnp.ndarray  # xi(t_i)
    u_hold: jnp.ndarray  # gamma(xi(t_i)), 0 before t_0
    L: jnp.ndarray  # L_i
    lo: jnp.ndarray  # REFINE bracket (partial step sizes) and event-function values
    hi: jnp.ndarray
    c_lo: jnp.ndarray
    c_hi: jnp.ndarray
    side: jnp.ndarray  # Illinois: which end was kept last (-1 lo, +1 hi, 0 none)
    width_ref: jnp.ndarray  # bracket width at the last halving (bisection safeguard)
    stall: jnp.ndarray  # iterations since the bracket last halved
    k1: jnp.ndarray  # y' at the step's start (with the control in force there)
    comp0: jnp.ndarray  # (h1, h2, s) and their time derivatives at the step's start
    dcomp0: jnp.ndarray
    tau_last: jnp.ndarray  # REFINE: the last trial point, its event value and time derivative
    c_last: jnp.ndarray
    d_last: jnp.ndarray
    y_hi: jnp.ndarray
    y_full: jnp.ndarray  # PROBE: the full step to accept on a false alarm
    tau_full: jnp.ndarray
    tau_probe: jnp.ndarray
    # statistics
    n_events: jnp.ndarray
    last_event: jnp.ndarray
    min_gap: jnp.ndarray
    min_gap_index: jnp.ndarray
    entered: jnp.ndarray
    t_entry: jnp.ndarray
    entered_r1: jnp.ndarray
    t_entry_r1: jnp.ndarray
    events_before_entry: jnp.ndarray
    xt_max_after: jnp.ndarray
    t_xt_max_after: jnp.ndarray
    xt_at_t0: jnp.ndarray
    decrease_max: jnp.ndarray
    t_decrease_max: jnp.ndarray
    overflow: jnp.ndarray
    diverged: jnp.ndarray
    n_steps: jnp.ndarray
    n_iter: jnp.ndarray
    n_probes: jnp.ndarray
    jumps: jnp.ndarray
    blocked: jnp.ndarray  # the fast path declined this lane's next step (see _fast_phase)


class _Write(NamedTuple):
    """What one iteration of a lane writes into the batch's buffers (kept out of the lane so
    that the per-lane selects never copy a buffer)."""

    event: jnp.ndarray  # an event was recorded, at index event_index, time event_t
    event_index: jnp.ndarray
    event_t: jnp.ndarray
    point: jnp.ndarray  # the lane moved to a new point (trace row point_index)
    point_index: jnp.ndarray
    t: jnp.ndarray
    xt: jnp.ndarray
    lhs: jnp.ndarray
    rhs: jnp.ndarray
    is_event: jnp.ndarray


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


def _event_value(comp):
    """``c = max(min(h1, h2), s)``: >= 0 when the trigger holds or the input switches."""
    return jnp.maximum(jnp.minimum(comp[0], comp[1]), comp[2])


def _event_rate(comp, dcomp):
    """Time derivative of ``c = max(min(h1, h2), s)`` along its active branch."""
    m = jnp.minimum(comp[0], comp[1])
    dm = jnp.where(comp[0] <= comp[1], dcomp[0], dcomp[1])
    return jnp.where(comp[2] >= m, dcomp[2], dm)


def _hermite_cubic(c0, d0, c1, d1, tau):
    """Coefficients ``(a, b, m0)`` of the cubic Hermite interpolant over a step as a function
    of ``theta`` in [0, 1]: ``((a theta + b) theta + m0) theta + c0`` (``m0 = tau d0``)."""
    m0, m1 = tau * d0, tau * d1
    return 2.0 * (c0 - c1) + m0 + m1, 3.0 * (c1 - c0) - 2.0 * m0 - m1, m0


def _cubic_newton(a, b, m0, c0, theta, steps: int):
    """``steps`` Newton steps towards a root of the cubic from ``theta``, kept in [0, 1]."""
    for _ in range(steps):
        p = ((a * theta + b) * theta + m0) * theta + c0
        dp = (3.0 * a * theta + 2.0 * b) * theta + m0
        theta = jnp.clip(theta - p / jnp.where(dp == 0, 1.0, dp), 0.0, 1.0)
    return theta


def _hermite_root(c0, d0, c1, d1, tau):
    """Where, as a fraction of the step, the cubic Hermite interpolant of
    ``c = max(min(h1, h2), s)`` first reaches 0 over a step whose end has ``c >= 0``.

    ``c0, c1``: the components ``(h1, h2, s)`` at the step's ends; ``d0, d1``: their time
    derivatives. Each component's crossing is its cubic's root from the linear guess and three
    Newton steps (0 if it is already >= 0 at the start, 1 if it never crosses); ``min(h1, h2)``
    reaches 0 at the later crossing of the two, ``c`` at the earlier of that and ``s``'s.
    """
    a, b, m0 = _hermite_cubic(c0, d0, c1, d1, tau)
    rises = (c0 < 0.0) & (c1 >= 0.0)
    theta = _cubic_newton(a, b, m0, c0, jnp.where(rises, c0 / jnp.where(rises, c0 - c1, 1.0),
                                                  0.5), 3)
    crossing = jnp.where(c0 >= 0.0, 0.0, jnp.where(rises, theta, 1.0))
    return jnp.clip(jnp.minimum(jnp.maximum(crossing[0], crossing[1]), crossing[2]), 0.0, 1.0)


def _hermite_suspect(c0, d0, c1, d1, tau):
    """Where the cubic Hermite interpolants of (h1, h2, s) over a step suggest ``c >= 0``.

    ``c0, c1``: component values at the step's ends; ``d0, d1``: their time derivatives.
    Returns ``(suspect, theta)`` with ``theta`` in (0, 1) the candidate point of largest
    interpolated ``c``. Candidates: the interior critical points of each cubic (where a graze
    peaks), the middle of the window between the roots of the ``h1`` and ``h2`` cubics (where
    one rises through 0 as the other falls) and the midpoint.
    """
    a, b, m0 = _hermite_cubic(c0, d0, c1, d1, tau)

    def crit(a, b, c):
        # roots of 3 a t^2 + 2 b t + c
        disc = b * b - 3.0 * a * c
        sq = jnp.sqrt(jnp.maximum(disc, 0.0))
        small = jnp.abs(a) < 1e-300
        a_safe = jnp.where(small, 1.0, a)
        r1 = jnp.where(small, -c / jnp.where(b == 0, 1.0, 2.0 * b), (-b + sq) / (3.0 * a_safe))
        r2 = jnp.where(small, 0.5, (-b - sq) / (3.0 * a_safe))
        ok = disc >= 0
        r1 = jnp.where(ok & (r1 > 0) & (r1 < 1), r1, 0.5)
        r2 = jnp.where(ok & (r2 > 0) & (r2 < 1), r2, 0.5)
        return jnp.stack([r1, r2])

    # The window where both h1 >= 0 and h2 >= 0 when one rises through 0 as the other falls
    # (the trigger reaching ||xt|| just as ||xt|| falls to r): neither cubic need have a
    # critical point there, and the two may differ in scale by orders of magnitude, so the
    # candidate is the middle of the window between their roots (linear guess + 2 Newton steps).
    def nonneg_interval(j):
        p_end = a[j] + b[j] + m0[j] + c0[j]
        change = (c0[j] < 0) != (p_end < 0)
        root = _cubic_newton(a[j], b[j], m0[j], c0[j], jnp.where(
            change, c0[j] / jnp.where(change, c0[j] - p_end, 1.0), 0.5), 2)
        lo = jnp.where(c0[j] >= 0, 0.0, jnp.where(p_end >= 0, root, 1.0))
        hi = jnp.where(c0[j] >= 0, jnp.where(p_end >= 0, 1.0, root), 1.0)
        return lo, hi

    (lo1, hi1), (lo2, hi2) = nonneg_interval(0), nonneg_interval(1)
    cross = 0.5 * (jnp.maximum(lo1, lo2) + jnp.minimum(hi1, hi2))
    cross = jnp.clip(cross, 1e-6, 1.0 - 1e-6)
    thetas = jnp.concatenate([crit(a, b, m0).reshape(-1), jnp.stack([cross, 0.5])])

    def interp(th):
        return ((a * th + b) * th + m0) * th + c0

    vals = jax.vmap(interp)(thetas)  # (n_candidates, 3)
    cval = jnp.maximum(jnp.minimum(vals[:, 0], vals[:, 1]), vals[:, 2])
    best = jnp.argmax(cval)
    return cval[best] >= 0.0, thetas[best]


def _lane_init(model: _Model, problem: Problem, reference: Reference, config: EngineConfig,
               x0, phase):
    xd0, w0, mode0 = reference.initial(phase)
    y0 = jnp.concatenate([jnp.asarray(x0, jnp.float64), xd0, w0])
    dim_xi = problem.xi_dim
    zero = jnp.zeros((), jnp.float64)
    lane = _Lane(
        t=zero, y=y0, mode=jnp.asarray(mode0, jnp.float64), status=jnp.int32(STEP),
        started=jnp.bool_(False), xi_hold=jnp.zeros((dim_xi,)), u_hold=jnp.zeros((problem.m,)),
        L=jnp.zeros((dim_xi,)), lo=zero, hi=zero, c_lo=zero, c_hi=zero, side=jnp.int32(0),
        width_ref=zero, stall=jnp.int32(0), k1=jnp.zeros_like(y0), comp0=jnp.zeros((3,)),
        dcomp0=jnp.zeros((3,)), tau_last=zero, c_last=zero, d_last=zero,
        y_hi=y0, y_full=y0, tau_full=zero, tau_probe=zero,
        n_events=jnp.int32(0), last_event=jnp.asarray(-jnp.inf), min_gap=jnp.asarray(jnp.inf),
        min_gap_index=jnp.int32(-1), entered=jnp.bool_(False), t_entry=jnp.asarray(jnp.nan),
        entered_r1=jnp.bool_(False), t_entry_r1=jnp.asarray(jnp.nan),
        events_before_entry=jnp.int32(0), xt_max_after=jnp.asarray(-jnp.inf),
        t_xt_max_after=jnp.asarray(jnp.nan), xt_at_t0=jnp.asarray(jnp.nan),
        decrease_max=jnp.asarray(-jnp.inf), t_decrease_max=jnp.asarray(jnp.nan),
        overflow=jnp.bool_(False), diverged=jnp.bool_(False), n_steps=jnp.int32(0),
        n_iter=jnp.int32(0), n_probes=jnp.int32(0), jumps=jnp.int32(0),
        blocked=jnp.bool_(False),
    )
    # The initial point may already satisfy ||xt|| >= r: then t_0 = 0.
    s0 = _norm_xt(model, y0)
    lane = _record_entry(lane, problem, zero, s0, zero, s0)
    lane, write = _land(model, problem, config, lane, zero, y0, check_switch=False,
                        force=config.sampling_period is not None)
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
          check_switch=True, force=False):
    """At a located point: switch the input if due, then fire an event if the trigger holds.

    Returns the lane at ``(t_new, y_new)`` and its :class:`_Write`.
    """
    mode = lane.mode
    if check_switch and model.has_jumps:
        switch = model.components(y_new, mode, lane.started, lane.xi_hold, lane.L)[2] >= 0.0
        mode = jnp.where(switch, model.next_mode(y_new, mode), mode)
        lane = lane._replace(mode=mode, jumps=lane.jumps + switch.astype(jnp.int32))
    comp = model.components(y_new, mode, lane.started, lane.xi_hold, lane.L)
    fire = (jnp.minimum(comp[0], comp[1]) >= 0.0) | force

    xi = model.xi(y_new, mode)
    s = jnp.sqrt(jnp.sum(xi[:problem.n] ** 2))
    L_here = model.lipschitz(s)
    if config.L_policy == "adaptive":
        L_next = jnp.where(lane.started, jnp.minimum(lane.L, L_here), L_here)
    else:
        L_next = jnp.where(lane.started, lane.L, L_here)
    full = lane.n_events >= config.max_events
    record = fire & ~full
    gap = t_new - lane.last_event
    better = record & (lane.n_events >= 1) & (gap < lane.min_gap)
    write = _point_write(model, problem, config, lane, t_new, y_new, mode, fire)._replace(
        event=record, event_index=lane.n_events, event_t=t_new)
    lane = lane._replace(
        t=t_new,
        y=y_new,
        started=lane.started | record,
        xi_hold=jnp.where(record, xi, lane.xi_hold),
        u_hold=jnp.where(record, problem.controller(xi), lane.u_hold),
        L=jnp.where(record, L_next, lane.L),
        n_events=lane.n_events + record.astype(jnp.int32),
        last_event=jnp.where(record, t_new, lane.last_event),
        min_gap=jnp.where(better, gap, lane.min_gap),
        min_gap_index=jnp.where(better, lane.n_events, lane.min_gap_index),
        xt_at_t0=jnp.where(record & ~lane.started, s, lane.xt_at_t0),
        overflow=lane.overflow | (fire & full),
    )
    return lane, write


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
    lhs = jnp.where(lane.started, jnp.sum(lane.L * jnp.abs(lane.xi_hold - xi)), jnp.nan)
    rhs = problem.trigger_threshold(jnp.maximum(s, 1e-300))
    return _Write(event=false, event_index=jnp.int32(0), event_t=t, point=jnp.bool_(True),
                  point_index=lane.n_steps, t=t, xt=s, lhs=lhs, rhs=rhs,
                  is_event=jnp.asarray(is_event))


def _lane_body(model: _Model, problem: Problem, config: EngineConfig, horizon, period,
               lane: _Lane):
    h = float(config.step)
    tol = float(config.event_tol)
    u = lane.u_hold
    mode = lane.mode

    def rhs(y):
        return model.rhs(y, u, mode)

    def comps(y):
        return model.components(y, mode, lane.started, lane.xi_hold, lane.L)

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
    if config.sampling_period is not None:  # land exactly on the next sampling instant
        next_sample = lane.n_events.astype(jnp.float64) * period
        reaches_sample = next_sample - lane.t <= tau_step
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
        suspect, theta = _hermite_suspect(comp0, dcomp0, comp1, dcomp1, tau)
        suspect = _computed_once(suspect)
    else:
        suspect, theta = jnp.bool_(False), jnp.asarray(0.5)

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

    # Accepting a plain step: a STEP with no hit and no suspicion, or a PROBE false alarm.
    probe_now = in_step & ~hit & suspect
    step_plain = in_step & ~hit & ~suspect
    accept_plain = step_plain | (in_probe & ~hit)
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
        tau_probe=jnp.where(probe_now, theta * tau, lane.tau_probe),
        n_iter=lane.n_iter + 1,
        n_probes=lane.n_probes + probe_now.astype(jnp.int32),
    )

    # Where the lane moves to, if anywhere: a plain accepted step or a located point.
    t_new = lane.t + jnp.where(converged, new_hi, tau_plain)
    if config.sampling_period is not None:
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
    landed, write_land = _land(model, problem, config, moved, t_new, y_new, force=sample_due)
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


_FAST_PATH = True

# Sizes of the fast/slow split (per device; see _rollout_batch).
_SLOW_SLOTS = 128  # lanes the slow path handles at once
_SLOW_ITERATIONS = 5  # full loop iterations per slow round: a hit, ~2 trials, a restart
_FAST_STEPS = 8  # most fast steps per round

# The lane fields that a plain step changes (the fast path's loop state).
_FAST_FIELDS = ("t", "y", "k1", "comp0", "dcomp0", "status", "n_steps", "n_iter", "xt_max_after",
                "t_xt_max_after", "decrease_max", "t_decrease_max", "blocked")


def _surely_quiet(comp0, dcomp0, comp1, dcomp1, tau):
    """True where no candidate point of :func:`_hermite_suspect` can have ``c >= 0``.

    On ``[0, 1]`` a cubic lies below its Bernstein control points ``c0, c0 + m0/3, c1 - m1/3,
    c1`` (``m = tau * d``), so ``max(min(B_h1, B_h2), B_s) < 0`` for the largest control
    points ``B`` of each component's interpolant means the probe test would find nothing, and
    since ``c1`` is a control point, that the step has no hit either. The slack (1e-12 of the
    coefficients' size, ~100 times their rounding error) keeps this conservative in floating
    point: a doubtful step is left to the full loop body, which decides as before.
    """
    m0, m1 = tau * dcomp0, tau * dcomp1
    top = jnp.maximum(jnp.maximum(comp0, comp1), jnp.maximum(comp0 + m0 / 3.0, comp1 - m1 / 3.0))
    top = top + 1e-12 * (jnp.abs(comp0) + jnp.abs(comp1) + jnp.abs(m0) + jnp.abs(m1))
    return jnp.maximum(jnp.minimum(top[0], top[1]), top[2]) < 0.0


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

    def rhs(y):
        return model.rhs(y, lane.u_hold, lane.mode)

    def comps(y):
        return model.components(y, lane.mode, lane.started, lane.xi_hold, lane.L)

    tau = jnp.minimum(h, horizon - lane.t)
    eligible = (lane.status == STEP) & ~lane.blocked & (lane.n_iter < cap)
    y_try = rk4_step(rhs, lane.y, tau, lane.k1)
    f_try = rhs(y_try)
    comp1, dcomp1 = jax.jvp(comps, (y_try,), (f_try,))
    if config.interpolant_check:
        quiet = _surely_quiet(lane.comp0, lane.dcomp0, comp1, dcomp1, tau)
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


def _rollout_batch(model, problem, reference, config, x0s, phases, horizon, period):
    """Run a batch to ``horizon`` (see module doc).

    ``horizon`` and the sampling ``period`` are traced scalars, so one compilation serves every
    horizon and every period. Without a trace, each round of the loop takes plain steps for
    all lanes on a fast path (:func:`_fast_phase`) and then runs the full loop body only for
    the few lanes at an event, a refinement, a probe or a restart (:func:`_slow_phase`): the
    lanes advance exactly as if every lane ran the full body at every iteration.
    """
    init = jax.vmap(functools.partial(_lane_init, model, problem, reference, config))
    body_lane = jax.vmap(functools.partial(_lane_body, model, problem, config, horizon, period))
    lanes, write0 = init(x0s, phases)
    batch = x0s.shape[0]
    rows = jnp.arange(batch)
    cap = config.iteration_cap(horizon, period)
    events = _apply_event_writes(jnp.full((batch, config.max_events), jnp.nan), rows, write0,
                                 write0.event)
    traces = _empty_traces(batch, config.trace_length)
    traces = _apply_trace_writes(traces, rows, write0, write0.point)

    def active_of(lanes):
        return (lanes.status != DONE) & (lanes.n_iter < cap)

    def cond(carry):
        return jnp.any(active_of(carry[0]))

    # The fast path pays where events are sparse (tens of Hz at a 1 kHz step, the adaptive
    # policy). A constant L fires at kHz rates near r: nearly every lane needs the full body
    # nearly every step, so the plain loop below is faster there. The periodic-sampling
    # baseline and traced runs (a few trajectories, for figures) also take the plain loop.
    fast = (config.trace_length <= 0 and config.L_policy == "adaptive"
            and config.sampling_period is None)
    if fast and _FAST_PATH:
        step = jax.vmap(functools.partial(_fast_step, model, problem, config, horizon, period,
                                          cap))
        unprobed = config._replace(interpolant_check=False)
        body_unprobed = jax.vmap(functools.partial(_lane_body, model, problem, unprobed, horizon,
                                                   period))
        slots = min(_SLOW_SLOTS, batch)

        def fast_slow(carry):
            lanes, events = carry
            lanes = _fast_phase(step, lanes, active_of, _FAST_STEPS, slots)
            return _slow_phase(body_lane, body_unprobed, lanes, events, active_of, slots,
                               _SLOW_ITERATIONS)

        lanes, events = jax.lax.while_loop(cond, fast_slow, (lanes, events))
        return _outputs(model, lanes, events, traces)

    def body(carry):  # with a trace: every lane runs the full body at every iteration
        lanes, events, traces = carry
        active = active_of(lanes)
        new, write = body_lane(lanes)
        # The step's arrays are materialised once: without this barrier XLA on CPU may fuse
        # (and so recompute) the whole RK4 step into every output of the loop state.
        new, write = jax.lax.optimization_barrier((new, write))
        lanes = _select(active, new, lanes)
        events = _apply_event_writes(events, rows, write, write.event & active)
        traces = _apply_trace_writes(traces, rows, write, write.point & active)
        return lanes, events, traces

    lanes, events, traces = jax.lax.while_loop(cond, body, (lanes, events, traces))
    return _outputs(model, lanes, events, traces)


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


def _outputs(model, lane: _Lane, events, traces) -> dict:
    x, _, _ = model.parts(jnp.moveaxis(lane.y, -1, 0))
    xt = jnp.moveaxis(lane.y, -1, 0)
    n = x.shape[0]
    xt_norm = jnp.sqrt(jnp.sum((xt[:n] - xt[n:2 * n]) ** 2, axis=0))
    out = dict(
        n_events=lane.n_events,
        event_times=events,
        min_inter_event=lane.min_gap,
        min_inter_event_index=lane.min_gap_index,
        t_first_entry=lane.t_entry,
        t_first_entry_r1=lane.t_entry_r1,
        events_before_entry=jnp.where(lane.entered, lane.events_before_entry, lane.n_events),
        xt_final=xt_norm,
        xt_max_after_entry=jnp.where(lane.entered, lane.xt_max_after, jnp.nan),
        t_xt_max_after_entry=lane.t_xt_max_after,
        xt_at_t0=lane.xt_at_t0,
        decrease_margin_max=lane.decrease_max,
        t_decrease_margin_max=lane.t_decrease_max,
        overflow=lane.overflow,
        diverged=lane.diverged,
        truncated=(lane.status != DONE),
        t_end=lane.t,
        n_steps=lane.n_steps,
        n_iterations=lane.n_iter,
        n_probes=lane.n_probes,
        jumps=lane.jumps,
        x_final=jnp.moveaxis(x, 0, -1),
    )
    if traces:
        tt, txt, tlhs, trhs, tev = traces
        out.update(trace_t=tt, trace_xt=txt, trace_lhs=tlhs, trace_rhs=trhs, trace_event=tev,
                   trace_count=jnp.minimum(lane.n_steps + 1, tt.shape[1]))
    return out


@functools.lru_cache(maxsize=64)
def _compiled(problem: Problem, reference: Reference, config: EngineConfig, n_devices: int):
    """A jitted ``(x0s, phases, horizon) -> dict of arrays`` sharded over ``n_devices``, and
    the shardings of the batched inputs and of the (replicated) horizon and sampling period.
    ``config.horizon`` and the value of ``config.sampling_period`` are not used: pass a config
    with canonical values as the cache key (see :func:`_cache_key`)."""
    model = _make_model(problem, reference, periodic=config.sampling_period is not None)
    batched = functools.partial(_rollout_batch, model, problem, reference, config)
    if n_devices > 1:
        mesh = jax.make_mesh((n_devices,), ("batch",), devices=jax.devices()[:n_devices])
        spec = PartitionSpec("batch")
        batched = jax.shard_map(batched, mesh=mesh,
                                in_specs=(spec, spec, PartitionSpec(), PartitionSpec()),
                                out_specs=spec, check_vma=False)
        sharding = jax.sharding.NamedSharding(mesh, spec)
        replicated = jax.sharding.NamedSharding(mesh, PartitionSpec())
    else:
        sharding = replicated = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    return jax.jit(batched), sharding, replicated


def constant_L_event_buffer(horizon: float) -> int:
    """Events a constant-L run may need over ``horizon`` s: it fires at up to ~3.7 kHz on the
    built-in sweep region (Case I), so this leaves room for 6 kHz."""
    return int(6000 * horizon) + 1


def trace_length_for(horizon: float, step: float) -> int:
    """Trace rows for one run: every step point plus located events (~0.2 per step for the
    built-in problems) and some slack."""
    return math.ceil(horizon / step * 1.2) + 200


def default_chunk(n_devices: int) -> int:
    """Trajectories per compiled call. On CPU each loop iteration launches ~100 small kernels,
    so wider batches amortise the launches, but past ~512 lanes per device the loop state no
    longer stays in cache: 512 per device measured best here (2 cores)."""
    return 512 * n_devices


def simulate(problem: Problem, reference: Reference | str, x0s, phases,
             config: EngineConfig | None = None, chunk: int | None = None,
             progress: Callable[[int, int], None] | None = None) -> Rollout:
    """Simulate the event-triggered closed loop for a batch of initial states and phases.

    **Arguments:**
    - ``problem``: the design; ``reference``: a :class:`Reference` or the name of one of
      ``problem.references``.
    - ``x0s``: ``(batch, n)`` plant initial states; ``phases``: ``(batch,)`` reference phases
      (a scalar or a single state is broadcast).
    - ``config``: :class:`EngineConfig` (default settings if None); ``chunk``: trajectories
      per compiled call (a multiple
      of the device count; default :func:`default_chunk`); ``progress(done, total)`` is called
      after each chunk.

    **Returns:** a :class:`Rollout` of numpy arrays with a leading batch axis.
    """
    config = (EngineConfig() if config is None else config).validated()
    if isinstance(reference, str):
        reference = problem.reference(reference)
    x0s = np.asarray(x0s, dtype=np.float64)
    if x0s.ndim == 1:
        x0s = x0s[None, :]
    if x0s.ndim != 2 or x0s.shape[1] != problem.n:
        raise InputError("x0", f"{problem.n} numbers per initial state", x0s.shape)
    phases = np.asarray(phases, dtype=np.float64).reshape(-1)
    batch = max(len(x0s), len(phases))
    if len(x0s) == 1:
        x0s = np.repeat(x0s, batch, axis=0)
    if len(phases) == 1:
        phases = np.repeat(phases, batch)
    if len(x0s) != batch or len(phases) != batch:
        raise InputError("phases", f"one phase per initial state ({len(x0s)})", len(phases))
    if not (np.all(np.isfinite(x0s)) and np.all(np.isfinite(phases))):
        raise InputError("x0/phase", "finite numbers")

    n_dev = len(jax.devices())
    # Small batches run on one device: sharding them would only add padding.
    n_use = n_dev if batch >= 2 * n_dev else 1
    if chunk is None:
        chunk = default_chunk(n_use)
    chunk = max(n_use, (min(chunk, _round_up(batch, n_use)) // n_use) * n_use)
    fn, sharding, replicated = _compiled(problem, reference, _cache_key(config), n_use)
    horizon = jax.device_put(np.float64(config.horizon), replicated)
    period = jax.device_put(np.float64(config.sampling_period or 0.0), replicated)
    padded = _round_up(batch, chunk)
    pad = padded - batch
    x0p = np.concatenate([x0s, np.repeat(x0s[-1:], pad, axis=0)])
    php = np.concatenate([phases, np.repeat(phases[-1:], pad)])
    pieces = []
    for start in range(0, padded, chunk):
        args = (x0p[start:start + chunk], php[start:start + chunk])
        out = fn(*(jax.device_put(a, sharding) for a in args), horizon, period)
        pieces.append(out)
        if progress is not None:
            jax.block_until_ready(out)
            progress(min(start + chunk, batch), batch)
    host = [jax.device_get(p) for p in pieces]
    merged = {k: np.concatenate([np.asarray(p[k]) for p in host])[:batch] for k in host[0]}
    return Rollout(**merged)


def _cache_key(config: EngineConfig) -> EngineConfig:
    """The config with its runtime values (horizon, sampling period) made canonical."""
    period = None if config.sampling_period is None else 1.0
    return config._replace(horizon=0.0, sampling_period=period)


def _round_up(value: int, multiple: int) -> int:
    return -(-value // multiple) * multiple
