"""A certified lower bound on every inter-event time over a region of initial states and
reference phases (interval enclosures of the held-control flow, branch and bound).
"""

from etverify.certify._box import BoxParams, ThresholdTable, threshold_lower, threshold_table
from etverify.certify._event_set import mode_hull
from etverify.certify._region import CertifyResult, Region
from etverify.certify._search import certify, initial_set_bounds, point_bounds
from etverify.loop import L_POLICIES

__all__ = [
    "BoxParams",
    "CertifyResult",
    "L_POLICIES",
    "Region",
    "ThresholdTable",
    "certify",
    "initial_set_bounds",
    "mode_hull",
    "point_bounds",
    "threshold_lower",
    "threshold_table",
]
