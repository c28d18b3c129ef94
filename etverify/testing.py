"""Assertions for a user's own test suite (pytest or any other runner): each runs one job of
etverify on the user's problem and raises :class:`VerificationFailure` (an
``AssertionError``) with the verdict, the counterexample and the command that replays it.

.. code-block:: python

    from etverify.testing import assert_lipschitz_claim, assert_certified_min_gap

    def test_my_claim():
        assert_lipschitz_claim("my_problem.py:PROBLEM")

    def test_my_gap():
        assert_certified_min_gap("my_problem.py:PROBLEM", "-1:1", at_least=1e-3)

Give the problem as ``"path/to/file.py:NAME"`` (or a built-in name) for a replay command that
runs as printed; a :class:`~etverify.problem.Problem` object works too, the command then names
``problem.name``. docs/ci.md shows these in a CI workflow.
"""

from __future__ import annotations

import json
import math
import shlex

from etverify._config import configure
from etverify.verdicts import FALSIFIED, UNKNOWN, VERIFIED


class VerificationFailure(AssertionError):
    """A claim that etverify refuted (FALSIFIED) or could not decide (UNKNOWN, where the
    assertion asks for a decision); ``verdict`` is the status, ``evidence`` the details."""

    def __init__(self, message: str, verdict: str, evidence: dict):
        super().__init__(message)
        self.verdict = verdict
        self.evidence = evidence


def _resolve(problem, reference):
    """``(problem object, reference object, problem spec for a command line)``."""
    from etverify.problem import load_problem

    configure(compile_cache=True)  # CI caches the folder (docs/ci.md)
    if isinstance(problem, str):
        spec, problem = problem, load_problem(problem)
    else:
        spec = problem.name
    name = reference if isinstance(reference, str) else (
        next(iter(problem.references)) if reference is None else reference.name)
    return problem, problem.reference(name), spec


def _command(*parts) -> str:
    return " ".join(shlex.quote(str(p)) for p in parts)


def _short(obj) -> str:
    text = json.dumps(obj, default=str)
    return text if len(text) <= 600 else text[:597] + "..."


def assert_lipschitz_claim(problem, reference=None, *, R: float | None = None,
                           radii: int = 12, budget_s: float = 60.0,
                           allow_unknown: bool = False):
    """Assert that the problem's claimed ``L(R)`` (eqn:lip_gamma) holds over ``S(R)`` at
    ``radii`` radii in ``[1e-3 R, R]`` (``R`` default: ``||xt(0)||`` of the problem's initial
    state), as ``etverify bounds`` decides it. Fails on FALSIFIED (with the pair of points that
    breaks the claim) and, unless ``allow_unknown``, on UNKNOWN (with the bracket
    ``[sampled, certified]`` of each component left open). Returns the :class:`Verdict`."""
    from etverify.bounds import initial_radius, lipschitz_claim_verdict

    problem, reference, spec = _resolve(problem, reference)
    R = initial_radius(problem, reference) if R is None else float(R)
    verdict = lipschitz_claim_verdict(problem, reference, 1e-3 * R, R, n_radii=radii,
                                      budget_s=budget_s)
    replay = _command("etverify", "bounds", "--problem", spec, "--reference", reference.name,
                      "--R", repr(R), "--radii", radii, "--budget", budget_s)
    ev = verdict.evidence
    if verdict.status == FALSIFIED:
        raise VerificationFailure(
            f"L(R) claim of {problem.name}/{reference.name} FALSIFIED: counterexample "
            f"{_short(ev.get('counterexample'))}\n  replay: {replay}", FALSIFIED, ev)
    if verdict.status == UNKNOWN and not allow_unknown:
        raise VerificationFailure(
            f"L(R) claim of {problem.name}/{reference.name} UNKNOWN within {budget_s:g} s: "
            f"undecided {_short(ev.get('undecided'))}\n  replay: {replay}", UNKNOWN, ev)
    return verdict


def _region(region, n: int, phases, horizon: float):
    from etverify.certify import Region

    if isinstance(region, Region):
        return region.validated(n)
    if isinstance(region, str):  # "LO:HI" of the x0 box, as certify's --x0-box
        from etverify.problem import parse_vector

        lo, hi = (parse_vector(s, n, "region") for s in region.split(":"))
        region = Region(lo, hi, float(phases[0]), float(phases[1]), float(horizon))
        return region.validated(n)
    raise TypeError("region: a Region or 'LO:HI' (the box of x(0))")


def assert_certified_min_gap(problem, region, *, at_least: float, reference=None,
                             phases=(0.0, 2 * math.pi), horizon: float = 10.0,
                             policy: str = "adaptive", budget_s: float = 120.0,
                             rtol: float = 0.04, allow_conditional: bool = False):
    """Assert that every inter-event time of every trajectory from ``region`` (a
    :class:`~etverify.certify.Region`, or ``"LO:HI"`` for the box of ``x(0)`` with the
    reference ``phases`` and events in ``[0, horizon]``) is certified to be at least
    ``at_least`` seconds (:func:`etverify.certify`). Fails when the certified bound is below
    it, when a premise is FALSIFIED (no bound), and unless ``allow_conditional`` when a premise
    is UNKNOWN (the bound then holds only if it does). Returns the
    :class:`~etverify.certify.CertifyResult`."""
    from etverify.certify import certify, premise_summary

    problem, reference, spec = _resolve(problem, reference)
    region = _region(region, problem.n, phases, horizon)
    res = certify(problem, reference, region, policy=policy, budget_s=budget_s, rtol=rtol)
    premises = premise_summary(res.premise_verdicts)
    replay = _command(
        "etverify", "certify", "--problem", spec, "--reference", reference.name,
        "--x0-box=" + ",".join(repr(float(v)) for v in region.x0_lo) + ":"
        + ",".join(repr(float(v)) for v in region.x0_hi),
        "--phases", f"{region.phase_lo!r}:{region.phase_hi!r}", "--horizon",
        repr(region.horizon), "--L", policy, "--budget", budget_s)
    evidence = {"T_certified": res.T_certified, "guarantee": res.guarantee,
                "premises": premises, "box": res.box}
    refuted = [p for p in premises if p["verdict"] == FALSIFIED]
    if refuted:
        raise VerificationFailure(
            f"no certified bound for {problem.name}/{reference.name}: premise FALSIFIED: "
            + "; ".join(f"{p['name']}: {_short(p['evidence'].get('counterexample'))}"
                        for p in refuted) + f"\n  replay: {replay}", FALSIFIED, evidence)
    if res.T_certified < at_least:
        raise VerificationFailure(
            f"certified minimum inter-event time {res.T_certified:.6g} s < {at_least:g} s for "
            f"{problem.name}/{reference.name} (attained on {_short(res.box)}; bound at the "
            f"boxes' centres {res.T_centres:.6g} s)\n  replay: {replay}", FALSIFIED, evidence)
    if res.guarantee != "certified" and not allow_conditional:
        open_ = [p for p in premises if p["verdict"] != VERIFIED]
        raise VerificationFailure(
            f"bound {res.T_certified:.6g} s for {problem.name}/{reference.name} is conditional "
            "on an UNKNOWN premise: " + "; ".join(p["name"] for p in open_)
            + f"\n  replay: {replay}", UNKNOWN, evidence)
    return res


def assert_sweep_verified(config, *, allow_unknown: bool = True, **overrides):
    """Assert that ``etverify verify CONFIG`` finds nothing FALSIFIED (and, with
    ``allow_unknown=False``, nothing UNKNOWN). ``config``: a TOML path or a
    :class:`~etverify.sweep.SweepConfig`; ``overrides``: config fields (``n``, ``out``, ...).
    Fails with each failing check's verdict, counterexample and replay command. Returns the
    :class:`~etverify.sweep.SweepResult`."""
    import dataclasses

    from etverify.sweep import SweepConfig, load_config, verify

    configure(compile_cache=True)
    if isinstance(config, SweepConfig):
        cfg = dataclasses.replace(config, **overrides) if overrides else config
    else:
        cfg = load_config(config, overrides or None)
    result = verify(cfg)
    s = result.summary
    verdicts = {**s["checks"], **(s.get("verdicts_bounds") or {})}
    bad = {k: v for k, v in verdicts.items()
           if v["status"] == FALSIFIED or (v["status"] == UNKNOWN and not allow_unknown)}
    if bad:
        lines = [f"sweep {s['problem']['name']}/{s['problem']['reference']} ({result.out}): "
                 f"overall {s['overall']}"]
        for key, v in bad.items():
            ev = v["evidence"] if isinstance(v["evidence"], dict) else {}
            ce = ev.get("counterexample")
            lines.append(f"  {v['status']} {key}: {v['check']}")
            if ce is not None:
                replay = ce.get("replay") if isinstance(ce, dict) else None
                lines.append(f"    counterexample: {_short(ce)}")
                if replay:
                    lines.append(f"    replay: {replay}")
            elif ev.get("reason") or ev.get("error"):
                lines.append(f"    {ev.get('reason') or ev.get('error')}")
        status = FALSIFIED if any(v["status"] == FALSIFIED for v in bad.values()) else UNKNOWN
        raise VerificationFailure("\n".join(lines), status, bad)
    return result


__all__ = [
    "VerificationFailure",
    "assert_certified_min_gap",
    "assert_lipschitz_claim",
    "assert_sweep_verified",
]
