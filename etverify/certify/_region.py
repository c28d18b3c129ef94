"""The region a certificate covers and the certificate's result."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from etverify.errors import InputError

_CHUNK = 4096  # boxes per compiled evaluation


@dataclass(frozen=True)
class Region:
    """Initial states ``x(0)`` in the box ``[x0_lo, x0_hi]``, phases in ``[phase_lo, phase_hi]``,
    events with ``t_i`` in ``[0, horizon]``."""

    x0_lo: np.ndarray
    x0_hi: np.ndarray
    phase_lo: float
    phase_hi: float
    horizon: float

    def validated(self, n: int) -> Region:
        lo = np.asarray(self.x0_lo, np.float64).reshape(-1)
        hi = np.asarray(self.x0_hi, np.float64).reshape(-1)
        if lo.shape != (n,) or hi.shape != (n,) or not (np.all(np.isfinite(lo))
                                                        and np.all(np.isfinite(hi))):
            raise InputError("x0-box", f"{n} finite lower and {n} finite upper bounds",
                             (lo.tolist(), hi.tolist()))
        if np.any(lo > hi):
            raise InputError("x0-box", "lo <= hi in every coordinate", (lo.tolist(), hi.tolist()))
        if not (math.isfinite(self.phase_lo) and math.isfinite(self.phase_hi)
                and self.phase_lo <= self.phase_hi):
            raise InputError("phases", "finite lo <= hi", (self.phase_lo, self.phase_hi))
        if not (math.isfinite(self.horizon) and self.horizon > 0):
            raise InputError("horizon", "a finite number > 0", self.horizon)
        return Region(lo, hi, float(self.phase_lo), float(self.phase_hi), float(self.horizon))


@dataclass(frozen=True)
class CertifyResult:
    """``T_certified``: the certified bound (s); ``T_centres``: the smallest bound found at a
    point of the event-state set (no refinement of this method can certify more); ``box``: the
    box that attains ``T_certified``; the rest describe the enclosure and the work done."""

    T_certified: float
    T_centres: float
    box: dict
    boxes: int
    rounds: int
    converged: bool
    seconds: float
    V_bar: float
    R0_max: float
    L0_cap: np.ndarray
    policy: str
    covers: str
    premises: tuple[str, ...]
    notes: tuple[str, ...] = ()
    premise_verdicts: tuple = ()  # Verdicts of certify._premises (empty: not checked)
    guarantee: str = "conditional"  # "certified" | "conditional" | "none" (_premises.guarantee)
    # what ended the branch and bound: "converged", "budget", "round cap", "premise FALSIFIED"
    # or "no boxes"
    stopped_by: str = "converged"
    # under an additive disturbance (certify's ``disturbance``): w_max, c_E, R_w, V_bar_w, ...
    # (None: the nominal loop, and absent from to_dict)
    disturbance: dict | None = None
    # under measurement noise and/or a delay (certify's ``noise``, ``delay``): their data
    perturbation: dict | None = None

    @property
    def verdicts(self) -> dict:
        """``{premise: status}`` of the premises checked."""
        return {v.check: v.status for v in self.premise_verdicts}

    def to_dict(self) -> dict:
        """The result as JSON values (the premises as their verdicts' dicts)."""
        from etverify.verdicts import jsonable

        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["premise_verdicts"] = [v.to_dict() for v in self.premise_verdicts]
        for key in ("disturbance", "perturbation"):
            if d[key] is None:
                del d[key]
        return jsonable(d)

    def to_json(self, **kwargs) -> str:
        import json

        return json.dumps(self.to_dict(), **kwargs)

    def __repr__(self) -> str:
        return (f"CertifyResult(T_certified={self.T_certified!r}, guarantee={self.guarantee!r}, "
                f"T_centres={self.T_centres!r}, boxes={self.boxes}, rounds={self.rounds}, "
                f"converged={self.converged}, verdicts={self.verdicts!r})")
