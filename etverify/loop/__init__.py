"""The event-triggered closed loop, defined once for the engine, certify and the theorems.

- :class:`Layout`: ``xi = [xt; xd; v]`` (eqn:u) and the integrated states ``y = [x; xd; w]``
  (engine) and ``z = [xt; xd; w]`` (certify), trigger state appended;
- the flows with the control held (eqn:xt_trig) and the error dynamics ``G`` with the control
  continuous (eqn:xt_uc);
- :class:`Trigger`, the seam a triggering rule plugs into, :class:`StaticTrigger`, the
  paper's rule (eqn:trig_con), :class:`DynamicTrigger` and :class:`PeriodicTrigger`;
- :class:`TriggerSpec` and :func:`trigger_spec`: a rule and its parameters as the command line
  and a sweep's TOML give them, validated once for every job;
- the ``L`` policies (Remark rem:Li): :data:`L_POLICIES`, :func:`next_L`, :func:`event_L`;
- :class:`ClosedLoop`: all of it for one problem, reference and rule.

See ``docs/closed_loop.md``.
"""

from ._closed_loop import ClosedLoop as ClosedLoop
from ._flow import error_dynamics as error_dynamics
from ._flow import held_flow_y as held_flow_y
from ._flow import held_flow_z as held_flow_z
from ._flow import held_rates as held_rates
from ._flow import held_xi_rate_z as held_xi_rate_z
from ._flow import xi_of_y as xi_of_y
from ._flow import xi_of_z as xi_of_z
from ._layout import Layout as Layout
from ._perturbation import SIGNAL_KINDS as SIGNAL_KINDS
from ._perturbation import Perturbation as Perturbation
from ._perturbation import Signal as Signal
from ._perturbation import disturbed_ultimate_bound as disturbed_ultimate_bound
from ._perturbation import inter_event_bound_model as inter_event_bound_model
from ._policies import L_POLICIES as L_POLICIES
from ._policies import event_L as event_L
from ._policies import next_L as next_L
from ._spec import OWNER as OWNER
from ._spec import RULES as RULES
from ._spec import USES as USES
from ._spec import TriggerSpec as TriggerSpec
from ._spec import parse_rules as parse_rules
from ._spec import trigger_spec as trigger_spec
from ._trigger import DynamicTrigger as DynamicTrigger
from ._trigger import PeriodicTrigger as PeriodicTrigger
from ._trigger import StaticTrigger as StaticTrigger
from ._trigger import Trigger as Trigger

__all__ = [
    "ClosedLoop",
    "DynamicTrigger",
    "Perturbation",
    "SIGNAL_KINDS",
    "Signal",
    "disturbed_ultimate_bound",
    "inter_event_bound_model",
    "error_dynamics",
    "event_L",
    "held_flow_y",
    "held_flow_z",
    "held_rates",
    "held_xi_rate_z",
    "L_POLICIES",
    "Layout",
    "next_L",
    "OWNER",
    "parse_rules",
    "PeriodicTrigger",
    "RULES",
    "StaticTrigger",
    "Trigger",
    "trigger_spec",
    "TriggerSpec",
    "USES",
    "xi_of_y",
    "xi_of_z",
]
