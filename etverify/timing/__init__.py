"""The timing map: a partition of the event-state set (tracking error x reference time) with a
certified lower and upper bound on the next inter-event time per cell and the cells the next
event state can lie in (docs/timing_map.md)."""

from etverify.timing._map import TimingMap, map_json, summary, timing_map
from etverify.timing._partition import Cells, cells_containing, cells_meeting
from etverify.timing._upper import UpperGrid, upper_grid

__all__ = [
    "Cells",
    "TimingMap",
    "UpperGrid",
    "cells_containing",
    "cells_meeting",
    "map_json",
    "summary",
    "timing_map",
    "upper_grid",
]
