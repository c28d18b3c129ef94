"""One closed loop: a problem, a reference and a triggering rule, with the functions the engine
and certify integrate and watch."""

from __future__ import annotations

import inspect

import jax.numpy as jnp

from etverify.errors import InputError
from etverify.loop._flow import (
    disturbed_flow_y,
    error_dynamics,
    held_flow_y,
    held_flow_z,
    held_xi_rate_z,
    xi_of_y,
    xi_of_z,
)
from etverify.loop._layout import Layout
from etverify.loop._perturbation import Perturbation, signal_at, step_signals
from etverify.loop._trigger import StaticTrigger, Trigger


class ClosedLoop:
    """The event-triggered closed loop (eqn:xt_trig, eqn:trig_con) of ``problem`` tracking
    ``reference`` under ``trigger`` (default: the paper's static rule, :class:`StaticTrigger`).

    **Attributes** (functions of JAX arrays, float64):

    - ``layout``: the :class:`Layout` (``trigger.state_dim`` entries of trigger state appended
      to the integrated state);
    - ``G(xi)``: the error dynamics with the control continuous (eqn:xt_uc);
    - engine coordinates ``y = [x; xd; w; eta]``: ``xi_y(y, mode)``, ``flow_y(y, u, mode,
      xi_hold, L)``, ``initial_y(x0, xd0, w0)``, ``event_parts(xi, started, xi_hold, L, eta,
      before)``;
    - certify coordinates ``z = [xt; xd; w]``: ``xi_z(z, mode)``, ``flow_z(z, u, mode)``,
      ``xi_rate_z(z, u, mode)``, ``control_z(z, mode) = gamma(xi)``;
    - with an active ``perturbation`` (docs/perturbation.md; the static rule only): the state
      ``y = [x; xd; w; t]`` carries the clock, ``step_signals``, ``perturbed_flow_y(y, u, mode,
      held)`` (the disturbance in the plant) and ``measured_xi_y(y, mode, held)`` (the noise on
      the measured plant state: what the trigger and the controller see).
    """

    def __init__(self, problem, reference, trigger: Trigger | None = None,
                 perturbation: Perturbation | None = None):
        self.problem = problem
        self.reference = reference
        self.trigger = StaticTrigger(problem) if trigger is None else trigger
        self.perturbation = perturbation if perturbation is not None and \
            perturbation.active else None
        if self.perturbation is not None and int(self.trigger.state_dim) != 0:
            raise InputError("perturbation", "the static trigger (eqn:trig_con): a rule with "
                             "state is not simulated under perturbation")
        clock = 0 if self.perturbation is None else 1
        self.layout = Layout(problem.n, problem.q, int(self.trigger.state_dim), clock)
        # a rule of one's own may keep the 4-argument state_rate (no frozen side)
        self._rate_takes_side = "outside" in inspect.signature(
            self.trigger.state_rate).parameters
        self.r = float(problem.r)
        self.G = error_dynamics(problem, reference)
        self.xi_y = xi_of_y(reference, self.layout)
        self._plant_flow_y = held_flow_y(problem, reference, self.layout)
        if self.layout.extra == 0:
            self.xi_z = xi_of_z(reference, self.layout)
            self.flow_z = held_flow_z(problem, reference, self.layout)
            self.xi_rate_z = held_xi_rate_z(reference, self.layout, self.flow_z)
        # certify encloses the static rule only; with trigger state it has no z functions.
        if self.perturbation is not None:
            self._disturbed_flow_y = disturbed_flow_y(problem, reference, self.layout)

    def step_signals(self, y, seeds, pending, t_arrival, tables=(None, None)):
        """The perturbation's values held over a step from ``y`` (its clock): see
        :func:`etverify.loop._perturbation.step_signals`."""
        return step_signals(self.perturbation, self.problem.w_dim, self.problem.n,
                            self.layout.time(y), seeds, pending, t_arrival, tables)

    def perturbed_flow_y(self, y, u, mode, held):
        """``y' = [f(x, u) + E w(t); f_r(xd, v); w'; 1]`` with ``u`` held (``held``: the
        step's :class:`~etverify.loop._perturbation.StepSignals`)."""
        w = signal_at(self.perturbation.disturbance, self.problem.w_dim, self.layout.time(y),
                      held.w)
        return self._disturbed_flow_y(y, u, mode, w)

    def measured_xi_y(self, y, mode, held):
        """``xi + [n(t); 0; 0]``: what the trigger and the controller see."""
        xi = self.xi_y(y, mode)
        noise = self.perturbation.noise
        if noise is None or not noise.active:
            return xi
        n = signal_at(noise, self.problem.n, self.layout.time(y), held.n)
        return jnp.concatenate([xi[:self.layout.n] + n, xi[self.layout.n:]])

    def control_z(self, z, mode):
        """``gamma(xi)`` at a state in ``z`` coordinates (eqn:u)."""
        return self.problem.controller(self.xi_z(z, mode))

    def initial_y(self, x0, xd0, w0):
        """``y(0) = [x0; xd0; w0; eta(0)]``."""
        eta0 = self.trigger.initial_state() if self.layout.extra else None
        return self.layout.join_state(jnp.asarray(x0, jnp.float64), xd0, w0, eta0)

    def flow_y(self, y, u, mode, xi_hold=None, L=None, outside=None):
        """``y'`` with the control ``u = gamma(xi(t_i))`` held: the plant, the reference, the
        exosystem and (with trigger state) ``eta' = trigger.state_rate``, which needs the held
        ``xi_hold = xi(t_i)`` and ``L = L_i`` (``outside``: the side of the r-sphere for the
        rule's rate, frozen over a step; default ``||xt|| >= r`` at ``y``)."""
        plant = self._plant_flow_y(y, u, mode)
        if self.layout.extra == 0:
            return plant
        xi = self.xi_y(y, mode)
        s = _norm(xi[:self.layout.n])
        eta = self.layout.trigger_state(y)
        if outside is None or not self._rate_takes_side:
            eta_dot = self.trigger.state_rate(s, xi_hold - xi, L, eta)
        else:
            eta_dot = self.trigger.state_rate(s, xi_hold - xi, L, eta, outside=outside)
        return jnp.concatenate([plant, eta_dot])

    def event_parts(self, xi, started, xi_hold, L, eta, before):
        """The trigger's parts of the event function at ``xi``: ``(h1, h2, s)`` with
        ``h1 = trigger.value(s, xi_hold - xi, L, eta)`` (``before`` until ``t_0``, where no
        control is held), ``h2 = ||xt|| - r`` and ``s = ||xt||`` (eqn:trig_con)."""
        s = _norm(xi[:self.layout.n])
        h1 = jnp.where(started, self.trigger.value(s, xi_hold - xi, L, eta), before)
        return h1, s - self.r, s


def _norm(xt):
    """``||xt||`` as the engine computes it."""
    return jnp.sqrt(jnp.sum(xt * xt))
