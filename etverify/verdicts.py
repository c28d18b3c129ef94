"""The three verdicts of docs/theory.md section 8, each with its evidence.

``VERIFIED``: a sound argument (interval enclosure with outward rounding) covers the whole set.
``FALSIFIED``: a concrete, replayable counterexample (a point pair, a trajectory and event index).
``UNKNOWN``: neither; ``bracket`` holds the best bounds found (e.g. sampled <= claim < certified).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

VERIFIED = "VERIFIED"
FALSIFIED = "FALSIFIED"
UNKNOWN = "UNKNOWN"
STATUSES = (VERIFIED, FALSIFIED, UNKNOWN)


def _jsonable(x: Any) -> Any:
    """Plain Python values for ``json.dumps`` (arrays to lists, non-finite floats to strings)."""
    if isinstance(x, Verdict):
        return x.to_dict()
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if hasattr(x, "tolist") and not isinstance(x, (str, bytes)):
        return _jsonable(np.asarray(x).tolist())
    if isinstance(x, float) and not np.isfinite(x):
        return "inf" if x > 0 else ("-inf" if x < 0 else "nan")
    if isinstance(x, (np.bool_,)):
        return bool(x)
    return x


@dataclass(frozen=True)
class Verdict:
    """One check's outcome.

    **Arguments:** ``status``: one of ``VERIFIED``, ``FALSIFIED``, ``UNKNOWN``; ``check``: what
    was checked (e.g. ``"lipschitz L(R) eqn:lip_gamma"``); ``evidence``: what supports it (the
    set covered, the certified bound, a counterexample to replay); ``bracket``: ``(lower,
    upper)`` bounds of the checked quantity (scalars or arrays), where they exist.
    """

    status: str
    check: str = ""
    evidence: dict = field(default_factory=dict)
    bracket: tuple | None = None

    def __post_init__(self):
        if self.status not in STATUSES:
            raise ValueError(f"status must be one of {STATUSES}, got {self.status!r}")

    @property
    def verified(self) -> bool:
        return self.status == VERIFIED

    @property
    def falsified(self) -> bool:
        return self.status == FALSIFIED

    def to_dict(self) -> dict:
        out = {"status": self.status, "check": self.check, "evidence": _jsonable(self.evidence)}
        if self.bracket is not None:
            out["bracket"] = _jsonable(list(self.bracket))
        return out


def worst(statuses: Iterable[str]) -> str:
    """The worst of several statuses: any FALSIFIED, else any UNKNOWN (or none at all), else
    VERIFIED."""
    statuses = list(statuses)
    if FALSIFIED in statuses:
        return FALSIFIED
    if UNKNOWN in statuses or not statuses:
        return UNKNOWN
    return VERIFIED


def combine(verdicts: Iterable[Verdict], check: str = "") -> Verdict:
    """Worst of several verdicts on parts of one claim: any FALSIFIED, else any UNKNOWN."""
    verdicts = list(verdicts)
    return Verdict(worst(v.status for v in verdicts), check,
                   {"parts": [v.to_dict() for v in verdicts]})


def jsonable(x: Any) -> Any:
    """Public alias of the JSON conversion used by :meth:`Verdict.to_dict`."""
    return _jsonable(x)


def from_jsonable(x: Any) -> Any:
    """``x`` with the strings that :func:`jsonable` writes for non-finite floats read back, so
    that a report can format them (a controller NaN on ``S(R)`` gives inf brackets; a sampled
    sup over an empty sample is ``-inf``)."""
    if isinstance(x, dict):
        return {k: from_jsonable(v) for k, v in x.items()}
    if isinstance(x, list):
        return [from_jsonable(v) for v in x]
    return float(x) if x in ("inf", "-inf", "nan") else x
