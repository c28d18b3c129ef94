"""A job's result as the JSON object its command prints, with a readable ``repr``, ``to_dict``,
``to_json`` and its verdicts: a ``dict`` (so that code reading the command's JSON reads this
the same way) with a headline."""

from __future__ import annotations

import json
import math

from etverify.verdicts import jsonable


def finite_or_none(x):
    """``x`` as a float, or None where it is None or not finite (a JSON ``null``: a value not
    reached or not computed)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


class Report(dict):
    """A JSON-ready result; ``verdicts``: ``{name: status}`` of what it decided."""

    headline_keys: tuple = ()

    def to_dict(self) -> dict:
        """A plain dict of JSON values (non-finite floats as strings)."""
        return jsonable(dict(self))

    def to_json(self, **kwargs) -> str:
        return json.dumps(self.to_dict(), **kwargs)

    @property
    def verdicts(self) -> dict:
        return {}

    def __repr__(self) -> str:
        fields = ", ".join(f"{k}={self[k]!r}" for k in self.headline_keys if k in self)
        return f"{type(self).__name__}({fields}, verdicts={self.verdicts!r})"


class BoundsReport(Report):
    """What ``etverify bounds`` reports (:func:`etverify.bounds_report`)."""

    headline_keys = ("problem", "reference", "R", "verdict", "L_certified", "L_claimed",
                     "T_theorem1", "T_theorem3")

    @property
    def verdicts(self) -> dict:
        out = {"L(R) eqn:lip_gamma": self.get("verdict")}
        if "decrease_A1" in self:
            out["(A1) decrease"] = self["decrease_A1"].get("status")
        return out


class Certificate(Report):
    """What ``etverify certify --json`` prints for a triggering rule
    (:func:`etverify.certify.certificate`)."""

    headline_keys = ("problem", "reference", "T_certified", "guarantee", "period_certified")

    @property
    def verdicts(self) -> dict:
        return {p["name"]: p["verdict"] for p in self.get("premises", [])}
