"""Counterexamples to a claimed ``L(R)`` (pairs of points violating eqn:lip_gamma), their replay,
and the claim's verdict.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from etverify.bounds._lipschitz import (
    LipschitzBracket,
    _gap_eval,
    certified_violation,
    lipschitz_bracket,
    lipschitz_gap,
    pair_search,
)
from etverify.bounds._sets import covered_set, inside_fn
from etverify.verdicts import FALSIFIED, UNKNOWN, VERIFIED, Verdict

# ==================================================================== counterexamples, verdict

ROUNDING_RTOL = 1e-12  # a claim within this relative distance below the certified bound passes
DEFAULT_BUDGET_S = 120.0


def lipschitz_claim_verdict(problem, reference, R_lo: float, R_hi: float, *,
                            reference_set="trajectory", n_radii: int = 12,
                            budget_s: float = DEFAULT_BUDGET_S, seed: int = 0) -> Verdict:
    """The problem's claimed ``L(R)`` (eqn:lip_gamma) decided at radii geometrically spaced in
    ``[R_lo, R_hi]`` (``R_hi`` included; one radius if ``R_lo == R_hi``).

    **Arguments:** ``reference_set``: a :class:`~etverify.bounds._refset.ReferenceSet` or a
    kind name (``"trajectory"``, ``"ball"``, ``"box"``); ``budget_s``: seconds for the whole
    refinement (branch and bound for the certified bound, local ascent for the sampled
    bound), shared by the radii.

    **Returns:** a :class:`Verdict`: FALSIFIED if some radius has a counterexample (a pair in
    ``S(R)``, ``evidence["counterexample"]``), VERIFIED if at every radius
    ``L_claimed (1 + ROUNDING_RTOL) >= L_certified`` component-wise, else UNKNOWN.
    ``evidence``: ``radii``, ``statuses``, ``reference_set`` (its description),
    ``rounding_rtol``, ``per_radius`` (``L_sampled``, ``L_certified``, ``L_claimed``) and
    ``undecided`` (``R``, ``component``, ``sampled``, ``certified``, ``claimed`` of each
    component left open); ``bracket``: ``(L_sampled, L_certified)`` at the deciding radius
    (the first falsified, else the first undecided, else ``R_hi``).
    """
    raise NotImplementedError("signature for part 2; implemented in the next commit")


def replay_counterexample(problem, reference, pair, reference_set: str | None = None) -> dict:
    """Re-check a FALSIFIED pair: both points in ``S(R)`` and ``lhs > rhs`` (eqn:lip_gamma)."""
    kind = reference_set or pair.get("reference_set", "ball")
    cover = covered_set(problem, reference, pair["R"], kind)
    inside = inside_fn(problem, cover)
    in1 = bool(inside(pair["xi"])[0])
    in2 = bool(inside(pair["xi_e"])[0])
    lhs, rhs, lhs_lo, rhs_hi = _gap_eval(problem, pair)
    return {"inside": in1 and in2, "lhs": lhs, "rhs": rhs, "lhs_lower": lhs_lo,
            "rhs_upper": rhs_hi, "violated": bool(in1 and in2 and lhs_lo > rhs_hi)}


def find_counterexample(problem, reference, bracket: LipschitzBracket, claimed) -> dict | None:
    """A pair ``(xi, xi + h e_j)`` in ``S(R)`` breaking eqn:lip_gamma, or None.

    For each component where the sampled gradient norm exceeds the claim, a short step along
    coordinate ``j`` from the maximizing point (inward, shrinking until both points are in
    the set) is tried; the first pair whose difference quotient beats the claim is returned.
    """
    claimed = np.asarray(claimed, np.float64)
    cover = bracket.cover
    inside = inside_fn(problem, cover)
    order = np.argsort(-(bracket.sampled - claimed) / np.maximum(claimed, 1e-300))
    for j in order:
        if not bracket.sampled[j] > claimed[j] * (1 + 1e-7):
            continue
        xi = np.asarray(bracket.argmax[j], np.float64)
        if not np.all(np.isfinite(xi)):
            continue
        extent = cover.hi[j] - cover.lo[j]
        for sign in (1.0, -1.0):
            h = 1e-2 * max(extent, 1e-12)
            for _ in range(40):
                xi2 = xi.copy()
                xi2[j] += sign * h
                if bool(inside(xi)[0]) and bool(inside(xi2)[0]):
                    pair = {"R": cover.R, "reference_set": cover.kind, "component": int(j),
                            "xi": xi.tolist(), "xi_e": xi2.tolist()}
                    lhs, rhs = lipschitz_gap(problem, pair)
                    if lhs > rhs * (1 + 1e-9) and certified_violation(problem, pair):
                        pair.update({"lhs": lhs, "rhs": rhs})
                        return pair
                h *= 0.5
    return None


def lipschitz_verdict(problem, reference, bracket: LipschitzBracket) -> Verdict:
    """VERIFIED if ``L_claimed >= L_certified`` component-wise; FALSIFIED with a replayable
    pair; else UNKNOWN with the bracket (SPEC.md section 5)."""
    claimed = np.asarray(problem.lipschitz(jnp.asarray(bracket.R, jnp.float64)), np.float64)
    evidence = {"R": bracket.R, "set": bracket.cover.to_dict(),
                "L_sampled": bracket.sampled, "L_certified": bracket.certified,
                "L_claimed": claimed, "boxes": bracket.boxes, "converged": bracket.converged}
    if np.all(claimed >= bracket.certified):
        return Verdict(VERIFIED, "lipschitz L(R) eqn:lip_gamma", evidence,
                       (bracket.sampled, bracket.certified))
    pair = find_counterexample(problem, reference, bracket, claimed)
    if pair is None:
        pair = pair_search(problem, bracket, claimed)
    if pair is not None:
        evidence["counterexample"] = pair
        return Verdict(FALSIFIED, "lipschitz L(R) eqn:lip_gamma", evidence,
                       (bracket.sampled, bracket.certified))
    return Verdict(UNKNOWN, "lipschitz L(R) eqn:lip_gamma", evidence,
                   (bracket.sampled, bracket.certified))


def check_lipschitz_claim(problem, reference, R_values, *, reference_set: str = "ball",
                          rtol: float = 1e-2, n_samples: int = 1000, seed: int = 0):
    """The claim ``L(R)`` checked at several radii; returns ``(verdict, [per-R verdicts])``.

    The combined verdict is FALSIFIED if any radius gives a counterexample, VERIFIED if every
    radius is verified, else UNKNOWN.
    """
    parts = []
    for R in R_values:
        br = lipschitz_bracket(problem, reference, float(R), reference_set=reference_set,
                               rtol=rtol, n_samples=n_samples, seed=seed)
        parts.append(lipschitz_verdict(problem, reference, br))
    statuses = [p.status for p in parts]
    status = FALSIFIED if FALSIFIED in statuses else (
        VERIFIED if all(s == VERIFIED for s in statuses) else UNKNOWN)
    first_bad = next((p for p in parts if p.status == FALSIFIED), None)
    evidence = {"radii": [float(R) for R in R_values], "statuses": statuses}
    if first_bad is not None:
        evidence["counterexample"] = first_bad.evidence["counterexample"]
    return Verdict(status, "lipschitz L(R) over radii", evidence), parts
