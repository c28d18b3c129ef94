"""The lower bounds ``T`` on inter-execution times of Theorems 1-3 (eqn:T_case1, eqn:T_case3) and
the smallest admissible ``r``; the (A1) decrease check.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from etverify._cache import kernel
from etverify._config import require_x64
from etverify._stored_kernels import content_key
from etverify.bounds import interval as iv
from etverify.bounds._constants import (
    _I,
    Constants,
    _sup_bnb,
    delta_min,
    initial_radius,
)
from etverify.bounds._interpreter import natural_inclusion
from etverify.bounds._interval_ops import Interval
from etverify.bounds._sets import (
    _membership,
    covered_set,
    sample_set,
    set_params,
)
from etverify.loop import error_dynamics
from etverify.verdicts import FALSIFIED, UNKNOWN, VERIFIED, Verdict

# ==================================================================================== T


def _log1p_ratio_over(num: float, den: float, rate: float) -> float:
    """``log(1 + num/den) / rate`` rounded down (``num``: lower bound; ``den``, ``rate``: upper)."""
    if not num > 0:
        return 0.0
    # a time: at least 0 (an infinite den or rate rounds the quotient down past 0)
    return max(0.0, iv.div_dn_f(iv.log1p_dn_f(iv.div_dn_f(num, den)), rate))


def theorem1_T(k: Constants) -> dict:
    """eqn:T_case1: ``T >= log(1 + Delta_r^{mu0} / (P0 + c)) / ||L0||`` (Theorem thm:vdot_bound)."""
    den = iv.add_up_f(k.P0(), k.c.value)
    T = _log1p_ratio_over(k.Delta.value, den, k.norm_L0())
    return {"T": T, "feasible": bool(k.Delta.value > 0), "P0_plus_c": den,
            "condition": "Delta_r^mu0 > 0"}


def _M_norm(k: Constants, n: int) -> tuple[float, float]:
    Q = k.L0[:2 * n]
    M = k.L0[2 * n:]
    return iv.norm_up_f(Q), iv.norm_up_f(M)


def theorem2_T(k: Constants, n: int) -> dict:
    """eqn:T_case2 (Theorem thm:v_bound): feasible iff ``Delta - 2 d_v ||M(R0)|| > 0``;
    ``T >= log(1 + (Delta - 2 d_v ||M||) / (P0 + 2 d_v ||M||)) / ||Q0||``."""
    Qn, Mn = _M_norm(k, n)
    two_dvM = iv.mul_up_f(2.0 * k.d_v, Mn)
    margin = iv.sub_dn_f(k.Delta.value, two_dvM)
    feasible = margin > 0
    den = iv.add_up_f(k.P0(), two_dvM)
    T = _log1p_ratio_over(margin, den, Qn) if feasible else None
    return {"T": T, "feasible": bool(feasible), "margin": margin,
            "condition": "Delta_r^mu0 - 2 d_v ||M(R0)|| > 0"}


def theorem3_T(k: Constants, n: int, max_k: int = 100_000) -> dict:
    """eqn:T_case3 (Theorem thm:v_jump_dwell): feasible iff ``Delta - J_v ||M(R0)|| > 0``;
    ``T >= max_{k=1..N} min(k T_v, T_k)``, ``T_k = log(1 + (Delta - k J_v ||M||)/(P0 + c))/||L0||``,
    ``N = floor(Delta / (J_v ||M||))``."""
    _, Mn = _M_norm(k, n)
    JM = iv.mul_up_f(k.J_v, Mn)
    margin = iv.sub_dn_f(k.Delta.value, JM)
    feasible = margin > 0
    if not feasible:
        return {"T": None, "feasible": False, "margin": margin, "N": 0,
                "condition": "Delta_r^mu0 - J_v ||M(R0)|| > 0"}
    N = int(min(math.floor(iv.div_dn_f(k.Delta.value, JM)) if JM > 0 else max_k, max_k))
    den = iv.add_up_f(k.P0(), k.c.value)
    rate = k.norm_L0()
    best, best_k = 0.0, 0
    for kk in range(1, max(N, 1) + 1):
        num = iv.sub_dn_f(k.Delta.value, iv.mul_up_f(float(kk), JM))
        Tk = _log1p_ratio_over(num, den, rate)
        kTv = iv.mul_dn_f(float(kk), k.T_v)
        val = min(kTv, Tk)
        if val > best:
            best, best_k = val, kk
        if kTv >= Tk:  # k T_v increases and T_k decreases: no later k does better
            break
    return {"T": best, "feasible": True, "margin": margin, "N": N, "k_best": best_k,
            "condition": "Delta_r^mu0 - J_v ||M(R0)|| > 0"}


def smallest_admissible_r(problem, reference, R0: float | None = None, *, theorem: int = 3,
                          L=None, rel_tol: float = 1e-5) -> dict:
    """The smallest trigger radius ``r`` meeting the feasibility condition of Theorem 3
    (``Delta_r^{mu0} > J_v ||M(R0)||``) or Theorem 2 (``> 2 d_v ||M(R0)||``).

    ``Delta_r^{mu0}`` is non-decreasing in ``r`` (a minimum over a shrinking interval), so a
    bisection on ``r`` with the certified lower bound of Delta returns an ``r`` above which
    the condition is certified (``r_min``), next to the sampled threshold.
    """
    R0 = initial_radius(problem, reference) if R0 is None else float(R0)
    mu0 = float(_I(problem.lyapunov.mu, R0).upper)
    Lfun = problem.lipschitz if L is None else L
    L0 = np.asarray(Lfun(jnp.asarray(R0, jnp.float64)), np.float64)
    n = problem.n
    Mn = iv.norm_up_f(L0[2 * n:])
    if theorem == 3:
        need = iv.mul_up_f(float(reference.jump_size), Mn)
    else:
        r_lo, r_hi = (np.asarray(b, np.float64) for b in reference.bounds)
        d_v = iv.norm_up_f(np.maximum(np.abs(r_lo[n:]), np.abs(r_hi[n:])))
        need = iv.mul_up_f(2.0 * d_v, Mn)
    if need <= 0:
        return {"r_min": 0.0, "r_min_sampled": 0.0, "threshold": need, "theorem": theorem}

    def ok(r, which):
        b = delta_min(problem, r, max(mu0, r), rtol=1e-7)
        return (b.value if which == "cert" else b.sampled) > need

    out = {}
    for which in ("cert", "samp"):
        hi_r = mu0
        if not ok(hi_r, which):
            out[which] = None
            continue
        lo_r = hi_r * 1e-12
        if ok(lo_r, which):
            out[which] = lo_r
            continue
        while hi_r - lo_r > rel_tol * hi_r:  # bisection in log r
            mid = math.sqrt(lo_r * hi_r)
            if ok(mid, which):
                hi_r = mid
            else:
                lo_r = mid
        out[which] = hi_r
    return {"r_min": out["cert"], "r_min_sampled": out["samp"], "threshold": need,
            "theorem": theorem, "mu0": mu0}


# =========================================================================== (A1) decrease


def decrease_check(problem, reference, R: float, *, reference_set: str = "box",
                   max_boxes: int = 200_000, affine: bool = True) -> Verdict:
    """(A1): ``dV/dxt . G(xi) <= -alpha3(||xt||)`` over ``S(R)``, as the sup of
    ``D(xi) = dV/dxt . G(xi) + alpha3(||xt||)`` (must be ``<= 0``).

    VERIFIED if the certified sup is ``<= 0``; FALSIFIED with a point of ``S(R)`` where the
    interval enclosure of ``D`` lies above 0; else UNKNOWN with the bracket (and the best
    point, ``proven: False``, where its float ``D`` is positive but its enclosure is not).
    Where (A1) holds with equality (the spring with ``H = I``: ``D = 0`` identically) no
    enclosure can prove ``<= 0`` and the verdict is UNKNOWN with an upper end that shrinks
    with the boxes.
    ``affine``: enclose ``D`` in affine arithmetic (intersected with intervals; tighter where
    ``gamma`` cancels plant terms, slower to compile) rather than natural intervals.
    """
    require_x64()
    n = problem.n
    G = error_dynamics(problem, reference)  # eqn:xt_uc
    lyap = problem.lyapunov

    def D(xi):
        xt = xi[:n]
        dV = jax.grad(lyap.V)(xt)
        return jnp.dot(dV, G(xi)) + lyap.alpha3(jnp.sqrt(jnp.sum(xt**2)))

    from etverify.bounds._affine_rules import affine_inclusion

    # affine: the cancellations in G survive to second order
    D_I = affine_inclusion(D, intersect=True) if affine else natural_inclusion(D)
    cover = covered_set(problem, reference, R, reference_set)
    excluded, inside = _membership(problem, reference_set)
    pts = sample_set(problem, cover, 2000, seed=2)
    scale = float(_I(lyap.alpha3, max(R, 1e-300)).upper)
    res = _sup_bnb(D, lambda b: D_I(b).upper, cover.lo, cover.hi, params=set_params(cover),
                   rtol=1e-3, atol=1e-6 * scale, max_boxes=max_boxes, extra_points=pts,
                   excluded=excluded, inside=inside,
                   cache=("A1", problem.controller, problem.plant, problem.lyapunov,
                          reference.dynamics, reference_set, affine),
                   keep=content_key("(A1) box", problem, reference,
                                    str(getattr(reference_set, "kind", reference_set)), affine))
    cert, samp = float(res.certified[0]), float(res.sampled[0])
    evidence = {"R": float(R), "set": cover.to_dict(), "sup_sampled": samp,
                "sup_certified": cert, "boxes": res.boxes, "scale_alpha3_R": scale}
    if cert <= 0:
        return Verdict(VERIFIED, "(A1) decrease", evidence, (samp, cert))
    if samp > 0:
        # the float value at the best point is only evidence: FALSIFIED when the interval
        # enclosure of D at that point lies above 0 (a rounding-error-sized excess of a D
        # that is 0 in exact arithmetic, or of a tiny alpha3, stays UNKNOWN)
        xi = np.asarray(res.argmax[0], np.float64)
        point = kernel("A1_point", problem.controller, problem.plant, problem.lyapunov,
                       reference.dynamics, build=lambda: jax.jit(
                           lambda z: natural_inclusion(D)(Interval(z)).lower))
        D_lower = float(point(jnp.asarray(xi)))
        evidence["counterexample"] = {"xi": xi.tolist(), "D": samp, "D_lower": D_lower}
        # on the trajectory set only the samples are true reference states; the branch
        # and bound's points lie in the enclosure's box
        true_state = cover.kind != "trajectory" or bool(np.any(np.all(pts == xi, axis=1)))
        if D_lower > 0 and true_state:
            return Verdict(FALSIFIED, "(A1) decrease", evidence, (samp, cert))
        evidence["counterexample"]["proven"] = False
        if not true_state:
            evidence["counterexample"]["note"] = ("a point of the enclosure's box, off the "
                                                  "reference's orbit: not a counterexample")
    return Verdict(UNKNOWN, "(A1) decrease", evidence, (samp, cert))
