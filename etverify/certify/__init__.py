"""A certified lower bound on every inter-event time over a region of initial states and
reference phases (interval enclosures of the held-control flow, branch and bound), and the
certificates of the three triggering rules (static, dynamic, PETC) built on it.

The pieces the timing map builds on are public too: the event-state set of a region
(:func:`event_states`, :func:`first_cover`, :func:`event_state_filter`), the per-box bound
(:func:`box_bound_kernel`, :func:`box_params`, :func:`interval_model`) and the premise checks
(:func:`start_premises`, :func:`conclude_premises`, :func:`premise_summary`).
"""

from etverify._job import callable_module as _callable_module
from etverify.loop import L_POLICIES as L_POLICIES

from ._box import BoxParams as BoxParams
from ._box import ThresholdTable as ThresholdTable
from ._box import box_bound_kernel as box_bound_kernel
from ._box import interval_model as interval_model
from ._box import picard_fixed_point as picard_fixed_point
from ._box import threshold_cells as threshold_cells
from ._box import threshold_lower as threshold_lower
from ._box import threshold_table as threshold_table
from ._measured import NoiseBound as NoiseBound
from ._premises import BoxCondition as BoxCondition
from ._premises import conclude as conclude_premises
from ._premises import condition_on_boxes as condition_on_boxes
from ._premises import event_state_flow as event_state_flow
from ._premises import premise_summary as premise_summary
from ._premises import start as start_premises
from ._region import CertifyResult as CertifyResult
from ._region import Region as Region
from ._rules import DYNAMIC_BASIS as DYNAMIC_BASIS
from ._rules import DYNAMIC_GAP as DYNAMIC_GAP
from ._rules import certificate as certificate
from ._rules import dynamic_fields as dynamic_fields
from ._rules import period_bracket as period_bracket
from ._rules import petc_certificate as petc_certificate
from ._rules import petc_period as petc_period
from ._rules import region_dict as region_dict
from ._rules import static_certificate as static_certificate
from ._rules import sweep_fields as sweep_fields
from ._search import EventStates as EventStates
from ._search import box_params as box_params
from ._search import certify as certify
from ._search import default_per_axis as default_per_axis
from ._search import event_set_data as event_set_data
from ._search import event_state_filter as event_state_filter
from ._search import event_states as event_states
from ._search import first_cover as first_cover
from ._search import grid_boxes as grid_boxes
from ._search import initial_set_bounds as initial_set_bounds
from ._search import point_bounds as point_bounds
from ._search import sublevel_radius as sublevel_radius

_callable_module(__name__, certify)  # etverify.certify(...) runs certify

__all__ = [
    "default_per_axis",
    "event_set_data",
    "grid_boxes",
    "box_bound_kernel",
    "box_params",
    "BoxParams",
    "certificate",
    "BoxCondition",
    "certify",
    "condition_on_boxes",
    "CertifyResult",
    "conclude_premises",
    "L_POLICIES",
    "NoiseBound",
    "DYNAMIC_BASIS",
    "dynamic_fields",
    "DYNAMIC_GAP",
    "event_state_filter",
    "event_state_flow",
    "event_states",
    "EventStates",
    "first_cover",
    "initial_set_bounds",
    "interval_model",
    "period_bracket",
    "petc_certificate",
    "petc_period",
    "picard_fixed_point",
    "point_bounds",
    "premise_summary",
    "Region",
    "region_dict",
    "static_certificate",
    "sublevel_radius",
    "start_premises",
    "sweep_fields",
    "threshold_cells",
    "threshold_lower",
    "threshold_table",
    "ThresholdTable",
]
