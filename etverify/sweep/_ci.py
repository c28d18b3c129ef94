"""A ``verify`` run's verdicts for CI: a JUnit XML report (one test case per check of the sweep,
per check of the bound stage and per radius at which the ``L(R)`` claim was decided) and a
short Markdown summary (for ``$GITHUB_STEP_SUMMARY`` or a merge-request note).

In the JUnit report a FALSIFIED verdict is a ``<failure>`` whose text has the counterexample
and the command that replays it, an UNKNOWN one is ``<skipped>`` with the reason or the
bracket ``[sampled, certified]`` left open, a VERIFIED one passes.
"""

from __future__ import annotations

import json
import shlex
import xml.etree.ElementTree as ET

from etverify.verdicts import FALSIFIED, UNKNOWN, VERIFIED


def _text(obj, limit: int = 2000) -> str:
    text = obj if isinstance(obj, str) else json.dumps(obj, default=str)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _bounds_replay(summary: dict, R: float) -> str:
    """The ``etverify bounds`` command that decides the claim at ``R`` again."""
    cfg = summary.get("config", {})
    parts = ["etverify", "bounds", "--problem", str(cfg.get("problem")),
             "--reference", str(summary["problem"]["reference"]), "--R", repr(float(R)),
             "--radii", "1"]
    for flag, key in (("--sigma", "sigma"), ("--r", "r")):
        if cfg.get(key) is not None:
            parts += [flag, repr(float(cfg[key]))]
    if cfg.get("gain") is not None:
        parts += ["--gain", ",".join(repr(float(g)) for g in cfg["gain"])]
    return " ".join(shlex.quote(p) for p in parts)


class Case:
    """One test case: ``name``, ``status`` (a verdict), ``message`` and ``details``."""

    def __init__(self, name: str, status: str, message: str = "", details: str = ""):
        self.name, self.status, self.message, self.details = name, status, message, details


def verdict_cases(summary: dict, bounds: dict | None = None) -> list[Case]:
    """The test cases of a ``verify`` summary (``summary.json``) and, if given, of its bound
    stage's report (``chunks/bounds.json``'s ``bounds``: the per-radius verdicts)."""
    cases = []
    verdicts = {**summary.get("checks", {}), **(summary.get("verdicts_bounds") or {})}
    for key, v in verdicts.items():
        ev = v.get("evidence") if isinstance(v.get("evidence"), dict) else {}
        ce = ev.get("counterexample")
        name = f"{key}: {v.get('check', key)}"
        if v["status"] == FALSIFIED:
            replay = ce.get("replay") if isinstance(ce, dict) else None
            if replay is None and isinstance(ce, dict) and "R" in ce:  # the bound stage's
                replay = _bounds_replay(summary, ce["R"])
            details = f"counterexample: {_text(ce)}" + (f"\nreplay: {replay}" if replay else "")
            cases.append(Case(name, FALSIFIED, "FALSIFIED", details))
        elif v["status"] == UNKNOWN:
            why = ev.get("reason") or ev.get("error") or _text(ev, 400)
            cases.append(Case(name, UNKNOWN, f"UNKNOWN: {_text(why, 400)}"))
        else:
            cases.append(Case(name, v["status"]))
    if bounds and "verdict_over_radii" in bounds:
        over = bounds["verdict_over_radii"]
        undecided = bounds.get("undecided") or []
        ce = bounds.get("counterexample")
        for R, status in zip(over["radii"], over["statuses"]):
            name = f"L(R) claim eqn:lip_gamma at R = {float(R):.6g}"
            replay = _bounds_replay(summary, R)
            if status == FALSIFIED:
                here = ce if isinstance(ce, dict) and abs(float(ce.get("R", -1)) - float(R)) \
                    <= 1e-12 * max(1.0, abs(float(R))) else None
                details = (f"counterexample: {_text(here)}\n" if here else "") + \
                    f"replay: {replay}"
                cases.append(Case(name, FALSIFIED, "FALSIFIED", details))
            elif status == UNKNOWN:
                open_ = [u for u in undecided
                         if abs(float(u["R"]) - float(R)) <= 1e-12 * max(1.0, abs(float(R)))]
                brackets = "; ".join(
                    f"L{u['component']} ({u.get('coordinate', '')}): bracket [sampled "
                    f"{u['sampled']:.15g}, certified {u['certified']:.15g}] against claim "
                    f"{u['claimed']:.15g}" for u in open_) or "undecided"
                cases.append(Case(name, UNKNOWN, f"UNKNOWN: {brackets}", f"replay: {replay}"))
            else:
                cases.append(Case(name, status))
    return cases


def junit_xml(summary: dict, bounds: dict | None = None, suite: str = "etverify verify") -> str:
    """The JUnit XML report of :func:`verdict_cases` (one ``<testsuite>``)."""
    cases = verdict_cases(summary, bounds)
    root = ET.Element("testsuites")
    ts = ET.SubElement(root, "testsuite", {
        "name": suite, "tests": str(len(cases)),
        "failures": str(sum(c.status == FALSIFIED for c in cases)),
        "skipped": str(sum(c.status == UNKNOWN for c in cases)), "errors": "0"})
    classname = f"etverify.{summary['problem']['name']}.{summary['problem']['reference']}"
    for c in cases:
        tc = ET.SubElement(ts, "testcase", {"classname": classname, "name": c.name})
        if c.status == FALSIFIED:
            el = ET.SubElement(tc, "failure", {"message": c.message, "type": FALSIFIED})
            el.text = c.details
        elif c.status == UNKNOWN:
            el = ET.SubElement(tc, "skipped", {"message": c.message})
            el.text = c.details or c.message
    ET.indent(root)
    return ET.tostring(root, encoding="unicode", xml_declaration=True) + "\n"


def summary_markdown(summary: dict, bounds: dict | None = None) -> str:
    """A short Markdown summary: the overall verdict and a table of the test cases, with the
    replay command of each FALSIFIED one."""
    cases = verdict_cases(summary, bounds)
    p = summary["problem"]
    icon = {VERIFIED: "VERIFIED", FALSIFIED: "**FALSIFIED**", UNKNOWN: "UNKNOWN"}
    overall = icon.get(summary["overall"], summary["overall"])
    lines = [f"## etverify verify: {p['name']} / {p['reference']}: {overall}",
             "", f"{summary.get('n_trajectories', 0)} trajectories; "
             f"{sum(c.status == VERIFIED for c in cases)} verified, "
             f"{sum(c.status == FALSIFIED for c in cases)} falsified, "
             f"{sum(c.status == UNKNOWN for c in cases)} unknown.", "",
             "| check | verdict | detail |", "| --- | --- | --- |"]
    for c in cases:
        detail = (c.message if c.status == UNKNOWN else "").replace("|", "\\|")
        lines.append(f"| {c.name.replace('|', '/')} | {icon.get(c.status, c.status)} | "
                     f"{_text(detail, 300)} |")
    falsified = [c for c in cases if c.status == FALSIFIED]
    if falsified:
        lines += ["", "### Counterexamples", ""]
        for c in falsified:
            lines += [f"- {c.name}", "", "  ```", *("  " + s for s in c.details.splitlines()),
                      "  ```"]
    return "\n".join(lines) + "\n"
