"""A certified decay rate of a quadratic ``W(xt) = xt^T S xt`` along the event-triggered loop
while ``||xt|| >= r``: a settling time and a tube much tighter than the one from ``V``'s own
(A1) rate (etverify/reach/_tube.py).

**What the trigger guarantees.** Between events the control is held, ``xt' = G(xi) + Df``
with ``G(xi) = f(x, gamma(xi)) - f_r(xd, v)`` and ``Df = f(x, gamma(xi_i)) - f(x,
gamma(xi))``. While ``||xt|| >= r`` the trigger (eqn:trig_con) keeps ``beta L_i^T |e| <=
sigma alpha3``, and the claimed ``L(R)`` (eqn:lip_gamma, a premise) bounds ``||Df|| <= L_i^T
|e|``, so ``||Df|| <= thr(||xt||) = sigma alpha3 / beta``. Where the plant's ``f_u`` is one
constant matrix ``B`` (proved: its interval enclosure over the states and controls the loop
can reach has zero width), ``Df = B (u_i - u)`` lies in ``range(B)``, so ``|dW/dxt . Df| <=
(||U^T dW/dxt|| + eps_B ||dW/dxt||) thr`` with ``U`` an orthonormal basis of ``range(B)`` and
``eps_B`` a bound on its float error; else ``||dW/dxt|| thr``.

**The certificate.** ``g(y) = dW/dxt . G(xi) + kappa(xt) thr(||xt||) + lambda W(xt) <= 0`` on
``{V(xt) <= V_bar, ||xt|| >= r}`` x the reference's states over the reference times covered,
proved by certify's box refinement (:func:`etverify.certify.condition_on_boxes`), gives
``W' <= -lambda W`` while ``||xt|| >= r``, every trajectory staying in ``{V <= V_bar}`` (the
decrease premise). Hence for every ``t`` covered, ``W(xt(t)) <= max(W0 e^{-lambda t},
W_r)``, ``W0 = sup W(xt(0))`` over the region (a convex ``W``: its largest value on a box is
at a vertex) and ``W_r = lambda_max(S) r^2`` (inside the ball; an exit starts below ``W_r``
and ``W`` decreases outside). A trajectory not yet in the ball at ``t`` has ``lambda_min(S)
r^2 <= W(xt(t)) <= W0 e^{-lambda t}``, so all have entered by ``ln(W0 / (lambda_min(S) r^2))
/ lambda``.

**Choosing S and lambda.** ``S`` maximises the smallest sampled rate ``-(dW/dxt . G + kappa
thr) / W`` over the box centres of certify's first cover over the region's reference times
(Nelder-Mead over a Cholesky factor, from the identity and ``V``'s own ``P``); ``lambda`` is
``FRACTIONS[0]`` of that rate, else the next ones in turn (the room the box refinement needs:
the proof's upper bounds exceed the true values by the affine remainders). The proof covers
the reference times up to the ``T_entry`` the second would give (capped at ``SPAN_CAP``), so
that the first two both give a ``T_entry`` within what they cover; past the
region's horizon it rests on the premises holding there too (``etverify reach`` checks them
over the horizon), as ``V``'s own ``T_entry`` does. The spring's closed loop is linear in
``xt`` (the controller cancels the cubic), so the best quadratic's rate is what the sector
``||Df|| <= 13.4 ||xt||`` leaves: 0.578 (sampled 0.597) against ``V``'s own 0.049; 0.9 of the
sampled rate is proved (0.537).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from etverify._cache import kernel
from etverify.bounds import (
    EXPECTED_FAILURES,
    ROUNDING_RTOL,
    Interval,
    mode_hull,
    natural_inclusion,
)
from etverify.certify import (
    BoxCondition,
    condition_on_boxes,
    default_per_axis,
    event_state_flow,
    first_cover,
    sublevel_radius,
)

# lambda: this fraction of the sampled rate, the larger tried first (the proof needs room:
# on the spring's built-in region 0.9 takes 4.1M boxes of the 8M cap, 0.7 2.0M)
FRACTIONS = (0.9, 0.7, 0.5)
MAX_CONDITION = 1e6  # cond(S) allowed: lambda_min(S)'s float error stays below 1e-9
EIG_PAD = 1e-9  # relative pad on S's eigenvalues and its inverse's diagonal
SPAN_CAP = 200.0  # s, reference times covered past the phases at most
THETA_CELL = 0.25  # s, reference-time cells of the cover (certify's)


class DecayRate(NamedTuple):
    """``W(xt) = xt^T S xt`` decays at ``lam`` while ``||xt|| >= r``, for every trajectory of
    the region up to time ``t_covered`` (``proved``; else nothing is claimed, with the reason
    in ``why``), from ``W0 >= sup W(xt(0))``; ``eig_lo``, ``eig_hi``: bounds of ``S``'s
    extreme eigenvalues; ``inv_diag``: an upper bound of ``diag(S^{-1})``; ``sampled``: the
    sampled rate ``lam`` came from; ``verdict``: the condition's
    :class:`~etverify.verdicts.Verdict` (None when none was tried)."""

    S: np.ndarray
    lam: float
    W0: float
    eig_lo: float
    eig_hi: float
    inv_diag: np.ndarray
    t_covered: float
    sampled: float
    proved: bool
    verdict: object
    why: str
    seconds: float

    def bound_at(self, t, r: float) -> np.ndarray:
        """Upper bounds of ``W(xt(t))`` for every trajectory (module doc); inf where ``t`` is
        past what is proved."""
        t = np.asarray(t, np.float64)
        if not self.proved:
            return np.full(t.shape, np.inf)
        W = np.maximum(self.W0 * np.exp(-self.lam * t), self.eig_hi * r * r) * (1 + 1e-12)
        return np.where(t <= self.t_covered, W, np.inf)

    def entry_time(self, r: float) -> float:
        """Every trajectory has entered the r-ball by this time (inf when not proved, or past
        what is covered)."""
        if not self.proved:
            return math.inf
        t = math.log(self.W0 / (self.eig_lo * r * r)) / self.lam * (1 + 1e-12) + 1e-12
        return max(t, 0.0) if t <= self.t_covered else math.inf

    def to_dict(self) -> dict:
        v = self.verdict
        return {"S": np.asarray(self.S).tolist(), "lambda": self.lam,
                "sampled_rate": self.sampled, "W0": self.W0, "proved": bool(self.proved),
                "t_covered": self.t_covered if math.isfinite(self.t_covered) else None,
                "verdict": None if v is None else v.status,
                "evidence": None if v is None else v.evidence, "why": self.why,
                "seconds": self.seconds}


def _input_basis(problem, reference, xt_half: float):
    """``(U, eps_B)`` when the plant's ``f_u`` is proved constant over the states and controls
    the loop can reach (``|xt| <= xt_half`` componentwise x the reference's box, ``u`` in the
    controller's range over that set): an orthonormal basis of ``range(f_u)`` and a bound on
    its float error; None otherwise."""
    n, m = problem.n, problem.m
    xd_lo, xd_hi = (np.asarray(b, np.float64) for b in reference.bounds)
    xi_lo = np.concatenate([-xt_half * np.ones(n), xd_lo])
    xi_hi = np.concatenate([xt_half * np.ones(n), xd_hi])

    def f_u(y):
        x, u = y[:n], y[n:]
        return jnp.reshape(jax.jacfwd(lambda uu: problem.plant(x, uu))(u), (-1,))

    x_lo, x_hi = -xt_half + xd_lo[:n], xt_half + xd_hi[:n]
    try:
        u_I = natural_inclusion(problem.controller)(Interval(jnp.asarray(xi_lo),
                                                             jnp.asarray(xi_hi)))
        u_lo, u_hi = np.asarray(u_I.lower, np.float64), np.asarray(u_I.upper, np.float64)
        if not (np.all(np.isfinite(u_lo)) and np.all(np.isfinite(u_hi))):
            return None
        J = natural_inclusion(f_u)(Interval(jnp.asarray(np.concatenate([x_lo, u_lo])),
                                            jnp.asarray(np.concatenate([x_hi, u_hi]))))
    except EXPECTED_FAILURES:  # a primitive without an interval rule: no structure used
        return None
    lo, hi = np.asarray(J.lower, np.float64), np.asarray(J.upper, np.float64)
    if not (np.all(np.isfinite(lo)) and np.array_equal(lo, hi)):
        return None
    B = lo.reshape(n, m)
    U, s, _ = np.linalg.svd(B, full_matrices=False)
    if not s.size or s[0] == 0.0:
        return np.zeros((n, 0)), 0.0  # the control does not act: Df = 0
    keep = s > 1e-12 * s[0]
    U = U[:, keep]
    resid = np.linalg.norm(B - U @ (U.T @ B), 2) / s[keep][-1]
    return U, float(max(4.0 * resid, 1e-12))


def _condition_fn(problem, reference, S, lam: float, basis) -> Callable:
    """``g(y)`` of the module doc, ``y = [xt, xd, w, mode]``."""
    sigma = float(problem.sigma) * (1 + ROUNDING_RTOL)
    lyap = problem.lyapunov
    S = np.asarray(S, np.float64)
    U, eps = basis if basis is not None else (None, 0.0)
    flow = event_state_flow(problem, reference)

    def g(y):
        xt, G = flow(y)
        grad = 2.0 * (S @ xt)
        s = jnp.sqrt(jnp.sum(xt**2))
        full = jnp.sqrt(jnp.sum(grad**2))
        if U is None:
            kappa = full
        elif U.shape[1] == 0:
            kappa = 0.0 * full
        elif U.shape[1] == 1:  # |.| keeps an enclosure that straddles 0 tight; sqrt(.^2) not
            kappa = jnp.abs(jnp.dot(U[:, 0], grad)) + eps * full
        else:
            kappa = jnp.sqrt(jnp.sum((U.T @ grad) ** 2)) + eps * full
        thr = sigma * lyap.alpha3(s) / lyap.beta(s)
        return jnp.dot(grad, G) + kappa * thr + lam * jnp.dot(xt, S @ xt)

    return g


def _sample_terms(problem, reference, X, TH):
    """At sampled event states (``X`` tracking errors, ``TH`` reference times): ``G``, the
    threshold ``thr(||xt||)`` (module doc); arrays for the rate of any ``S``."""
    lyap = problem.lyapunov
    sigma = float(problem.sigma)
    flow = event_state_flow(problem, reference)

    def one(xt, th):
        xd, w, mode = reference.initial(th)
        _, G = flow(jnp.concatenate([xt, xd, w, jnp.reshape(mode, (1,))]))
        s = jnp.sqrt(jnp.sum(xt**2))
        return G, sigma * lyap.alpha3(s) / lyap.beta(s)

    fn = kernel("decay_samples", problem, reference, build=lambda: jax.jit(jax.vmap(one)))
    G, thr = fn(jnp.asarray(X), jnp.asarray(TH))
    return np.asarray(G, np.float64), np.asarray(thr, np.float64)


def sampled_rate(S, X, G, thr, basis) -> float:
    """The smallest ``-(dW/dxt . G + kappa thr) / W`` over the samples (module doc)."""
    SX = X @ S
    W = np.sum(X * SX, 1)
    grad = 2.0 * SX
    full = np.linalg.norm(grad, axis=1)
    if basis is None:
        kappa = full
    else:
        U, eps = basis
        kappa = (np.linalg.norm(grad @ U, axis=1) if U.shape[1] else 0.0) + eps * full
    return float(np.min(-(np.sum(grad * G, 1) + kappa * thr) / W))


def _from_params(p: np.ndarray, n: int) -> np.ndarray:
    L = np.zeros((n, n))
    L[np.tril_indices(n)] = np.concatenate([[1.0], p])
    return L @ L.T


def _nelder_mead(f, x0: np.ndarray, step: float = 0.3, iters: int = 600) -> tuple:
    """Minimise ``f`` from ``x0`` (the standard simplex moves); ``(x, f(x))``."""
    d = len(x0)
    pts = [x0] + [x0 + step * np.eye(d)[i] for i in range(d)]
    vals = [f(p) for p in pts]
    for _ in range(iters):
        order = np.argsort(vals)
        pts, vals = [pts[i] for i in order], [vals[i] for i in order]
        centre = np.mean(pts[:-1], 0)
        refl = centre + (centre - pts[-1])
        fr = f(refl)
        if fr < vals[0]:
            exp = centre + 2.0 * (centre - pts[-1])
            fe = f(exp)
            pts[-1], vals[-1] = (exp, fe) if fe < fr else (refl, fr)
        elif fr < vals[-2]:
            pts[-1], vals[-1] = refl, fr
        else:
            con = centre + 0.5 * (pts[-1] - centre)
            fc = f(con)
            if fc < vals[-1]:
                pts[-1], vals[-1] = con, fc
            else:
                pts = [pts[0]] + [pts[0] + 0.5 * (p - pts[0]) for p in pts[1:]]
                vals = [vals[0]] + [f(p) for p in pts[1:]]
        if abs(vals[-1] - vals[0]) <= 1e-10 * (1 + abs(vals[0])):
            break
    i = int(np.argmin(vals))
    return pts[i], vals[i]


def best_quadratic(X, G, thr, basis, starts) -> tuple[np.ndarray, float]:
    """``(S, rate)``: the ``S`` (normalised, ``cond(S) <= MAX_CONDITION``) with the largest
    sampled rate, from each of ``starts`` (positive definite matrices)."""
    n = X.shape[1]

    def neg(p):
        S = _from_params(p, n)
        e = np.linalg.eigvalsh(S)
        if not (e[0] > 0 and e[-1] <= MAX_CONDITION * e[0]):
            return 1e300
        return -sampled_rate(S, X, G, thr, basis)

    if n == 1:  # W = xt^2 up to scale: nothing to choose
        return np.ones((1, 1)), sampled_rate(np.ones((1, 1)), X, G, thr, basis)
    best = (None, -math.inf)
    for S0 in starts:
        p0 = np.linalg.cholesky(S0 / S0[0, 0])[np.tril_indices(n)][1:]
        p, val = _nelder_mead(neg, p0)
        p, val = _nelder_mead(neg, p, step=0.05)  # a restart: the simplex may have collapsed
        if -val > best[1]:
            best = (_from_params(p, n), -val)
    return best


def _initial_sup(problem, reference, region, S, rate, phase_cells: int = 256) -> float:
    """``sup W(xt(0))`` over the region: per phase cell the box of ``xt(0) = x(0) - xd(phi)``
    (the region's box minus the cell's enclosure of ``xd``), ``W`` convex, so its largest
    value on a box is at a vertex; rounded up."""
    from etverify.bounds import reference_state_cells

    n = problem.n
    edges = np.linspace(region.phase_lo, region.phase_hi, phase_cells + 1)
    rlo, rhi = reference_state_cells(reference, n, rate, jnp.asarray(edges[:-1]),
                                     jnp.asarray(edges[1:]))
    xd_lo, xd_hi = np.asarray(rlo)[:, :n], np.asarray(rhi)[:, :n]
    lo = region.x0_lo[None, :] - xd_hi
    hi = region.x0_hi[None, :] - xd_lo
    corners = np.array(np.meshgrid(*[[0, 1]] * n, indexing="ij")).reshape(n, -1).T
    V = np.where(corners[None, :, :] == 0, lo[:, None, :], hi[:, None, :])  # cells, 2^n, n
    W = np.einsum("cki,ij,ckj->ck", V, S, V)
    return float(W.max()) * (1 + 1e-12)


class DecayPlan(NamedTuple):
    """What :func:`plan_decay` chose from samples: ``S``, its sampled rate, the input basis,
    ``W0`` and the reference-time span ``[theta_lo, theta_hi]`` the proof must cover."""

    S: np.ndarray
    sampled: float
    basis: object
    W0: float
    theta_lo: float
    theta_hi: float
    why: str


def plan_decay(problem, reference, region, rate, V_bar: float, cover=None) -> DecayPlan:
    """``S`` and the span to prove it over (module doc), from the box centres of ``cover``,
    certify's first cover over the region's reference times (computed when None)."""
    n, r = problem.n, float(problem.r)
    th_lo, th_hi = region.phase_lo, region.phase_hi + region.horizon
    basis = _input_basis(problem, reference, sublevel_radius(problem, V_bar))
    if cover is None:
        cover, _ = first_cover(problem, reference, V_bar, th_lo, th_hi, default_per_axis(n),
                               THETA_CELL)
    X_lo, X_hi, T_lo, T_hi = cover
    X = 0.5 * (X_lo + X_hi)
    keep = np.sum(X**2, 1) >= r * r
    X, TH = X[keep], 0.5 * (T_lo + T_hi)[keep]
    if not len(X):
        return DecayPlan(np.eye(n), 0.0, basis, math.inf, th_lo, th_hi, "no event states")
    G, thr = _sample_terms(problem, reference, X, TH)
    starts = [np.eye(n)]
    P = getattr(problem.lyapunov, "P", None)
    if P is not None:
        starts.append(np.asarray(P, np.float64))
    S, sampled = best_quadratic(X, G, thr, basis, starts)
    S = S / np.linalg.eigvalsh(S)[-1]
    if not sampled > 0:
        return DecayPlan(S, sampled, basis, math.inf, th_lo, th_hi,
                         "no quadratic W decays at every sampled event state")
    W0 = _initial_sup(problem, reference, region, S, rate)
    eig = np.linalg.eigvalsh(S)
    t_est = math.log(max(W0 / (eig[0] * r * r), 1.0)) / (FRACTIONS[min(1, len(FRACTIONS) - 1)]
                                                          * sampled)
    span = max(region.horizon, min(SPAN_CAP, 1.1 * t_est))
    return DecayPlan(S, sampled, basis, W0, th_lo, region.phase_hi + span, "")


def decay_rate(problem, reference, plan: DecayPlan, cover, V_bar: float, rate, *,
               phase_hi: float, deadline: float | None = None,
               progress: Callable[[str], None] | None = None) -> DecayRate:
    """Prove the plan's ``W' <= -lambda W`` (module doc) over ``cover = (xt_lo, xt_hi, th_lo,
    th_hi)``, certify's first cover of the event states over the plan's reference times,
    with ``lambda`` each of ``FRACTIONS`` x the sampled rate in turn until one is proved (a
    smaller one may give a ``T_entry`` past the span covered: then the tube alone gains)."""
    say = progress or (lambda _msg: None)
    t0 = time.perf_counter()
    S = np.asarray(plan.S, np.float64)
    eig = np.linalg.eigvalsh(S)
    eig_lo, eig_hi = eig[0] * (1 - EIG_PAD), eig[-1] * (1 + EIG_PAD)
    inv_diag = np.diag(np.linalg.inv(S)) * (1 + EIG_PAD)
    t_covered = plan.theta_hi - phase_hi

    def result(lam, proved, verdict, why):
        return DecayRate(S, float(lam), float(plan.W0), float(eig_lo), float(eig_hi), inv_diag,
                         float(t_covered), float(plan.sampled), bool(proved), verdict, why,
                         time.perf_counter() - t0)

    if plan.why:
        return result(0.0, False, None, plan.why)
    mode_I = mode_hull(reference, plan.theta_lo, plan.theta_hi)
    verdict = None
    for fraction in FRACTIONS:
        lam = fraction * plan.sampled
        say(f"decay rate: W' <= -{lam:.4g} W over {len(cover[0])} boxes")
        name = f"W' <= -lambda W with W = xt^T S xt, lambda = {lam:.6g}, where ||xt|| >= r"
        g = _condition_fn(problem, reference, S, lam, plan.basis)
        cond = BoxCondition(name, "g", g, ("decay", S.tobytes(), float(lam)),
                            float(lam * eig_lo * float(problem.r) ** 2))
        verdict = condition_on_boxes(problem, reference, cover, V_bar, rate, mode_I,
                                     condition=cond, deadline=deadline)
        if verdict.status == "VERIFIED":
            return result(lam, True, verdict, "")
        if deadline is not None and time.perf_counter() > deadline:
            break
    return result(0.0, False, verdict, "the condition was not proved (the verdict's evidence)")


def span_cover(problem, reference, plan: DecayPlan, V_bar: float, cover=None):
    """Certify's first cover of the event states over the plan's reference times (``cover``,
    one over the region's own, when the plan needs no more)."""
    if cover is not None and (not len(cover[3]) or plan.theta_hi <= float(np.max(cover[3]))):
        return cover
    return first_cover(problem, reference, V_bar, plan.theta_lo, plan.theta_hi,
                       default_per_axis(problem.n), THETA_CELL)[0]


def region_decay_rate(problem, reference, region, *, deadline: float | None = None,
                      progress: Callable[[str], None] | None = None) -> DecayRate:
    """:func:`plan_decay` and :func:`decay_rate` over certify's first cover of the plan's
    reference times, for a region (validated here); the tube of
    :func:`~etverify.reach.reach_tube` takes it as ``decay=``. It rests on the premises that
    ``etverify reach`` checks (the claimed ``L(R)``, the decrease of ``V``), over the plan's
    span of reference times."""
    from etverify.certify import event_set_data

    if isinstance(reference, str):
        reference = problem.reference(reference)
    region = region.validated(problem.n)
    _, _, rate, V_bar, _, _ = event_set_data(problem, reference, region)
    plan = plan_decay(problem, reference, region, rate, V_bar)
    cover = span_cover(problem, reference, plan, V_bar)
    return decay_rate(problem, reference, plan, cover, V_bar, rate, phase_hi=region.phase_hi,
                      deadline=deadline, progress=progress)
