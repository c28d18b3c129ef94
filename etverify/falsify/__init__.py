"""The search for extreme trajectories over a region (``etverify falsify``): the shortest
inter-event time, or the largest violation of the sweep's other checks. A space-filling sample
of ``(x0, phase)`` and then a batched evolution strategy around the best few, with the
engine's batched rollout as the inner loop (docs/falsify.md). What it finds is a witness: an
upper end for the true minimum that ``etverify certify`` bounds from below.
"""

from etverify.falsify._design import design_block, latin_hypercube, to_region
from etverify.falsify._objectives import OBJECTIVES, losses
from etverify.falsify._search import FalsifyResult, falsify

__all__ = [
    "OBJECTIVES",
    "FalsifyResult",
    "design_block",
    "falsify",
    "latin_hypercube",
    "losses",
    "to_region",
]
