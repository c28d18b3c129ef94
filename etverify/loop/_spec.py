"""The triggering rule of a run as the command line and the sweep's TOML give it: one
validation for every job (``simulate``, ``sweep``, ``verify``, ``certify``, ``figures``).

A :class:`TriggerSpec` names the rule (``"static"``: eqn:trig_con; ``"dynamic"``: an internal
``eta`` with ``eta' = -lambda eta + g`` and an event when ``eta + theta g <= 0``; ``"petc"``:
eqn:trig_con checked only at ``t = k h``, with ``sigma_check`` for ``sigma`` if given;
docs/theory.md section 10) and its parameters, and
maps onto :class:`~etverify.engine.EngineConfig` (:meth:`TriggerSpec.engine`).
:func:`trigger_spec` validates, naming the offending field as the caller spells it (a flag
``eta-rate`` or a TOML key ``trigger.eta_rate``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from etverify.errors import InputError

RULES = ("static", "dynamic", "petc")
# The parameters each rule reads (a parameter given for a rule that does not read it is an
# error: it would be silently ignored).
USES = {"static": (), "dynamic": ("eta_rate", "theta"), "petc": ("period", "sigma_check")}
# sigma_check None: PETC checks eqn:trig_con with the problem's own sigma
DEFAULTS = {"eta_rate": 1.0, "theta": 1.0, "period": 1e-3, "sigma_check": None}
OWNER = {"eta_rate": "dynamic", "theta": "dynamic", "period": "petc", "sigma_check": "petc"}


class TriggerSpec(NamedTuple):
    """A validated rule and its parameters (those the rule does not read are their
    defaults)."""

    rule: str = "static"
    eta_rate: float = DEFAULTS["eta_rate"]
    theta: float = DEFAULTS["theta"]
    period: float = DEFAULTS["period"]
    sigma_check: float | None = DEFAULTS["sigma_check"]

    def engine(self, config):
        """``config`` (an :class:`~etverify.engine.EngineConfig`) with this rule."""
        return config._replace(trigger=self.rule, eta_rate=self.eta_rate, theta=self.theta,
                               trigger_period=self.period,
                               trigger_sigma_check=self.sigma_check)

    def params(self) -> dict:
        """The parameters this rule reads and that are set, ``{name: value}``."""
        return {k: getattr(self, k) for k in USES[self.rule] if getattr(self, k) is not None}

    def label(self) -> str:
        """``static``, ``dynamic (lambda 1, theta 1)`` or ``petc (h 0.001 s)``."""
        if self.rule == "dynamic":
            return f"dynamic (lambda {self.eta_rate:g}, theta {self.theta:g})"
        if self.rule == "petc":
            if self.sigma_check is not None:
                return f"petc (h {self.period:g} s, sigma_check {self.sigma_check:g})"
            return f"petc (h {self.period:g} s)"
        return "static"

    def flags(self) -> list[str]:
        """The command-line flags that select this rule (empty for the static rule)."""
        if self.rule == "dynamic":
            return ["--trigger dynamic", f"--eta-rate {self.eta_rate!r}",
                    f"--theta {self.theta!r}"]
        if self.rule == "petc":
            return ["--trigger petc", f"--period {self.period!r}"] + (
                [] if self.sigma_check is None else [f"--sigma-check {self.sigma_check!r}"])
        return []


def _positive(field: str, value) -> float:
    if (isinstance(value, bool) or not isinstance(value, (int, float))
            or not math.isfinite(float(value)) or not value > 0):
        raise InputError(field, "a finite number > 0", value)
    return float(value)


def _sigma_check(field: str, value) -> float:
    if (isinstance(value, bool) or not isinstance(value, (int, float))
            or not 0.0 < float(value) < 1.0):
        raise InputError(field, "a number in the open interval (0, 1)", value)
    return float(value)


def trigger_spec(rule=None, eta_rate=None, theta=None, period=None, sigma_check=None, *,
                 names=None, rules_using=None) -> TriggerSpec:
    """The validated :class:`TriggerSpec` of ``rule`` (None: static) and the parameters given
    (None: not given, the default).

    ``names`` maps ``rule``, ``eta_rate``, ``theta``, ``period``, ``sigma_check`` to the field
    names an error shows (default: the flags ``trigger``, ``eta-rate``, ``theta``,
    ``period``, ``sigma-check``), and ``only``
    to the accepted-range text of a parameter of another rule (``{rule}``: the rule that
    reads it);
    ``rules_using``: the rules whose parameters may be given (default ``(rule,)``; a sweep
    that also compares rules passes them all). Raises :class:`InputError`."""
    names = {"rule": "trigger", "eta_rate": "eta-rate", "theta": "theta", "period": "period",
             "sigma_check": "sigma-check", "only": "only with --trigger {rule}",
             **(names or {})}
    rule = "static" if rule is None else rule
    if rule not in RULES:
        raise InputError(names["rule"], f"one of {RULES}", rule)
    rules = tuple(rules_using) if rules_using is not None else (rule,)
    allowed = {p for r in rules for p in USES[r]}
    given = {"eta_rate": eta_rate, "theta": theta, "period": period,
             "sigma_check": sigma_check}
    values = dict(DEFAULTS)
    for key, value in given.items():
        if value is None:
            continue
        if key not in allowed:
            raise InputError(names[key], names["only"].format(rule=OWNER[key]), value)
        check = _sigma_check if key == "sigma_check" else _positive
        values[key] = check(names[key], value)
    return TriggerSpec(rule, values["eta_rate"], values["theta"], values["period"],
                       values["sigma_check"])


def parse_rules(text, field: str) -> tuple:
    """``"static,petc"`` (or a list) -> ``("static", "petc")``: known rules, no repeats."""
    items = [s.strip() for s in text.split(",")] if isinstance(text, str) else text
    if not isinstance(items, (list, tuple)) or not all(isinstance(s, str) for s in items):
        raise InputError(field, f"a list of rules from {RULES}", text)
    bad = [s for s in items if s not in RULES]
    if bad or len(set(items)) != len(items) or not items:
        raise InputError(field, f"distinct rules from {RULES}", text)
    return tuple(items)
