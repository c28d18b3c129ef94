"""Certified reach sets of the event-triggered loop (docs/reach.md): the tube of ``||xt||``
and the event states by time window (:func:`reach_tube`), the ultimate bound after the first
entry into the r-ball (:func:`ultimate_bound`), a certified decay rate of a quadratic ``W``
that tightens the tube and the settling time (:func:`region_decay_rate`), and the whole job
with its premises (:func:`reach_set`), checked against simulated trajectories
(:func:`check_reach`)."""

from ._check import check_reach as check_reach
from ._check import simulate_region as simulate_region
from ._decay import DecayRate as DecayRate
from ._decay import region_decay_rate as region_decay_rate
from ._result import ReachResult as ReachResult
from ._result import reach as reach_set
from ._result import reach_json as reach_json
from ._tube import Tube as Tube
from ._tube import reach_tube as reach_tube
from ._ultimate import UltimateBound as UltimateBound
from ._ultimate import ultimate_bound as ultimate_bound

__all__ = [
    "DecayRate",
    "ReachResult",
    "Tube",
    "UltimateBound",
    "check_reach",
    "reach_json",
    "region_decay_rate",
    "reach_set",
    "reach_tube",
    "simulate_region",
    "ultimate_bound",
]
