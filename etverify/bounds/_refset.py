"""The W-part of ``S(R)`` (eqn:Sdef): which ``[xd; v]`` a claim of eqn:lip_gamma must cover.

Three sets, named in every output:

- ``"trajectory"`` (default): what the reference itself visits over the phases and horizon in
  question, a union of boxes, one per time cell, each an enclosure of ``[xd; v]`` at reference
  times in the cell (``certify``'s ``reference_state_cells``: the cones of the certified rate bound
  from the cell's two ends, ``v`` by interval evaluation of ``exo_output`` over the modes
  taken). Certified bounds cover the bounding box of the union (pairs of points of the set
  have their segment in its convex hull, eqn:lip_gamma by the mean value theorem); points
  (samples, counterexamples) are drawn from the union itself;
- ``"ball"``: the paper's ``||[xd; v]|| <= d``, ``d`` given by the user (default: the norm
  of the reference box's corner, an upper bound of ``||[xd; v]||``);
- ``"box"``: the reference's bounds box (A3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from etverify.errors import InputError

KINDS = ("trajectory", "ball", "box")
CELLS = 256  # time cells of the trajectory set (a fixed count: one compile per problem)


@dataclass(frozen=True, eq=False)
class ReferenceSet:
    """Which ``W`` in ``S(R) = {V(xt) <= alpha2(R)} x W``.

    **Arguments:** ``kind``: one of :data:`KINDS`; ``d``: the ball's radius (``"ball"`` only;
    None: the reference box's corner norm); ``phases``: ``(lo, hi)`` reference phases and
    ``horizon``: the run's length, so that ``"trajectory"`` covers reference times in
    ``[lo, hi + horizon]``; ``cells``: the number of time cells.
    """

    kind: str = "trajectory"
    d: float | None = None
    phases: tuple[float, float] = (0.0, 2 * math.pi)
    horizon: float = 20.0
    cells: int = CELLS

    def validated(self) -> ReferenceSet:
        """Self, or :class:`InputError` naming the bad field and the accepted range."""
        if self.kind not in KINDS:
            raise InputError("reference_set", f"one of {KINDS}", self.kind)
        if self.d is not None and not (math.isfinite(self.d) and self.d > 0):
            raise InputError("d", "a finite number > 0", self.d)
        if self.d is not None and self.kind != "ball":
            raise InputError("d", "only with reference_set 'ball'", self.d)
        lo, hi = (float(p) for p in self.phases)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise InputError("phases", "finite LO <= HI", self.phases)
        if not (math.isfinite(self.horizon) and self.horizon >= 0):
            raise InputError("horizon", "a finite number >= 0", self.horizon)
        if not (isinstance(self.cells, int) and 1 <= self.cells <= 4096):
            raise InputError("cells", "an integer in [1, 4096]", self.cells)
        return self


    def to_dict(self) -> dict:
        return {"kind": self.kind, "d": self.d, "phases": [float(p) for p in self.phases],
                "horizon": float(self.horizon), "cells": int(self.cells)}

    @staticmethod
    def from_dict(data: dict) -> ReferenceSet:
        return ReferenceSet(kind=data["kind"], d=data.get("d"),
                            phases=tuple(data.get("phases", (0.0, 2 * math.pi))),
                            horizon=float(data.get("horizon", 20.0)),
                            cells=int(data.get("cells", CELLS))).validated()


def as_reference_set(spec) -> ReferenceSet:
    """A :class:`ReferenceSet` from itself or a kind name (``"trajectory"``, ``"ball"``,
    ``"box"``, each with its defaults)."""
    if isinstance(spec, ReferenceSet):
        return spec.validated()
    if isinstance(spec, str):
        return ReferenceSet(kind=spec).validated()
    if isinstance(spec, dict):
        return ReferenceSet.from_dict(spec)
    raise InputError("reference_set", f"one of {KINDS} or a ReferenceSet", spec)
