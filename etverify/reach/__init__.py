"""Certified reach sets of the event-triggered loop (docs/reach.md)."""

from etverify.reach._ultimate import UltimateBound, ultimate_bound

__all__ = ["UltimateBound", "ultimate_bound"]
