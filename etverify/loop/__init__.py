"""The event-triggered closed loop, defined once for the engine, certify and the theorems.

- :class:`Layout`: ``xi = [xt; xd; v]`` (eqn:u) and the integrated states ``y = [x; xd; w]``
  (engine) and ``z = [xt; xd; w]`` (certify), trigger state appended;
- the flows with the control held (eqn:xt_trig) and the error dynamics ``G`` with the control
  continuous (eqn:xt_uc);
- :class:`Trigger`, the seam a triggering rule plugs into, and :class:`StaticTrigger`, the
  paper's rule (eqn:trig_con);
- the ``L`` policies (Remark rem:Li): :data:`L_POLICIES`, :func:`next_L`, :func:`event_L`;
- :class:`ClosedLoop`: all of it for one problem, reference and rule.

See ``docs/closed_loop.md``.
"""

from etverify.loop._closed_loop import ClosedLoop
from etverify.loop._flow import (
    error_dynamics,
    held_flow_y,
    held_flow_z,
    held_rates,
    held_xi_rate_z,
    xi_of_y,
    xi_of_z,
)
from etverify.loop._layout import Layout
from etverify.loop._perturbation import SIGNAL_KINDS, Perturbation, Signal
from etverify.loop._policies import L_POLICIES, event_L, next_L
from etverify.loop._trigger import StaticTrigger, Trigger

__all__ = [
    "L_POLICIES",
    "SIGNAL_KINDS",
    "ClosedLoop",
    "Layout",
    "Perturbation",
    "Signal",
    "StaticTrigger",
    "Trigger",
    "error_dynamics",
    "event_L",
    "held_flow_y",
    "held_flow_z",
    "held_rates",
    "held_xi_rate_z",
    "next_L",
    "xi_of_y",
    "xi_of_z",
]
