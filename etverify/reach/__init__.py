"""Certified reach sets of the event-triggered loop (docs/reach.md)."""
