"""The premises of a certificate, checked: the claimed ``L(R)`` (eqn:lip_gamma) and the decrease
of ``V`` (A1) on which :func:`etverify.certify.certify`'s set of event states rests.

A certificate is only as good as these two:

- **L(R).** The trigger eqn:trig_con uses ``L_i = L(||xt(t_i)||)`` with ``||xt(t_i)||`` in
  ``[r, R0_max]``; eqn:Vdot needs ``L(R)`` to satisfy eqn:lip_gamma on ``S(R)`` for every such
  ``R``. :func:`lipschitz_premise` is the ONE place that calls the bound module's verdict
  (:func:`etverify.bounds.check_lipschitz_claim`) for it.
- **Decrease.** With the trigger holding ``beta L_i^T |e| <= sigma alpha3`` between events,
  eqn:Vdot_asymp gives ``Vdot <= dV/dxt G(xi) + sigma alpha3(||xt||)``. So ``V`` does not increase
  while ``||xt|| >= r`` (the step of Lemma lem:bounded that bounds the event states by
  ``V_bar``) as soon as ``D_sigma(xi) = dV/dxt G(xi) + sigma alpha3(||xt||) <= 0`` on
  ``{V(xt) <= V_bar, ||xt|| >= r}`` x the reference's states. (A1) implies it
  (``D_sigma <= D_1``) with the margin ``(1 - sigma) alpha3 > 0``: it is strict where (A1)
  holds with equality (the spring: ``D_1 = 0``) and can in principle be proved by intervals;
  a point with ``D_sigma > 0`` breaks (A1) too. (For the spring the margin at the r-sphere,
  ``(1 - sigma) alpha3(r) = 1.2e-5``, is below what the affine enclosure of the cancelling
  cubic terms reaches within the budget: the verdict there is UNKNOWN, docs/certify.md.)
  :func:`decrease_on_boxes` bounds ``D_sigma`` over certify's own boxes of event states
  (which cover ``{V(xt) <= V_bar, ||xt|| >= r}`` x the reference's orbit: where the trajectory
  is while ``||xt|| >= r``); where that is inconclusive :func:`check` asks
  :func:`etverify.bounds.decrease_check` for (A1) itself over ``S(R0_max)``.

Each premise ends as a :class:`etverify.verdicts.Verdict` (VERIFIED, FALSIFIED with the point,
UNKNOWN with the bracket); :func:`guarantee` turns them into ``"certified"``, ``"conditional"``
or ``"none"``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from etverify.bounds._interpreter import natural_inclusion
from etverify.bounds._interval_ops import Interval
from etverify.verdicts import FALSIFIED, UNKNOWN, VERIFIED, Verdict, worst

LIPSCHITZ = "L(R) eqn:lip_gamma on S(R), R in [r, R0_max]"
DECREASE = ("decrease: dV/dxt G + sigma alpha3 <= 0 where V <= V_bar, ||xt|| >= r "
            "((A1), eqn:Vdot_neg)")


def radii(r: float, R_max: float, count: int = 4) -> np.ndarray:
    """``count + 1`` radii from ``r`` to ``R_max``, geometrically spaced (``[r]`` if equal)."""
    if not R_max > r:
        return np.array([float(r)])
    return np.geomspace(float(r), float(R_max), count + 1)


def lipschitz_premise(problem, reference, r: float, R_max: float, *, count: int = 4,
                      reference_set: str = "box") -> Verdict:
    """The claimed ``L(R)`` over the whole interval ``[r, R_max]`` (eqn:lip_gamma).

    The bound module certifies ``L_cert(R_k)`` (the sup over ``S(R_k)``) at the radii
    ``R_0 = r < ... < R_K = R_max`` (:func:`radii`). ``S(R)`` grows with ``R``, so
    ``L_cert(R_{k+1})`` holds on ``S(R)`` for every ``R <= R_{k+1}``; if it is at most the
    claim's interval lower bound over ``[R_k, R_{k+1}]`` (natural inclusion of
    ``problem.lipschitz``), the claim holds for every ``R`` in the cell. VERIFIED when every
    cell is covered, FALSIFIED when the bound module finds a counterexample pair at some
    radius, else UNKNOWN (the cells not covered are named in the evidence).
    """
    from etverify.bounds import check_lipschitz_claim

    Rs = radii(r, R_max, count)
    combined, parts = check_lipschitz_claim(problem, reference, Rs, reference_set=reference_set)
    evidence = {"radii": Rs.tolist(), "reference_set": reference_set,
                "statuses": [p.status for p in parts],
                "L_certified": [np.asarray(p.evidence["L_certified"]).tolist() for p in parts],
                "L_claimed": [np.asarray(p.evidence["L_claimed"]).tolist() for p in parts]}
    if combined.status == FALSIFIED:
        evidence["counterexample"] = combined.evidence.get("counterexample")
        return Verdict(FALSIFIED, LIPSCHITZ, evidence)
    claim_I = natural_inclusion(problem.lipschitz)
    uncovered = []
    cells = [(Rs[0], Rs[0], parts[0])] + [(Rs[k], Rs[k + 1], parts[k + 1])
                                          for k in range(len(Rs) - 1)]
    for a, b, part in cells:
        claim_lo = np.asarray(claim_I(Interval(float(a), float(b))).lower, np.float64)
        cert = np.asarray(part.evidence["L_certified"], np.float64)
        if not np.all(claim_lo >= cert):
            uncovered.append([float(a), float(b)])
    evidence["uncovered_cells"] = uncovered
    status = VERIFIED if not uncovered else UNKNOWN
    return Verdict(status, LIPSCHITZ, evidence)


def _decrease_box_kernel(problem, reference):
    """Jitted ``(xt_lo, xt_hi, th_lo, th_hi, rate, mode_lo, mode_hi) -> (upper, centre)``:
    an affine-arithmetic upper bound of ``D_sigma`` over each box of event states (tracking
    error box x reference-time cell, the reference enclosed on its orbit as in certify) and
    ``D_sigma`` at the box's centre (the reference at its state at the centre time)."""
    from etverify.bounds._affine_rules import affine_inclusion
    from etverify.certify._event_set import _reference_cells

    n = problem.n
    sigma = float(problem.sigma)
    lyap = problem.lyapunov

    def D(y):  # y = [xt, xd, w, mode]
        xt, xd = y[:n], y[n:2 * n]
        w, mode = y[2 * n:-1], y[-1]
        v = reference.exo_output(w, mode)
        xi = jnp.concatenate([xt, xd, v])
        G = problem.plant(xt + xd, problem.controller(xi)) - reference.dynamics(xd, v)
        return jnp.dot(jax.grad(lyap.V)(xt), G) + sigma * lyap.alpha3(jnp.sqrt(jnp.sum(xt**2)))

    D_I = affine_inclusion(D, intersect=True)

    def build(m):
        @jax.jit
        def batch(xlo, xhi, th_lo, th_hi, rate, mode_lo, mode_hi):
            rlo, rhi = _reference_cells(reference, n, rate, th_lo, th_hi)
            k = xlo.shape[0]
            lo = jnp.concatenate([xlo, rlo, jnp.broadcast_to(mode_lo, (k, m))], 1)
            hi = jnp.concatenate([xhi, rhi, jnp.broadcast_to(mode_hi, (k, m))], 1)
            ub = jax.vmap(lambda a, b: D_I(Interval(a, b)).upper)(lo, hi)
            th_c = 0.5 * (th_lo + th_hi)
            xd_c, w_c, _ = jax.vmap(reference.initial)(th_c)
            rc = jnp.concatenate([xd_c, w_c], 1)
            mc = jnp.broadcast_to(0.5 * (mode_lo + mode_hi), (k, m))
            centre = jax.vmap(D)(jnp.concatenate([0.5 * (xlo + xhi), rc, mc], 1))
            return ub, centre

        return batch

    return build


_BOX_KERNELS: dict = {}


def decrease_on_boxes(problem, reference, boxes, V_bar: float, rate, mode_I, *,
                      max_boxes: int = 150_000, max_rounds: int = 4) -> Verdict:
    """``D_sigma <= 0`` (module docstring) over the event-state set that certify covered:
    ``boxes = (xt_lo, xt_hi, th_lo, th_hi)`` cover ``{V(xt) <= V_bar, ||xt|| >= r}`` x the
    reference at its times in the cells. Boxes whose bound is not ``<= 0`` are halved along
    their widest coordinate (the reference time scaled by the reference's rate) for up to
    ``max_rounds`` rounds; boxes that provably miss the set are dropped. VERIFIED when every
    box is ``<= 0``; FALSIFIED when a box centre in the set has ``D_sigma`` clearly ``> 0``
    (that point breaks (A1) too); else UNKNOWN with the bracket."""
    from etverify.certify._box import _kernels
    from etverify.certify._search import _chunked, _halves

    n, r = problem.n, float(problem.r)
    key = (problem, reference)
    mode_lo = jnp.atleast_1d(jnp.asarray(mode_I.lower, jnp.float64))
    mode_hi = jnp.atleast_1d(jnp.asarray(mode_I.upper, jnp.float64))
    if key not in _BOX_KERNELS:
        _BOX_KERNELS[key] = _decrease_box_kernel(problem, reference)(int(mode_lo.shape[0]))
    kern = _BOX_KERNELS[key]
    rate_j = jnp.asarray(rate, jnp.float64)
    keep_k = _kernels(problem, reference).keep
    vb = jnp.float64(V_bar)

    def evaluate(xl, xh, tl, th):
        ub = _chunked(lambda a, b, c, d: kern(a, b, c, d, rate_j, mode_lo, mode_hi)[0])(
            xl, xh, tl, th)
        ce = _chunked(lambda a, b, c, d: kern(a, b, c, d, rate_j, mode_lo, mode_hi)[1])(
            xl, xh, tl, th)
        return ub, ce

    def in_set(xc):
        V = np.asarray(jax.vmap(problem.lyapunov.V)(jnp.asarray(xc)))
        return (V <= V_bar * (1 - 1e-12)) & (np.sum(xc**2, 1) >= r * r * (1 + 1e-12))

    xl, xh, tl, th = (np.asarray(a, np.float64) for a in boxes)
    ub, ce = evaluate(xl, xh, tl, th)
    point = {}

    def absorb(xl, xh, tl, th, ce, best):
        vals = np.where(in_set(0.5 * (xl + xh)), ce, -np.inf)
        j = int(np.argmax(vals))
        if vals[j] > best:
            point.update(xt=(0.5 * (xl[j] + xh[j])).tolist(),
                         reference_time=float(0.5 * (tl[j] + th[j])), D_sigma=float(vals[j]))
            return float(vals[j])
        return best

    sampled = absorb(xl, xh, tl, th, ce, -np.inf)
    retired_ub = -np.inf
    total, rounds = len(xl), 0
    scale = float(natural_inclusion(problem.lyapunov.alpha3)(Interval(r, r)).lower)
    while True:
        bad = ub > 0
        if np.any(~bad):
            retired_ub = max(retired_ub, float(ub[~bad].max()))
        xl, xh, tl, th, ub = xl[bad], xh[bad], tl[bad], th[bad], ub[bad]
        if not len(xl) or sampled > 1e-9 * scale or rounds >= max_rounds or total >= max_boxes:
            break
        rounds += 1
        lo = np.concatenate([xl, tl[:, None]], 1)
        hi = np.concatenate([xh, th[:, None]], 1)
        w = (hi - lo) / np.concatenate([np.ones(n), [1.0 / max(float(np.max(rate)), 1e-12)]])
        axis = np.argmax(w, 1)
        kids_lo, kids_hi = [], []
        for a in range(n + 1):
            sel = axis == a
            if np.any(sel):
                for half in _halves(lo[sel], hi[sel], a):
                    kids_lo.append(half[0])
                    kids_hi.append(half[1])
        lo, hi = np.concatenate(kids_lo), np.concatenate(kids_hi)
        alive = np.asarray(keep_k(jnp.asarray(lo[:, :n]), jnp.asarray(hi[:, :n]), vb), bool)
        lo, hi = lo[alive], hi[alive]
        xl, xh, tl, th = lo[:, :n], hi[:, :n], lo[:, n], hi[:, n]
        total += len(xl)
        if not len(xl):
            break
        ub, ce = evaluate(xl, xh, tl, th)
        sampled = absorb(xl, xh, tl, th, ce, sampled)
    cert = max(retired_ub, float(ub.max()) if len(ub) else -np.inf)
    evidence = {"V_bar": float(V_bar), "sigma": float(problem.sigma), "sup_sampled": sampled,
                "sup_certified": cert, "boxes": int(total), "rounds": rounds,
                "set": "certify's boxes of {V(xt) <= V_bar, ||xt|| >= r} x reference cells"}
    if cert <= 0:
        return Verdict(VERIFIED, DECREASE, evidence, (sampled, cert))
    if sampled > 1e-9 * scale:
        evidence["counterexample"] = point  # xt and the reference at its state at that time
        return Verdict(FALSIFIED, DECREASE, evidence, (sampled, cert))
    return Verdict(UNKNOWN, DECREASE, evidence, (sampled, cert))


def check(problem, reference, R0_max: float, boxes, V_bar: float, rate, mode_I) -> list:
    """Both premises of a certificate whose first events have ``||xt(t_0)|| <= R0_max`` and
    whose event states are covered by ``boxes`` (:func:`decrease_on_boxes`); an inconclusive
    decrease is handed to (A1) over ``S(R0_max)`` (:func:`etverify.bounds.decrease_check`)."""
    from etverify.bounds import decrease_check

    r = float(problem.r)
    R_max = max(float(R0_max), r)
    dec = decrease_on_boxes(problem, reference, boxes, V_bar, rate, mode_I)
    if dec.status == FALSIFIED:  # no guarantee either way: skip the costlier L(R) check
        return [Verdict(UNKNOWN, LIPSCHITZ, {"skipped": "the decrease premise is FALSIFIED"}),
                dec]
    lip = lipschitz_premise(problem, reference, r, R_max)
    if dec.status == UNKNOWN:
        a1 = decrease_check(problem, reference, R_max, reference_set="box", max_boxes=20_000)
        evidence = dict(dec.evidence, A1=a1.to_dict())
        if a1.status != UNKNOWN:
            if a1.status == FALSIFIED:
                evidence["counterexample"] = a1.evidence.get("counterexample")
            dec = Verdict(a1.status, DECREASE, evidence, dec.bracket)
    return [lip, dec]


def guarantee(premises) -> str:
    """``"certified"`` (every premise VERIFIED), ``"none"`` (one FALSIFIED) or
    ``"conditional"`` (none FALSIFIED, one UNKNOWN)."""
    status = worst(p.status for p in premises) if premises else UNKNOWN
    return {VERIFIED: "certified", FALSIFIED: "none", UNKNOWN: "conditional"}[status]


def premise_summary(premises) -> list[dict]:
    """``[{"name", "verdict", "evidence"}]`` for the JSON output."""
    return [{"name": p.check, "verdict": p.status, "evidence": p.to_dict()["evidence"]}
            for p in premises]
