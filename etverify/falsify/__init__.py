"""The search for extreme trajectories over a region (``etverify falsify``): the shortest
inter-event time, or the largest violation of the sweep's other checks. A space-filling sample
of ``(x0, phase)`` and then a batched evolution strategy around the best few, with the
engine's batched rollout as the inner loop (docs/falsify.md). What it finds is a witness: an
upper end for the true minimum that ``etverify certify`` bounds from below.
:func:`falsify_period` searches for the shortest PETC period that breaks eqn:Vdot_neg.
"""

from etverify._job import callable_module as _callable_module

from ._design import design_block as design_block
from ._design import latin_hypercube as latin_hypercube
from ._design import near_reference_starts as near_reference_starts
from ._design import to_region as to_region
from ._objectives import OBJECTIVES as OBJECTIVES
from ._period import PeriodSearch as PeriodSearch
from ._period import falsify_period as falsify_period
from ._search import FalsifyResult as FalsifyResult
from ._search import falsify as falsify

_callable_module(__name__, falsify)  # etverify.falsify(...) runs falsify

__all__ = [
    "design_block",
    "falsify",
    "falsify_period",
    "FalsifyResult",
    "latin_hypercube",
    "near_reference_starts",
    "OBJECTIVES",
    "PeriodSearch",
    "to_region",
]
