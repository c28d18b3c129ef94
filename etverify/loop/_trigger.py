"""Triggering rules: the seam where a rule plugs into the closed loop, and the paper's static
rule (eqn:trig_con).

A rule decides when the control is recomputed. The closed loop asks it for

- ``state_dim``: the length of its internal state ``eta``, appended to the integrated state
  (``y = [x; xd; w; eta]``) and integrated with the plant (0: no state);
- ``period``: ``None`` when its event function is watched continuously (events located to
  the engine's tolerance), or ``h > 0`` when it is only checked at ``t = k h``;
- ``initial_state()``: ``eta(0)`` (length ``state_dim``);
- ``state_rate(s, e, L, eta[, outside=None])``: ``eta'`` with the control held (optional
  ``outside``: the side of the r-sphere to use, frozen by the engine over each step; default
  ``s >= r``; a rule without the parameter evaluates its own switch);
- ``value(s, e, L, eta)``: the trigger part ``h1`` of the event function, ``>= 0`` when the
  rule asks for an event (the event itself also needs ``h2 = ||xt|| - r >= 0``);
- ``at_event(eta)``: ``eta`` just after an event.

Here ``s = ||xt||``, ``e = xi(t_i) - xi`` (eqn:edef) and ``L = L_i``. A dynamic rule with
``eta' = -lambda eta + g``, ``g = sigma alpha3(s) - beta(s) L^T |e|`` and an event when
``eta + theta g <= 0`` is ``state_dim = 1``, ``state_rate = -lambda eta + g`` and
``value = -(eta + theta g)``; a periodic event-triggered rule is the static value with
``period = h``: :class:`DynamicTrigger` and :class:`PeriodicTrigger` (docs/theory.md
section 10).
"""

from __future__ import annotations

from typing import Protocol

import jax.numpy as jnp


class Trigger(Protocol):
    """The interface of a triggering rule (see the module docstring)."""

    state_dim: int
    period: float | None

    def initial_state(self): ...

    def state_rate(self, s, e, L, eta, outside=None): ...

    def value(self, s, e, L, eta): ...

    def at_event(self, eta): ...


class StaticTrigger:
    """eqn:trig_con: an event when ``L_i^T |e| >= sigma alpha3(||xt||) / beta(||xt||)`` (and
    ``||xt|| >= r``).

    ``h1 = L^T |e| - sigma alpha3(max(s, r/2)) / beta(max(s, r/2))``: the threshold is only
    used where ``s >= r``; the floor keeps ``alpha3 / beta`` finite at ``xt = 0``, and it lies
    below ``r`` so that ``h1`` is smooth across the r-sphere. A kink at ``s = r`` itself (a
    floor of ``r``) would be inside every step that enters the ball, where the step's cubic
    interpolant of ``h1`` then errs by ``~tau^2 |d threshold/dt|``: enough to hide a trigger
    window that opens a microsecond before an entry. No internal state; watched continuously.
    """

    state_dim = 0
    period = None

    def __init__(self, problem):
        self.problem = problem
        self.r = float(problem.r)
        self.threshold_floor = 0.5 * self.r

    @property
    def sampled(self) -> bool:
        return self.period is not None

    def lhs(self, e, L):
        """``L^T |e|``, the left side of eqn:trig_con."""
        return jnp.sum(L * jnp.abs(e))

    def threshold(self, s):
        """``sigma alpha3(s) / beta(s)``, the right side of eqn:trig_con."""
        return self.problem.trigger_threshold(s)

    def initial_state(self):
        return jnp.zeros((0,), jnp.float64)

    def state_rate(self, s, e, L, eta, outside=None):
        return jnp.zeros((0,), jnp.float64)

    def value(self, s, e, L, eta):
        # The threshold first, then the sum: the engine's order of operations.
        threshold = self.threshold(jnp.maximum(s, self.threshold_floor))
        return self.lhs(e, L) - threshold

    def at_event(self, eta):
        return eta


class DynamicTrigger(StaticTrigger):
    """The dynamic rule (docs/theory.md section 10, after Girard): with
    ``g = sigma alpha3(s) - beta(s) L_i^T |e|`` (``g <= 0`` is eqn:trig_con), an internal
    variable ``eta`` with ``eta' = -lambda eta + g`` while ``s >= r`` and ``eta' = -lambda eta``
    while ``s < r`` (0 before ``t_0``: the engine holds it there), and an event when ``s >= r``
    and ``eta + theta g <= 0``. ``eta`` is not reset at events.

    ``value = -(eta + theta g)`` (``>= 0`` asks for an event), ``state_dim = 1``.
    """

    state_dim = 1
    period = None

    def __init__(self, problem, eta_rate: float, theta: float):
        super().__init__(problem)
        self.eta_rate = float(eta_rate)
        self.theta = float(theta)
        self.sigma = float(problem.sigma)

    def g(self, s, e, L):
        """``sigma alpha3(s) - beta(s) L^T |e|``: ``<= 0`` where eqn:trig_con holds."""
        lyap = self.problem.lyapunov
        return self.sigma * lyap.alpha3(s) - lyap.beta(s) * self.lhs(e, L)

    def initial_state(self):
        return jnp.zeros((1,), jnp.float64)

    def state_rate(self, s, e, L, eta, outside=None):
        # The switch at s = r makes eta' jump by g; an integrator must not sample both sides
        # in one step (RK4's last stage past the sphere put a full tau g / 6 into eta: -2.8e-5
        # at a graze exit with L^T|e| ~ 520), so the engine freezes the side per step.
        where = s >= self.r if outside is None else outside
        g = jnp.where(where, self.g(s, e, L), 0.0)
        return -self.eta_rate * eta + g

    def value(self, s, e, L, eta):
        return -(eta[0] + self.theta * self.g(s, e, L))

    def at_event(self, eta):
        return eta


class PeriodicTrigger(StaticTrigger):
    """The periodic event-triggered rule (PETC, docs/theory.md section 10): the static
    condition eqn:trig_con checked only at ``t = k h``, with ``sigma_check`` in place of the
    problem's ``sigma`` when given (a stricter ``sigma_check < sigma`` leaves room for ``|e|``
    to grow between samples: the period that keeps eqn:Vdot_neg with ``sigma`` between them
    is what ``etverify certify --trigger petc`` certifies). ``period = h`` tells the engine to
    evaluate ``value`` at the samples only.
    """

    def __init__(self, problem, period: float, sigma_check: float | None = None):
        super().__init__(problem)
        self.period = float(period)
        self.sigma_check = None if sigma_check is None else float(sigma_check)

    def threshold(self, s):
        """``sigma_check alpha3(s) / beta(s)`` (``sigma`` when ``sigma_check`` is None)."""
        if self.sigma_check is None:
            return self.problem.trigger_threshold(s)
        lyap = self.problem.lyapunov
        return self.sigma_check * lyap.alpha3(s) / lyap.beta(s)
