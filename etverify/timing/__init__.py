"""The timing map: a partition of the event-state set (tracking error x reference time) with a
certified lower and upper bound on the next inter-event time per cell and the cells the next
event state can lie in (docs/timing_map.md), and its check against simulated trajectories.
"""

from ._map import TimingMap as TimingMap
from ._map import map_json as map_json
from ._map import summary as summary
from ._map import timing_map as timing_map
from ._partition import Cells as Cells
from ._partition import cells_containing as cells_containing
from ._partition import cells_meeting as cells_meeting
from ._partition import norm_range as norm_range
from ._simulated import Check as Check
from ._simulated import check_map as check_map
from ._upper import UpperGrid as UpperGrid
from ._upper import upper_grid as upper_grid

__all__ = [
    "Cells",
    "cells_containing",
    "cells_meeting",
    "Check",
    "check_map",
    "map_json",
    "norm_range",
    "summary",
    "timing_map",
    "TimingMap",
    "upper_grid",
    "UpperGrid",
]
