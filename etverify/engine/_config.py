"""The engine's configuration, its outputs and the per-lane loop state."""

from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from etverify.errors import InputError
from etverify.loop import L_POLICIES, Perturbation

STEP, REFINE, PROBE, DONE, RESTART = 0, 1, 2, 3, 4
TRIGGERS = ("static", "dynamic", "petc")
_INT32_MAX = 2**31 - 1
_FAR = 1e30  # stands for +infinity in h1 before t_0 (finite, so the interpolant stays finite)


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
    - ``trigger``: the triggering rule, one of :data:`TRIGGERS` (docs/theory.md section 10):
      ``"static"`` (eqn:trig_con), ``"dynamic"`` (an internal ``eta`` with rate ``eta_rate``
      and an event when ``eta + theta g <= 0``) or ``"petc"`` (eqn:trig_con checked only at
      ``t = k * trigger_period``).
    - ``eta_rate`` (``lambda > 0``), ``theta`` (``> 0``): the dynamic rule's parameters;
      ``trigger_period`` (``h > 0``): PETC's sampling period; ``trigger_sigma_check``: the
      ``sigma`` PETC checks eqn:trig_con with at the samples (in ``(0, 1)``; None: the
      problem's ``sigma``).
    - ``perturbation``: a :class:`~etverify.loop.Perturbation` (disturbance, measurement
      noise, transmission delay; docs/perturbation.md), static rule only; None or one with
      no active channel: the paper's loop, simulated by the nominal code.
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
    trigger: str = "static"
    eta_rate: float = 1.0
    theta: float = 1.0
    trigger_period: float = 1e-3
    trigger_sigma_check: float | None = None
    perturbation: Perturbation | None = None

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
        # the loop's iteration cap (iteration_cap) is an int32: it must not wrap around
        steps = 2.0 * math.ceil(self.horizon / self.step) * (2 if self.sampled else 1)
        limit = int((_INT32_MAX - 100 - steps) // 80)
        if self.max_iterations is None and self.max_events > limit:
            raise InputError("max_events", f"an integer in [1, {max(limit, 0)}] at horizon "
                             f"{self.horizon:g} s and step {self.step:g} s (the engine's loop "
                             "counter is an int32)", self.max_events)
        if self.sampling_period is not None:
            positive("sampling_period", self.sampling_period)
        if self.trigger not in TRIGGERS:
            raise InputError("trigger", f"one of {TRIGGERS}", self.trigger)
        if self.trigger == "dynamic":
            positive("eta_rate", self.eta_rate)
            positive("theta", self.theta)
        if self.trigger == "petc":
            positive("trigger_period", self.trigger_period)
            sc = self.trigger_sigma_check
            if sc is not None and not (isinstance(sc, (int, float)) and 0.0 < sc < 1.0):
                raise InputError("trigger_sigma_check", "a number in the open interval (0, 1)",
                                 sc)
        if self.trigger != "static" and self.sampling_period is not None:
            raise InputError("sampling_period", f"unset with trigger {self.trigger!r} (the "
                             "periodic-sampling baseline replaces the trigger)",
                             self.sampling_period)
        if self.perturbed:
            if self.trigger != "static" or self.sampling_period is not None:
                raise InputError("perturbation", "the static trigger without the periodic "
                                 "sampling baseline", self.trigger)
            delay = self.perturbation.delay
            if not (math.isfinite(delay) and 0.0 <= delay < self.horizon):
                raise InputError("delay", f"a number in [0, horizon = {self.horizon:g})", delay)
        return self

    @property
    def perturbed(self) -> bool:
        """A perturbation with an active channel is set."""
        return self.perturbation is not None and self.perturbation.active

    @property
    def sampled(self) -> bool:
        """Steps land on a sampling grid: the periodic-sampling baseline or PETC."""
        return self.sampling_period is not None or self.trigger == "petc"

    def iteration_cap(self, horizon, period=None):
        """Loop cap per lane for ``horizon`` and the sampling ``period`` (traced scalars inside
        the engine; ``period`` only with ``sampling_period`` set)."""
        if self.max_iterations is not None:
            return jnp.int32(self.max_iterations)
        steps = jnp.ceil(horizon / self.step)
        if self.sampled:
            nominal = self.sampling_period if self.trigger != "petc" else self.trigger_period
            steps = steps + jnp.ceil(horizon / (nominal if period is None else period))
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
      ``Vdot + (1 - sigma) alpha3(||xt||)`` (eqn:Vdot_neg holds where it is <= 0; with the
      dynamic rule that of ``V + eta``: ``Vdot + eta' + (1 - sigma) alpha3``, section 10);
      ``t_decrease_margin_max`` and ``t_xt_max_after_entry``: where the maxima occur. For
      PETC only the sample intervals that start with ``||xt|| >= r`` (after ``t_0``) count:
      eqn:Vdot_neg is what a PETC period can guarantee there. ``decrease_margin_max_exit``:
      PETC, the same max over the other intervals (those that start inside the r-ball, where
      the held ``e`` is stale when the trajectory leaves it; -inf if none, and for the other
      rules).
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
    decrease_margin_max_exit: np.ndarray | None = None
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
    tau_probe2: jnp.ndarray  # PROBE: a second point to try after a false alarm (0: none)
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
    n_samples: jnp.ndarray  # PETC: sampling instants reached (the next is at n_samples * h)
    covered: jnp.ndarray  # PETC: the current sample interval started with ||xt|| >= r
    decrease_max_exit: jnp.ndarray  # PETC: decrease_max over the other intervals
    pert: object = ()  # a perturbed loop's lane state (_perturbed.PerturbedLane), else empty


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
