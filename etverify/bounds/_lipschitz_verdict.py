"""Counterexamples to a claimed ``L(R)`` (pairs of points violating eqn:lip_gamma), their replay,
and the claim's verdict.
"""

from __future__ import annotations

import dataclasses
import math
import time

import jax.numpy as jnp
import numpy as np

from etverify._config import require_x64
from etverify.bounds._bnb import branch_and_bound
from etverify.bounds._jaxpr import sub_jaxprs
from etverify.bounds._lipschitz import (
    LipschitzBracket,
    _ascend,
    _best_points,
    _climb_trajectory,
    _gap_eval,
    _lip_kernels,
    _projector,
    jump_search,
    lipschitz_bracket,
    lipschitz_jumps,
    pair_search,
    violating_pair,
    x_box,
)
from etverify.bounds._sets import covered_set, inside_fn, set_params
from etverify.errors import InputError
from etverify.verdicts import FALSIFIED, UNKNOWN, VERIFIED, Verdict

# ==================================================================== counterexamples, verdict

ROUNDING_RTOL = 1e-12  # VERIFIED when L_claimed (1 + ROUNDING_RTOL) >= L_certified


def within_rounding(claimed):
    """The largest certified value that ``claimed`` covers: ``claimed (1 + ROUNDING_RTOL)``
    (an exact claim is certified a few ulps above itself); one rule for ``bounds``' verdicts
    and certify's L(R) premise."""
    return np.asarray(claimed, np.float64) * (1 + ROUNDING_RTOL)
DEFAULT_BUDGET_S = 120.0
CHECK = "lipschitz L(R) eqn:lip_gamma"


def component_names(problem) -> list[str]:
    """``xi = [xt; xd; v]``: the coordinate that each component of ``L`` multiplies."""
    n, q = problem.n, problem.q
    return ([f"xt{j + 1}" for j in range(n)] + [f"xd{j + 1}" for j in range(n)]
            + [f"v{j + 1}" for j in range(q)])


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
    ``undecided`` (``R``, ``component``, ``sampled``, ``certified``, ``claimed`` and
    ``reason`` of each component left open); ``bracket``: ``(L_sampled, L_certified)`` at
    the deciding radius (the first falsified, else the first undecided, else ``R_hi``).
    """
    R_lo, R_hi = float(R_lo), float(R_hi)
    if not (np.isfinite(R_lo) and np.isfinite(R_hi) and 0 < R_lo <= R_hi):
        raise InputError("R_lo, R_hi", "finite numbers with 0 < R_lo <= R_hi", (R_lo, R_hi))
    if not (isinstance(n_radii, (int, np.integer)) and n_radii >= 1):
        raise InputError("n_radii", "an integer >= 1", n_radii)
    if not (np.isfinite(budget_s) and budget_s > 0):
        raise InputError("budget", "a finite number of seconds > 0", budget_s)
    radii = [R_hi] if (R_lo == R_hi or n_radii == 1) else \
        list(np.geomspace(R_lo, R_hi, int(n_radii)))
    verdict, _parts = decide_radii(problem, reference, radii, reference_set=reference_set,
                                   budget_s=budget_s, seed=seed)
    return verdict


def decide_radii(problem, reference, radii, *, reference_set="trajectory",
                 budget_s: float = DEFAULT_BUDGET_S, seed: int = 0, n_samples: int = 500,
                 rtol: float = 1e-2, top_samples: int = 2000, bracket_all: bool = True,
                 stop=None):
    """The claim decided at each radius (largest first, ``top_samples`` points there);
    returns ``(combined verdict, [per-radius verdicts in radii's order])``.
    ``rtol``: the first branch and bound's tolerance (the bracket reported where the claim
    is far from it); refinement past it only where the claim needs it.
    ``bracket_all``: bracket every radius to ``rtol``; if false, only the largest, and at the
    others the branch and bound goes only as far as the claim needs (boxes retire once below
    it, and components already proved by a larger radius' bound are not refined): the same
    verdicts, with ``L_certified`` there only as tight as the decision needed (for callers
    that read the verdicts, not those certified values).

    ``S(R) = {V(xt) <= alpha2(R)} x W`` grows with ``R`` (the same ``W``), so a certified sup
    over a larger ``S(R')`` bounds the sup over ``S(R)`` too: each radius starts from the
    component-wise least certified bound of the larger radii done before it (a claim that is
    constant in ``R``, e.g. exact in a component that does not depend on ``R``, is then
    refined once, at the largest radius). The budget is shared fairly: each radius may use
    the time left divided by the radii left. ``stop``: a callable; once it returns true the
    radii left get their first bracket only, no refinement (the caller discards them)."""
    require_x64()
    deadline = time.perf_counter() + float(budget_s)
    order = sorted(range(len(radii)), key=lambda i: -float(radii[i]))
    parts: list = [None] * len(radii)
    larger = None  # least certified bound over the larger S(R) so far
    for rank, i in enumerate(order):
        if stop is not None and stop():
            deadline = time.perf_counter()  # refine nothing more
        decide = {}
        if rank > 0 and not bracket_all:
            thr = within_rounding(problem.lipschitz(jnp.asarray(float(radii[i]), jnp.float64)))
            decide = {"targets": thr, "weights": (larger > thr).astype(float)}
        br = lipschitz_bracket(problem, reference, float(radii[i]), reference_set=reference_set,
                               rtol=rtol, n_samples=top_samples if rank == 0 else n_samples,
                               seed=seed, **decide)
        if larger is not None:
            br = dataclasses.replace(br, certified=np.minimum(br.certified, larger))
        now = time.perf_counter()
        share = now + max(0.0, deadline - now) / (len(order) - rank)
        parts[i] = lipschitz_verdict(problem, reference, br, deadline=share)
        cert = np.asarray(parts[i].evidence["L_certified"], np.float64)
        larger = cert if larger is None else np.minimum(larger, cert)
    return combine(problem, parts), parts


SELF_PRODUCT_HINT = ("the controller multiplies a value by itself (as in x1*x1): intervals "
                     "enclose that product as one of two independent factors, looser than the "
                     "power x1**2; written with powers the certified bound can be tighter")


def self_products(problem) -> int:
    """How many products ``a * a`` of one value with itself the controller's jaxpr has
    (``x1*x1``; ``x1**2`` is an ``integer_pow``, enclosed exactly)."""
    import jax

    def count(jaxpr) -> int:
        k = 0
        for eqn in jaxpr.eqns:
            if eqn.primitive.name == "mul" and len(eqn.invars) == 2 and \
                    eqn.invars[0] is eqn.invars[1]:
                k += 1
            for sub, _ in sub_jaxprs(eqn):
                k += count(sub)
        return k

    def build():
        closed = jax.make_jaxpr(problem.controller)(jnp.zeros(problem.xi_dim))
        return count(closed.jaxpr)

    from etverify._cache import problem_kernel

    return problem_kernel("self_products", problem, build=build)


def combine(problem, parts) -> Verdict:
    """FALSIFIED if a radius is, VERIFIED if all are, else UNKNOWN; with the deciding
    radius' bracket and every undecided component."""
    statuses = [p.status for p in parts]
    status = FALSIFIED if FALSIFIED in statuses else (
        VERIFIED if all(s == VERIFIED for s in statuses) else UNKNOWN)
    decider = next((p for p in parts if p.status == FALSIFIED), None) or next(
        (p for p in parts if p.status == UNKNOWN), None) or max(
        parts, key=lambda p: p.evidence["R"])
    ev0 = decider.evidence
    evidence = {"radii": [p.evidence["R"] for p in parts], "statuses": statuses,
                "reference_set": ev0["reference_set"], "rounding_rtol": ROUNDING_RTOL,
                "R_deciding": ev0["R"],
                "undecided": [u for p in parts for u in p.evidence["undecided"]],
                "per_radius": [{k: p.evidence[k] for k in ("R", "L_sampled", "L_certified",
                                                           "L_claimed", "within_rounding")}
                               for p in parts]}
    if "counterexample" in ev0:
        evidence["counterexample"] = ev0["counterexample"]
    if status == UNKNOWN and self_products(problem):
        evidence["hint"] = SELF_PRODUCT_HINT
    return Verdict(status, CHECK + " over radii", evidence, decider.bracket)


BOXES_PER_SECOND = 2_000_000 / DEFAULT_BUDGET_S  # the refinement's box cap per second ...
MIN_BOXES, MAX_BOXES = 2_000_000, 8_000_000  # ... within these (a memory cap: boxes are kept)


def box_cap(seconds: float) -> int:
    """The refinement's cap on box evaluations for ``seconds`` of budget: ``BOXES_PER_SECOND``
    per second, at least ``MIN_BOXES`` (what a default run spends), at most ``MAX_BOXES``."""
    if not np.isfinite(seconds):
        return MAX_BOXES
    return int(min(MAX_BOXES, max(MIN_BOXES, BOXES_PER_SECOND * seconds)))


def refine_bracket(problem, bracket: LipschitzBracket, targets, components, *,
                   deadline: float | None = None, max_boxes: int | None = None,
                   seed: int = 1) -> LipschitzBracket:
    """``bracket`` tightened for the given components until each is separated from its
    target (a claim): the certified bound at or below it, or a sampled value above it.

    More local ascent (from the best points so far, ``x`` coupled) raises the sampled bound;
    a branch and bound driven only by ``components`` with ``targets`` as retirement
    thresholds (:func:`~etverify.bounds._bnb.branch_and_bound`) lowers the certified one,
    until ``deadline`` or ``max_boxes`` interval evaluations (a memory cap: the open boxes
    are kept). Both results are sound, so the new bracket is the intersection.
    """
    cover = bracket.cover
    components = np.asarray(components, bool)
    if not np.any(components):
        return bracket
    if max_boxes is None:
        max_boxes = box_cap(math.inf if deadline is None else deadline - time.perf_counter())
    xlo, xhi = x_box(problem, cover)
    box_k, point_k = _lip_kernels(problem, cover.kind)
    params = set_params(cover)
    project = _projector(problem, cover)
    pts = bracket.samples
    traj = bracket.sample_times is not None
    times = bracket.sample_times
    if traj:  # true states only: climb over xt and the reference time
        climbed, c_times = _climb_trajectory(problem, cover, pts, times, n_start=12,
                                             rounds=200)
        pts, times = np.concatenate([pts, climbed]), np.concatenate([times, c_times])
    else:
        best = np.asarray(bracket.argmax)[components]
        best = best[np.all(np.isfinite(best), axis=1)]
        start = np.concatenate([pts, best]) if len(best) else pts
        climbed = _ascend(problem, cover, start, project, n_start=12, iterations=200)
        pts = np.concatenate([pts, climbed, best]) if len(best) else \
            np.concatenate([pts, climbed])
    pad = np.concatenate([pts, np.zeros((len(pts), problem.n))], axis=1)
    res = branch_and_bound(lambda a, b: box_k(a, b, params), lambda p: point_k(p, params),
                           np.concatenate([cover.lo, xlo]), np.concatenate([cover.hi, xhi]),
                           rtol=0.0, atol=0.0, max_boxes=max_boxes, extra_points=pad,
                           project=project, weights=components.astype(float),
                           targets=np.where(components, targets, np.inf), deadline=deadline)
    certified = np.minimum(bracket.certified, res.certified)
    if traj:  # the branch and bound's points are the enclosure's: the sampled bound is not
        sampled, argmax, argmax_t = _best_points(problem, cover, pts, times)
        better = sampled > bracket.sampled
        return LipschitzBracket(
            bracket.R, cover, np.where(better, sampled, bracket.sampled), certified,
            np.where(better[:, None], argmax, bracket.argmax), bracket.boxes + res.boxes,
            res.converged, pts, times, np.where(better, argmax_t, bracket.argmax_times),
            np.maximum(bracket.enclosure_sampled, res.sampled), res.stopped_by, max_boxes)
    better = res.sampled > bracket.sampled
    argmax = np.where(better[:, None], res.argmax[:, :problem.xi_dim], bracket.argmax)
    return LipschitzBracket(bracket.R, cover, np.maximum(bracket.sampled, res.sampled),
                            certified, argmax, bracket.boxes + res.boxes, res.converged, pts,
                            stopped_by=res.stopped_by, max_boxes=max_boxes)


def replay_counterexample(problem, reference, pair, reference_set=None) -> dict:
    """Re-check a FALSIFIED pair: both points in ``S(R)`` and ``lhs > rhs`` (eqn:lip_gamma).
    ``reference_set``: default the pair's own (``reference_set_spec``, else its kind). On the
    trajectory set a point is in ``S(R)`` when its ``[xd; v]`` is the reference's state at its
    time ``t`` (``t_e``), recomputed here from ``reference.initial``, that time is in the
    set's range and ``V(xt) <= alpha2(R)``."""
    spec = reference_set or pair.get("reference_set_spec") or pair.get("reference_set", "ball")
    cover = covered_set(problem, reference, pair["R"], spec)
    inside = inside_fn(problem, cover)
    in1 = bool(inside(pair["xi"])[0])
    in2 = bool(inside(pair["xi_e"])[0])
    if cover.kind == "trajectory":
        in1 = in1 and _true_state(reference, cover, pair["xi"], pair.get("t"))
        in2 = in2 and _true_state(reference, cover, pair["xi_e"], pair.get("t_e"))
    lhs, rhs, lhs_lo, rhs_hi = _gap_eval(problem, pair)
    return {"inside": in1 and in2, "lhs": lhs, "rhs": rhs, "lhs_lower": lhs_lo,
            "rhs_upper": rhs_hi, "violated": bool(in1 and in2 and lhs_lo > rhs_hi)}


def _true_state(reference, cover, xi, t) -> bool:
    """Whether ``xi``'s ``[xd; v]`` is the reference's state at time ``t`` (within
    ``1e-12 (1 + |value|)``, evaluated apart from the kernels) and ``t`` in the set's range."""
    if t is None:
        return False
    lo, hi = cover.time_range
    if not lo <= float(t) <= hi:
        return False
    xd, w, mode = reference.initial(jnp.asarray(float(t), jnp.float64))
    state = np.concatenate([np.asarray(xd, np.float64),
                            np.asarray(reference.exo_output(w, mode), np.float64)])
    got = np.asarray(xi, np.float64)[cover.n:]
    return bool(np.all(np.abs(got - state) <= 1e-12 * (1.0 + np.abs(state))))


def _trajectory_counterexample(problem, bracket: LipschitzBracket, claimed) -> dict | None:
    """:func:`find_counterexample` on the trajectory set: both points true states. From the
    maximiser of a component above the claim (at its reference time ``t``), a short step of
    ``xt_j`` (an ``xt`` component) or of the reference time (an ``[xd; v]`` component: the
    second point is the reference's state at ``t + h``, so ``e`` is the orbit's chord)."""
    cover = bracket.cover
    n = cover.n
    inside = inside_fn(problem, cover)
    t_lo, t_hi = cover.time_range
    order = np.argsort(-(bracket.sampled - claimed) / np.maximum(claimed, 1e-300))
    for j in order:
        if not bracket.sampled[j] > claimed[j]:
            continue
        xi = np.asarray(bracket.argmax[j], np.float64)
        t = float(bracket.argmax_times[j])
        if not (np.all(np.isfinite(xi)) and np.isfinite(t)):
            continue
        for sign in (1.0, -1.0):
            h = 1e-2 * max((cover.hi[j] - cover.lo[j]) if j < n else (t_hi - t_lo), 1e-12)
            for _ in range(48):
                if j < n:
                    t2 = t
                    xi1 = xi
                    xi2 = xi.copy()
                    xi2[j] += sign * h
                else:
                    t2 = min(max(t + sign * h, t_lo), t_hi)
                    w = cover.orbit_fn(np.array([t, t2]))
                    xi1 = np.concatenate([xi[:n], w[0]])
                    xi2 = np.concatenate([xi[:n], w[1]])
                h *= 0.5
                if t2 == t and j >= n:
                    continue
                if bool(np.all(inside(np.stack([xi1, xi2])))):
                    pair = violating_pair(problem, cover, int(j), xi1, xi2, times=(t, t2))
                    if pair is not None:
                        return pair
    return None


def find_counterexample(problem, reference, bracket: LipschitzBracket, claimed) -> dict | None:
    """A pair ``(xi, xi + h e_j)`` in ``S(R)`` breaking eqn:lip_gamma, or None.

    For each component where the sampled gradient norm exceeds the claim, a short step along
    coordinate ``j`` from the maximizing point (inward, shrinking until both points are in
    the set) is tried; the first pair whose difference quotient beats the claim is returned.
    """
    claimed = np.asarray(claimed, np.float64)
    if bracket.sample_times is not None:
        return _trajectory_counterexample(problem, bracket, claimed)
    cover = bracket.cover
    inside = inside_fn(problem, cover)
    order = np.argsort(-(bracket.sampled - claimed) / np.maximum(claimed, 1e-300))
    for j in order:
        if not bracket.sampled[j] > claimed[j]:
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
                    pair = violating_pair(problem, cover, int(j), xi, xi2)
                    if pair is not None:
                        return pair
                h *= 0.5
    return None


def lipschitz_verdict(problem, reference, bracket: LipschitzBracket, *,
                      deadline: float | None = None, refine: bool = True) -> Verdict:
    """The claim at one radius (docs/theory.md section 8), refined until it decides or ``deadline``.

    VERIFIED if ``L_claimed (1 + ROUNDING_RTOL) >= L_certified`` in every component (within
    rounding: a claim equal to the supremum passes, whatever the outward rounding of its
    enclosure); FALSIFIED with a pair of ``S(R)`` whose eqn:lip_gamma lhs exceeds its rhs
    beyond the rounding of both (replayable); else, the components with
    ``L_sampled <= L_claimed`` but ``L_certified > L_claimed (1 + ROUNDING_RTOL)`` are refined
    (:func:`refine_bracket`, only as far as the claim needs) and the
    verdict is UNKNOWN only if that does not separate them by ``deadline`` (``refine``:
    whether to try), naming each open component and its bracket.
    """
    claimed = np.asarray(problem.lipschitz(jnp.asarray(bracket.R, jnp.float64)), np.float64)
    thr = within_rounding(claimed)
    t0 = time.perf_counter()

    def counterexample(br):
        pair = find_counterexample(problem, reference, br, claimed)
        return pair if pair is not None else pair_search(problem, br, claimed)

    pair = None
    if np.any(bracket.sampled > claimed):
        pair = counterexample(bracket)
    jumps = lipschitz_jumps(problem)
    if pair is None and jumps:  # no Jacobian bound: look for the jump itself
        pair = jump_search(problem, bracket, claimed)
    open_ = (bracket.certified > thr) & ~(bracket.sampled > claimed)
    if pair is None and refine and not jumps and np.any(open_) and (
            deadline is None or time.perf_counter() < deadline):
        bracket = refine_bracket(problem, bracket, thr, open_, deadline=deadline)
        if np.any(bracket.sampled > claimed):
            pair = counterexample(bracket)
    names = component_names(problem)
    ok = thr >= bracket.certified
    if pair is None and not np.all(ok):  # last resort: random pairs of the points drawn
        pair = pair_search(problem, bracket, claimed)
    enclosure = bracket.enclosure_sampled

    def reason(j):
        if jumps:
            return _jump_reason(jumps)
        if not np.isfinite(bracket.sampled[j]):
            return ("no finite value at any sampled point of S(R): the problem's functions "
                    "are NaN or infinite there")
        if np.isinf(bracket.certified[j]):
            return _UNBOUNDED
        if enclosure is not None and enclosure[j] > claimed[j]:
            return (f"exceeded only in the enclosure: {enclosure[j]:.15g} at a point of the "
                    "time-cell boxes' bounding box, off the reference's orbit; at its true "
                    "states no value above the claim, so no counterexample (not FALSIFIED); "
                    "the certified bound covers that box")
        if bracket.stopped_by == "max_boxes":
            return (f"undecided: the refinement reached its cap of {bracket.max_boxes:,} box "
                    f"evaluations (a memory cap) after {time.perf_counter() - t0:.0f} s, "
                    f"before the budget; the cap is {BOXES_PER_SECOND:,.0f} per second of "
                    f"this radius' share of the budget ({MIN_BOXES:,} to {MAX_BOXES:,}): "
                    "raise --budget or take fewer --radii")
        return "undecided within the budget"

    undecided = [] if pair is not None else [
        {"R": bracket.R, "component": j + 1, "coordinate": names[j],
         "sampled": float(bracket.sampled[j]), "certified": float(bracket.certified[j]),
         "claimed": float(claimed[j]), "reason": reason(j)} for j in np.nonzero(~ok)[0]]
    evidence = {"R": bracket.R, "set": bracket.cover.to_dict(),
                "reference_set": bracket.cover.describe_w(),
                "L_sampled": bracket.sampled, "L_certified": bracket.certified,
                "L_claimed": claimed, "boxes": bracket.boxes, "converged": bracket.converged,
                "rounding_rtol": ROUNDING_RTOL,
                "within_rounding": [int(j + 1) for j in np.nonzero(
                    ok & (claimed < bracket.certified))[0]],
                "undecided": undecided, "seconds_refining": time.perf_counter() - t0}
    if jumps:
        evidence["jumps"] = list(jumps)
    if enclosure is not None:
        evidence["L_sampled_enclosure"] = enclosure
    br = (bracket.sampled, bracket.certified)
    if pair is not None:
        j = pair.get("component")
        if j is not None:
            pair["coordinate"] = names[j]
        evidence["counterexample"] = pair
        return Verdict(FALSIFIED, CHECK, evidence, br)
    if np.all(ok):
        return Verdict(VERIFIED, CHECK, evidence, br)
    return Verdict(UNKNOWN, CHECK, evidence, br)


_UNBOUNDED = ("undecided within the budget: no box's Jacobian enclosure stayed finite there, as "
              "for a derivative unbounded near a point (of sqrt, a norm or x / |x| at 0, log "
              "near 0), which is infinite on every box around it however small")


def _jump_reason(jumps) -> str:
    more = f" and {len(jumps) - 1} more" if len(jumps) > 1 else ""
    return (f"f(x, gamma(xi)) may jump in xi ({jumps[0]}{more}): a Jacobian bounds no jump, "
            "so no L is certified (eqn:lip_gamma needs gamma continuous); the search for a jump "
            "found none that breaks the claim. Written with continuous primitives (jnp.maximum, "
            "jnp.minimum, jnp.clip, jnp.abs instead of jnp.where, sign, rounding) it can be "
            "certified")


def check_lipschitz_claim(problem, reference, R_values, *, reference_set="ball",
                          rtol: float = 1e-2, n_samples: int = 1000, seed: int = 0,
                          budget_s: float = DEFAULT_BUDGET_S, stop=None):
    """The claim ``L(R)`` checked at several radii; returns ``(verdict, [per-R verdicts])``
    (:func:`decide_radii` with the same sample count at every radius)."""
    return decide_radii(problem, reference, list(R_values), reference_set=reference_set,
                        budget_s=budget_s, seed=seed, n_samples=n_samples, rtol=rtol,
                        top_samples=n_samples, stop=stop)
