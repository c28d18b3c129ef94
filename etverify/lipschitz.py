"""The Lipschitz vector ``L(R)`` of eqn:lip_gamma over ``S(R)`` (eqn:Sdef): bracket and verdict.

For ``xi = [xt; xd; v]`` and ``x = xt + xd``, eqn:lip_gamma asks
``||f(x, gamma(xi + e)) - f(x, gamma(xi))|| <= L(R)^T |e|`` for all ``xi, xi + e`` in ``S(R)``.
With ``F_x(zeta) = f(x, gamma(zeta))`` and the mean value theorem on the convex set ``S(R)``,

    ||F_x(xi + e) - F_x(xi)|| <= sum_j |e_j| sup_{zeta in S(R)} ||d F_x / d zeta_j (zeta)||,

for every ``x`` in ``X(R) = {xt + xd : xi in S(R)}``. So

- the **certified upper bound** is ``L_j^cert >= sup_{x in X(R), zeta in S(R)} ||d_j F_x(zeta)||``,
  from the interval Jacobian (``natural_inclusion(jax.jacfwd(F))``) over boxes covering
  ``S(R)`` times a box holding ``X(R)``, refined by branch and bound;
- the **sampled lower bound** is ``L_j^samp = max ||d_j F_x(xi)||`` with ``x = xt + xd`` of the
  same point, over points drawn in ``S(R)`` (uniformly, on its boundary, at extreme points,
  and the centres of the branch-and-bound boxes). Every valid ``L`` has ``L_j >= L_j^samp``
  (take ``e`` along coordinate ``j`` and let it shrink), so ``L_samp <= L_cert`` always.

When ``f`` is affine in ``u`` with a constant input matrix (the spring, the pendulum), the
``x``-dependence drops out and the two bounds meet as the boxes shrink.

The set covered: ``S(R) = {V(xt) <= alpha2(R)} x W`` where ``W`` is ``{||[xd; v]|| <= d}`` (the
paper's eqn:Sdef, ``reference_set="ball"``, ``d`` the certified bound of the reference box) or
the reference's own box (``reference_set="box"``, tighter, what the trajectories visit). The
paper's ``L(R)`` was derived on the larger ball ``B_i`` of Remark rem:Li.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from etverify import interval as iv
from etverify.errors import InputError
from etverify.inclusion import natural_inclusion
from etverify.interval import Interval
from etverify.verdicts import FALSIFIED, UNKNOWN, VERIFIED, Verdict

CHUNK = 4096
REFERENCE_SETS = ("ball", "box")


# ============================================================================ branch and bound


@dataclass(frozen=True)
class BnBResult:
    """Outcome of :func:`branch_and_bound` for a vector objective ``g`` (length ``m``).

    ``certified[j] >= sup g_j`` over the set (sound); ``sampled[j] = g_j(argmax[j]) <= sup g_j``
    (attained at a point of the set); ``boxes`` counts interval evaluations; ``converged``
    says whether every component met ``certified <= sampled (1 + rtol) + atol``.
    """

    certified: np.ndarray
    sampled: np.ndarray
    argmax: np.ndarray
    boxes: int
    converged: bool


def _run_chunked(fn, arrays, chunk):
    """Apply a fixed-size jitted ``fn`` to arrays with a leading batch axis of any length."""
    n = arrays[0].shape[0]
    if n == 0:
        return None
    outs = []
    for start in range(0, n, chunk):
        part = [a[start:start + chunk] for a in arrays]
        k = part[0].shape[0]
        if k < chunk:
            part = [np.concatenate([p, np.repeat(p[-1:], chunk - k, axis=0)]) for p in part]
        res = fn(*part)
        res = [np.asarray(r)[:k] for r in res]
        outs.append(res)
    return [np.concatenate([o[i] for o in outs]) for i in range(len(outs[0]))]


def branch_and_bound(upper_fn, point_fn, lo, hi, *, rtol: float = 1e-2, atol: float = 1e-12,
                     max_boxes: int = 400_000, chunk: int = CHUNK, extra_points=None,
                     max_active: int = 20_000, weights=None, project=None) -> BnBResult:
    """Certified supremum of a vector function over a set covered by boxes.

    **Arguments:**

    - ``upper_fn(lo, hi)``: jitted, on ``(chunk, D)`` arrays of box corners, returns
      ``(ub, excluded)``: ``ub[b, j] >= sup g_j`` over box ``b`` intersected with the set, and
      ``excluded[b]`` true only where the box provably misses the set.
    - ``point_fn(points)``: jitted, returns ``(values, inside)``: ``g`` at points and whether
      each point is in the set.
    - ``lo, hi``: a box containing the set (``D`` numbers each).
    - ``extra_points``: points to evaluate first (samples in the set).
    - ``weights``: 0/1 per component; components with weight 0 are bounded (over the final
      cover) but do not drive the refinement.
    - ``project``: optional map of box centres to nearby points meant to lie in the set
      (e.g. radially onto its boundary); the centres and their projections are both tried.

    Boxes are split in two along the coordinate that lowers the larger half's bound most
    (all coordinates are tried); a box is retired once all its bounds are within the
    tolerance of the best sampled values. Returns a :class:`BnBResult`.
    """
    lo = np.asarray(lo, np.float64).reshape(1, -1)
    hi = np.asarray(hi, np.float64).reshape(1, -1)
    dim = lo.shape[1]
    widths0 = np.maximum(hi - lo, 0.0)[0]
    split_dims = np.nonzero(widths0 > 0)[0]
    scale0 = np.where(widths0 > 0, widths0, 1.0)

    sampled = None
    argmax = None

    def absorb(points):
        nonlocal sampled, argmax
        if points is None or len(points) == 0:
            return
        vals, inside = _run_chunked(point_fn, [np.asarray(points, np.float64)], chunk)
        vals = np.where(inside[:, None] & np.isfinite(vals), vals, -np.inf)
        best = np.argmax(vals, axis=0)
        best_vals = vals[best, np.arange(vals.shape[1])]
        if sampled is None:
            sampled = np.full(vals.shape[1], -np.inf)
            argmax = np.full((vals.shape[1], dim), np.nan)
        better = best_vals > sampled
        sampled = np.where(better, best_vals, sampled)
        argmax[better] = np.asarray(points)[best[better]]

    def absorb_centres(points):
        absorb(points)
        if project is not None:
            absorb(np.asarray(project(points), np.float64))

    absorb(extra_points)
    ub, excl = _run_chunked(upper_fn, [lo, hi], chunk)
    evaluated = 1
    keep = ~excl
    lo, hi, ub = lo[keep], hi[keep], ub[keep]
    m = ub.shape[1] if len(ub) else (len(sampled) if sampled is not None else 1)
    retired = np.full(m, -np.inf)
    wmask = np.ones(m, bool) if weights is None else np.asarray(weights) > 0
    converged = True
    # coordinates worth trying: all at first and every 4th round; in between only those
    # that were chosen for at least 1% of the splits of the last full round
    useful = np.ones(len(split_dims), bool)
    it = 0
    while len(lo):
        absorb_centres(0.5 * lo + 0.5 * hi)
        low = np.where(np.isfinite(sampled), sampled, -np.inf) if sampled is not None \
            else np.full(m, -np.inf)
        target = np.where(np.isfinite(low), low + rtol * np.abs(low) + atol, -np.inf)
        done = np.all((ub <= target) | ~wmask, axis=1)
        if np.any(done):
            retired = np.maximum(retired, ub[done].max(axis=0))
        lo, hi, ub = lo[~done], hi[~done], ub[~done]
        if not len(lo):
            break
        if evaluated >= max_boxes or len(split_dims) == 0:
            converged = False
            break
        scale = np.maximum(np.abs(low), atol)
        scale = np.where(np.isfinite(scale), scale, 1.0)
        excess = np.max(np.where(wmask, (ub - np.where(np.isfinite(low), low, 0.0)) / scale,
                                 -np.inf), axis=1)
        order = np.argsort(-excess)
        take = order[:max_active]
        rest = order[max_active:]
        a_lo, a_hi, a_ub = lo[take], hi[take], ub[take]
        full_round = it % 4 == 0
        trial = split_dims if full_round else split_dims[useful]
        it += 1
        n_a, n_d = len(a_lo), len(trial)
        mid = 0.5 * a_lo + 0.5 * a_hi
        c_lo = np.repeat(a_lo[:, None, None, :], 2, axis=2).repeat(n_d, axis=1)
        c_hi = np.repeat(a_hi[:, None, None, :], 2, axis=2).repeat(n_d, axis=1)
        for k, d in enumerate(trial):
            c_hi[:, k, 0, d] = mid[:, d]
            c_lo[:, k, 1, d] = mid[:, d]
        flat_lo = c_lo.reshape(-1, dim)
        flat_hi = c_hi.reshape(-1, dim)
        c_ub, c_ex = _run_chunked(upper_fn, [flat_lo, flat_hi], chunk)
        evaluated += len(flat_lo)
        c_ub = np.where(c_ex[:, None], -np.inf, c_ub).reshape(n_a, n_d, 2, m)
        lowv = np.where(np.isfinite(low), low, 0.0)
        score = np.max(np.where(wmask, (c_ub - lowv) / scale, -np.inf), axis=(2, 3))
        parent = np.max(np.where(wmask, (a_ub - lowv) / scale, -np.inf), axis=1)
        best = np.argmin(score, axis=1)
        gain = parent - score[np.arange(n_a), best]
        rel_w = (a_hi - a_lo)[:, trial] / scale0[trial]
        widest = np.argmax(rel_w, axis=1)
        choice = np.where(gain > 1e-12 * np.maximum(np.abs(parent), 1.0), best, widest)
        if full_round:
            counts = np.bincount(choice, minlength=n_d)
            useful = counts >= max(1, int(0.01 * n_a))
            if not np.any(useful):
                useful[np.argmax(counts)] = True
        idx = np.arange(n_a)
        new_lo = c_lo[idx, choice].reshape(-1, dim)
        new_hi = c_hi[idx, choice].reshape(-1, dim)
        new_ub = c_ub[idx, choice].reshape(-1, m)
        new_ex = c_ex.reshape(n_a, n_d, 2)[idx, choice].reshape(-1)
        lo = np.concatenate([lo[rest], new_lo[~new_ex]])
        hi = np.concatenate([hi[rest], new_hi[~new_ex]])
        ub = np.concatenate([ub[rest], new_ub[~new_ex]])
    if len(lo):
        retired = np.maximum(retired, ub.max(axis=0))
    if sampled is None:
        sampled = np.full(m, -np.inf)
        argmax = np.full((m, dim), np.nan)
    certified = np.maximum(retired, sampled)  # an empty cover: the set has no box left
    return BnBResult(certified, sampled, argmax, evaluated, converged)


# ==================================================================================== the set


def fkey(problem) -> tuple:
    """Cache key of the compiled kernels: the functions they trace, not the problem object,
    so that a problem copied with another claimed ``L`` (``problem.replace(lipschitz=...)``)
    reuses them. The caches keep the problem alive, so the ids stay unique."""
    return (id(problem.plant), id(problem.controller), id(problem.lyapunov), problem.n,
            problem.q)


def memo(cache: dict, key, build: Callable, keep=None):
    """``cache[key]``, made by ``build()`` the first time. ``keep``: the objects whose ids are
    in ``key``, held by the cache so that the ids stay unique while the entry lives."""
    if key not in cache:
        cache[key] = (keep, build())
    return cache[key][1]


_SCALAR_CACHE: dict = {}


def _interval_scalar_fn(fn, x) -> Interval:
    """Natural inclusion of a scalar function at a float or an interval (jitted, cached)."""
    inc = memo(_SCALAR_CACHE, id(fn), lambda: jax.jit(natural_inclusion(
        lambda s: jnp.asarray(fn(s), jnp.float64))), keep=fn)
    return inc(x if isinstance(x, Interval) else Interval(jnp.float64(x)))


_D_CACHE: dict = {}


def certified_d(reference) -> float:
    """``d >= max ||[xd; v]||`` over the reference box (A3), by interval evaluation."""
    def build():
        lo_, hi_ = (np.asarray(b, np.float64) for b in reference.bounds)
        return iv.norm_up_f(np.maximum(np.abs(lo_), np.abs(hi_)))

    return memo(_D_CACHE, id(reference), build, keep=reference)


def xt_half_widths(lyapunov, R: float) -> np.ndarray:
    """Half-widths of a box containing the sublevel set ``{V(xt) <= alpha2(R)}``.

    Quadratic ``V = xt^T P xt``: exactly ``sqrt(alpha2(R) (P^-1)_jj)`` (padded by 1e-9
    relative for the inversion). Otherwise the ball ``||xt|| <= mu(R)`` of eqn:S0_bound.
    """
    a2 = float(_interval_scalar_fn(lyapunov.alpha2, R).upper)
    if lyapunov.P is not None:
        Pinv = np.linalg.inv(np.asarray(lyapunov.P, np.float64))
        return np.sqrt(np.maximum(a2 * np.diag(Pinv), 0.0)) * (1 + 1e-9) + 1e-300
    mu = float(_interval_scalar_fn(lyapunov.mu, R).upper)
    return None if not np.isfinite(mu) else np.full(1, mu * (1 + 1e-9))


@dataclass(frozen=True)
class CoveredSet:
    """``S(R) = {V(xt) <= alpha2(R)} x W``, with the box that holds it (eqn:Sdef).

    ``W`` is the ball ``||[xd; v]|| <= d`` (``kind="ball"``) or the reference box (``"box"``).
    """

    R: float
    kind: str
    n: int
    q: int
    alpha2_R: float  # upper end of alpha2(R)
    d: float
    lo: np.ndarray  # bounding box of S(R) in xi
    hi: np.ndarray

    def describe(self) -> str:
        w = (f"||[xd; v]|| <= d = {self.d:.6g}" if self.kind == "ball"
             else "[xd; v] in the reference's bounds box")
        return f"S(R) = {{V(xt) <= alpha2(R) = {self.alpha2_R:.6g}}} x {{{w}}} at R = {self.R:.6g}"

    def to_dict(self) -> dict:
        return {"R": self.R, "reference_set": self.kind, "alpha2_R": self.alpha2_R,
                "d": self.d, "box_lo": self.lo.tolist(), "box_hi": self.hi.tolist(),
                "description": self.describe()}


def covered_set(problem, reference, R: float, reference_set: str = "ball") -> CoveredSet:
    """The set ``S(R)`` of eqn:Sdef for a problem and reference, with its bounding box."""
    if reference_set not in REFERENCE_SETS:
        raise InputError("reference_set", f"one of {REFERENCE_SETS}", reference_set)
    R = float(R)
    if not (np.isfinite(R) and R >= 0):
        raise InputError("R", "a finite number >= 0", R)
    n, q = problem.n, problem.q
    lyap = problem.lyapunov
    a2 = float(_interval_scalar_fn(lyap.alpha2, R).upper)
    hw = xt_half_widths(lyap, R)
    hw = np.broadcast_to(hw, (n,)).astype(np.float64)
    d = certified_d(reference)
    r_lo, r_hi = (np.asarray(b, np.float64) for b in reference.bounds)
    if reference_set == "ball":
        w_lo, w_hi = np.full(n + q, -d), np.full(n + q, d)
    else:
        w_lo, w_hi = r_lo, r_hi
    lo_ = np.concatenate([-hw, w_lo])
    hi_ = np.concatenate([hw, w_hi])
    return CoveredSet(R, reference_set, n, q, a2, d, lo_, hi_)


def set_params(cover: CoveredSet) -> jnp.ndarray:
    """The numbers that pin ``S(R)`` down for the jitted kernels: ``[alpha2(R), d^2, W box]``."""
    d2 = iv.mul_up_f(cover.d, cover.d)
    n = cover.n
    return jnp.asarray(np.concatenate([[cover.alpha2_R, d2], cover.lo[n:], cover.hi[n:]]))


def _membership(problem, kind: str):
    """(interval exclusion test, point membership test) for ``S(R)``, given ``set_params``.

    The exclusion test is sound: it says "outside" only when the interval lower bound of
    ``V(xt)`` exceeds ``alpha2(R)`` (or that of ``||[xd; v]||^2`` exceeds ``d^2``). The point
    test keeps a relative margin of 1e-12 so that a point it accepts is in the set.
    """
    n = problem.n
    nw = problem.n + problem.q
    V_I = natural_inclusion(problem.lyapunov.V)
    ball = kind == "ball"

    dV_I = natural_inclusion(jax.grad(problem.lyapunov.V))

    def V_lower(xt: Interval):
        """max(natural, centred form V(c) + grad V(box) . (box - c)) lower ends."""
        c = xt.midpoint()
        centred = iv.add(V_I(Interval(c)), iv.reduce_sum(iv.mul(dV_I(xt), iv.sub(xt, Interval(c))),
                                                         (0,)))
        return jnp.maximum(V_I(xt).lower, centred.lower)

    def excluded(box: Interval, params):
        a2, d2 = params[0], params[1]
        out = V_lower(box[:n]) > a2
        if ball:
            out = out | (iv.norm2_squared(box[n:], axis=0).lower > d2)
        return out

    def inside(xi, params):
        a2, d2 = params[0], params[1]
        w_lo, w_hi = params[2:2 + nw], params[2 + nw:2 + 2 * nw]
        ok = problem.lyapunov.V(xi[:n]) <= a2 * (1 - 1e-12)
        if ball:
            ok = ok & (jnp.sum(xi[n:] ** 2) <= d2 * (1 - 1e-12))
        else:
            ok = ok & jnp.all(xi[n:] >= w_lo) & jnp.all(xi[n:] <= w_hi)
        return ok

    return excluded, inside


_INSIDE_CACHE: dict = {}


def inside_fn(problem, cover: CoveredSet) -> Callable:
    """A jitted batched membership test of ``S(R)``: ``points (B, 2n+q) -> bool (B,)``."""
    fn = memo(_INSIDE_CACHE, (fkey(problem), cover.kind), lambda: jax.jit(jax.vmap(
        _membership(problem, cover.kind)[1], in_axes=(0, None))), keep=problem)
    params = set_params(cover)
    return lambda pts: fn(jnp.asarray(pts, jnp.float64).reshape(-1, cover.lo.shape[0]), params)


# ============================================================================== sampling S(R)

_V_CACHE: dict = {}


def _batched_V(V) -> Callable:
    """``jit(vmap(V))``, one per function (a fresh ``jit`` per call would retrace and
    recompile it every time)."""
    return memo(_V_CACHE, id(V), lambda: jax.jit(jax.vmap(V)), keep=V)



def sample_set(problem, cover: CoveredSet, n_points: int, seed: int = 0) -> np.ndarray:
    """Points of ``S(R)``: uniform (rejection from the bounding box), on the boundary
    ``V = alpha2(R)`` (radial bisection, just inside), at the extreme points of the
    ellipsoid along each axis, and at the corners of the reference box (inside ``W``)."""
    rng = np.random.default_rng(seed)
    n = problem.n
    inside_b = inside_fn(problem, cover)
    V_b = _batched_V(problem.lyapunov.V)
    dim = len(cover.lo)
    pts = []
    got = 0
    tries = 0
    while got < n_points and tries < 50:
        cand = rng.uniform(cover.lo, cover.hi, size=(max(2 * n_points, 64), dim))
        ok = np.asarray(inside_b(jnp.asarray(cand)))
        pts.append(cand[ok])
        got += int(ok.sum())
        tries += 1
    uniform = np.concatenate(pts)[:n_points] if pts else np.zeros((0, dim))
    out = [uniform]
    if len(uniform) and cover.R > 0:
        # boundary: scale xt radially onto V = alpha2(R) (V increases along rays for a
        # Lyapunov function with alpha1 <= V <= alpha2), by bisection on the factor
        xt = uniform[:, :n]
        lo_s = np.zeros(len(xt))
        hi_s = np.full(len(xt), 1.0)
        # grow hi until outside
        for _ in range(60):
            v = np.asarray(V_b(jnp.asarray(xt * hi_s[:, None])))
            grow = v <= cover.alpha2_R
            if not np.any(grow):
                break
            hi_s = np.where(grow, hi_s * 2, hi_s)
        for _ in range(60):
            mid = 0.5 * (lo_s + hi_s)
            v = np.asarray(V_b(jnp.asarray(xt * mid[:, None])))
            inside_m = v <= cover.alpha2_R * (1 - 1e-12)
            lo_s = np.where(inside_m, mid, lo_s)
            hi_s = np.where(inside_m, hi_s, mid)
        boundary = uniform.copy()
        boundary[:, :n] = xt * lo_s[:, None]
        out.append(boundary)
    # extreme points of a quadratic ellipsoid along each axis, and reference-box corners
    lyap = problem.lyapunov
    extremes = []
    if lyap.P is not None and cover.R > 0:
        Pinv = np.linalg.inv(np.asarray(lyap.P, np.float64))
        for j in range(n):
            vec = Pinv[:, j] * math.sqrt(cover.alpha2_R / Pinv[j, j]) * (1 - 1e-9)
            extremes += [vec, -vec]
    else:
        extremes = [np.zeros(n)]
    extremes.append(np.zeros(n))
    w_lo, w_hi = cover.lo[n:], cover.hi[n:]
    if cover.kind == "ball":
        ref_lo, ref_hi = w_lo, w_hi  # corners of the ball's box are outside; use the axes
        w_pts = [np.zeros(len(w_lo))]
        for j in range(len(w_lo)):
            for s in (-1, 1):
                e = np.zeros(len(w_lo))
                e[j] = s * cover.d * (1 - 1e-9)
                w_pts.append(e)
        del ref_lo, ref_hi
    else:
        w_pts = []
    corners = np.array(np.meshgrid(*[[a, b] for a, b in zip(w_lo, w_hi)],
                                   indexing="ij")).reshape(len(w_lo), -1).T
    w_pts += list(corners)
    combo = np.array([np.concatenate([x, w]) for x in extremes for w in w_pts])
    ok = np.asarray(inside_b(jnp.asarray(combo)))
    out.append(combo[ok])
    # the same extreme xt with random admissible w
    if len(uniform):
        k = min(len(uniform), 256)
        rnd = np.array([np.concatenate([x, uniform[i, n:]]) for x in extremes for i in range(k)])
        ok = np.asarray(inside_b(jnp.asarray(rnd)))
        out.append(rnd[ok])
    return np.concatenate(out)


# ============================================================================ L(R) bracket


def _controller_jac_fn(problem):
    """``(x, zeta) -> d/dzeta f(x, gamma(zeta))``, shape ``(n, 2n+q)``."""

    def F(x, zeta):
        return problem.plant(x, problem.controller(zeta))

    return jax.jacfwd(F, argnums=1)




_KERNEL_CACHE: dict = {}


def _lip_kernels(problem, kind: str):
    """Jitted box and point kernels of the L(R) branch and bound, ``(lo, hi, params)`` and
    ``(points, params)``. One compile per problem serves both set kinds: the kind is a traced
    flag that selects between the two membership tests (the Jacobian enclosure, most of the
    kernel's tracing and compile time, is the same for both)."""
    if kind not in REFERENCE_SETS:
        raise InputError("reference_set", f"one of {REFERENCE_SETS}", kind)
    def build():
        n = problem.n
        dxi = 2 * n + problem.q
        jac = _controller_jac_fn(problem)
        jac_I = natural_inclusion(jac)
        ex_ball, in_ball = _membership(problem, "ball")
        ex_box, in_box = _membership(problem, "box")

        def box_ub(lo_, hi_, params, ball):
            box = Interval(lo_, hi_)
            zeta, x = box[:dxi], box[dxi:]
            J = jac_I(x, zeta)
            col = iv.norm2(J, axis=0)
            sub = box[:dxi]
            return col.upper, jnp.where(ball, ex_ball(sub, params), ex_box(sub, params))

        def point_val(p, params, ball):
            zeta = p[:dxi]
            x = zeta[:n] + zeta[n:2 * n]
            J = jac(x, zeta)
            ok = jnp.where(ball, in_ball(zeta, params), in_box(zeta, params))
            return jnp.sqrt(jnp.sum(J**2, axis=0)), ok

        return (jax.jit(jax.vmap(box_ub, in_axes=(0, 0, None, None))),
                jax.jit(jax.vmap(point_val, in_axes=(0, None, None))))

    box_k, point_k = memo(_KERNEL_CACHE, fkey(problem), build, keep=problem)
    ball = jnp.asarray(kind == "ball")
    return (lambda lo_, hi_, params: box_k(lo_, hi_, params, ball),
            lambda p, params: point_k(p, params, ball))


def x_box(problem, cover: CoveredSet):
    """A box containing ``X(R) = {xt + xd : xi in S(R)}``."""
    n = problem.n
    lo_ = np.nextafter(cover.lo[:n] + cover.lo[n:2 * n], -np.inf)
    hi_ = np.nextafter(cover.hi[:n] + cover.hi[n:2 * n], np.inf)
    return lo_, hi_


@dataclass(frozen=True)
class LipschitzBracket:
    """``L_sampled <= (any valid L) `` and ``L_certified >= (a valid L)`` on ``cover``."""

    R: float
    cover: CoveredSet
    sampled: np.ndarray
    certified: np.ndarray
    argmax: np.ndarray  # (2n+q, 2n+q): the point where each sampled component was attained
    boxes: int
    converged: bool
    samples: np.ndarray | None = None  # the points of S(R) drawn (for the pair search)


def lipschitz_bracket(problem, reference, R: float, *, reference_set: str = "ball",
                      rtol: float = 1e-2, n_samples: int = 2000, seed: int = 0,
                      max_boxes: int = 400_000) -> LipschitzBracket:
    """Sampled lower and certified upper bounds of the minimal ``L(R)`` of eqn:lip_gamma.

    **Arguments:** ``R``: the radius (``S(R)`` of eqn:Sdef); ``reference_set``: ``"ball"``
    (the paper's ``||[xd; v]|| <= d``) or ``"box"`` (the reference's bounds box);
    ``rtol``: relative tolerance of the branch and bound.

    **Returns:** :class:`LipschitzBracket` with vectors of length ``2n + q``.
    """
    cover = covered_set(problem, reference, R, reference_set)
    dxi = problem.xi_dim
    xlo, xhi = x_box(problem, cover)
    box_k, point_k = _lip_kernels(problem, cover.kind)
    params = set_params(cover)

    def box_ub(lo_, hi_):
        return box_k(lo_, hi_, params)

    def point_val(p):
        return point_k(p, params)

    drawn = sample_set(problem, cover, n_samples, seed)
    project = _projector(problem, cover)
    lo_all = np.concatenate([cover.lo, xlo])
    hi_all = np.concatenate([cover.hi, xhi])

    def run(points, budget):
        # the point kernel reads x from zeta; pad samples with an (unused) x part
        pts = np.concatenate([points, np.zeros((len(points), problem.n))], axis=1)
        return branch_and_bound(box_ub, point_val, lo_all, hi_all, rtol=rtol, atol=1e-12,
                                max_boxes=budget, extra_points=pts, project=project)

    res = run(drawn, 1)  # the whole bounding box against the samples
    if not res.converged:
        drawn = np.concatenate([drawn, _ascend(problem, cover, drawn, project)])
        res = run(drawn, max_boxes)
    return LipschitzBracket(float(R), cover, res.sampled, res.certified,
                            res.argmax[:, :dxi], res.boxes, res.converged, drawn)


_ASCENT_CACHE: dict = {}


def _ascend(problem, cover: CoveredSet, points: np.ndarray, project, n_start: int = 6,
            iterations: int = 60) -> np.ndarray:
    """Projected gradient ascent of each column norm ``||d_j F_x(xi)||`` (``x`` coupled to
    ``xi``) from the best sampled points: better sampled lower bounds where the maximizer is
    a corner of ``S(R)`` that random points miss. Returns the final points (all in ``S(R)``
    by the membership test; points that leave it are not moved)."""
    n = problem.n
    dxi = problem.xi_dim
    if len(points) == 0:
        return np.zeros((0, dxi))
    def build():
        jac = _controller_jac_fn(problem)

        def colnorms(z):
            x = z[:n] + z[n:2 * n]
            return jnp.sqrt(jnp.sum(jac(x, z) ** 2, axis=0) + 1e-300)

        def weighted(z, w):
            return jnp.sum(w * colnorms(z))

        return jax.jit(jax.vmap(colnorms)), jax.jit(jax.vmap(jax.grad(weighted)))

    val_fn, grad_fn = memo(_ASCENT_CACHE, fkey(problem), build, keep=problem)
    inside = inside_fn(problem, cover)
    vals = np.asarray(val_fn(jnp.asarray(points)))
    m = vals.shape[1]
    starts, weights = [], []
    for j in range(m):
        best = np.argsort(-vals[:, j])[:n_start]
        starts.append(points[best])
        w = np.zeros((len(best), m))
        w[:, j] = 1.0
        weights.append(w)
    P = np.concatenate(starts)
    W = np.concatenate(weights)
    cur = np.sum(np.asarray(val_fn(jnp.asarray(P))) * W, axis=1)
    scale = np.maximum(cover.hi - cover.lo, 1e-12)
    step = 0.05
    pad = np.zeros((len(P), n))
    for _ in range(iterations):
        g = np.asarray(grad_fn(jnp.asarray(P), jnp.asarray(W)))
        g = g * scale
        norm = np.linalg.norm(g, axis=1, keepdims=True)
        d = np.where(norm > 0, g / np.maximum(norm, 1e-300), 0.0) * scale
        cand = P + step * d
        cand = np.asarray(project(np.concatenate([cand, pad], axis=1)))[:, :dxi]
        ok = np.asarray(inside(cand)) & np.all(np.isfinite(cand), axis=1)
        new = np.sum(np.asarray(val_fn(jnp.asarray(cand))) * W, axis=1)
        better = ok & (new > cur)
        P = np.where(better[:, None], cand, P)
        cur = np.where(better, new, cur)
        if not np.any(better):
            step *= 0.5
            if step < 1e-6:
                break
    return P


_PROJ_CACHE: dict = {}


def _projector(problem, cover: CoveredSet):
    """Points ``(B, D)`` -> the same with ``xi`` pulled into ``S(R)``: ``xt`` scaled by
    ``sqrt(alpha2(R) / V(xt))`` where ``V > alpha2(R)`` (onto the boundary for a quadratic
    ``V``), ``[xd; v]`` scaled into the ball or clipped into the box, both just inside. The
    membership test still decides whether a projected point counts."""
    n = problem.n
    dxi = problem.xi_dim
    def build():
        ball = cover.kind == "ball"
        nw = problem.n + problem.q

        def proj(p, params):
            a2, d2 = params[0], params[1]
            w_lo, w_hi = params[2:2 + nw], params[2 + nw:2 + 2 * nw]
            xt, w = p[:n], p[n:dxi]
            V = problem.lyapunov.V(xt)
            s = jnp.where(V > a2, jnp.sqrt(a2 / jnp.maximum(V, 1e-300)) * (1 - 1e-9), 1.0)
            if ball:
                nw2 = jnp.sum(w**2)
                t = jnp.where(nw2 > d2, jnp.sqrt(d2 / jnp.maximum(nw2, 1e-300)) * (1 - 1e-9),
                              1.0)
                w = w * t
            else:
                w = jnp.clip(w, w_lo, w_hi)
            return jnp.concatenate([xt * s, w, p[dxi:]])

        return jax.jit(jax.vmap(proj, in_axes=(0, None)))

    fn = memo(_PROJ_CACHE, (fkey(problem), cover.kind), build, keep=problem)
    params = set_params(cover)
    return lambda pts: fn(jnp.asarray(pts, jnp.float64), params)


_PAIR_CACHE: dict = {}


def _lip_sides(problem):
    """``(xi, xi2, L) -> (lhs, rhs)`` of eqn:lip_gamma: ``||f(x, gamma(xi2)) - f(x, gamma(xi))||``
    with ``x = xt + xd`` of ``xi``, and ``L^T |xi2 - xi|``."""
    n = problem.n

    def sides(xi, xi2, L):
        x = xi[:n] + xi[n:2 * n]
        lhs = jnp.linalg.norm(problem.plant(x, problem.controller(xi2))
                              - problem.plant(x, problem.controller(xi)))
        return lhs, jnp.sum(L * jnp.abs(xi2 - xi))

    return sides


def pair_search(problem, bracket: LipschitzBracket, claimed, n_pairs: int = 20_000,
                seed: int = 0) -> dict | None:
    """Random pairs ``(xi, xi')`` of sampled points of ``S(R)``: the pair with the largest
    ``||f(x, gamma(xi')) - f(x, gamma(xi))|| / L^T |xi' - xi|`` if it exceeds 1, else None."""
    pts = bracket.samples
    if pts is None or len(pts) < 2:
        return None
    key = fkey(problem)
    if key not in _PAIR_CACHE:
        sides = _lip_sides(problem)

        def ratio(a, b, L):
            lhs, rhs = sides(a, b, L)
            return lhs / jnp.maximum(rhs, 1e-300)

        _PAIR_CACHE[key] = (problem, jax.jit(jax.vmap(ratio, in_axes=(0, 0, None))))
    fn = _PAIR_CACHE[key][1]
    rng = np.random.default_rng(seed)
    i = rng.integers(0, len(pts), n_pairs)
    j = rng.integers(0, len(pts), n_pairs)
    # half of the pairs differ in one coordinate only (the component-wise structure of L)
    b = pts[j].copy()
    single = rng.random(n_pairs) < 0.5
    coord = rng.integers(0, pts.shape[1], n_pairs)
    b[single] = pts[i][single]
    b[single, coord[single]] = pts[j][single, coord[single]]
    r = np.asarray(fn(jnp.asarray(pts[i]), jnp.asarray(b), jnp.asarray(claimed)))
    ok = np.asarray(inside_fn(problem, bracket.cover)(b))  # mixed coordinates may leave S(R)
    r = np.where(np.isfinite(r) & np.any(pts[i] != b, axis=1) & ok, r, 0.0)
    k = int(np.argmax(r))
    if not r[k] > 1.0 + 1e-9:
        return None
    pair = {"R": bracket.cover.R, "reference_set": bracket.cover.kind, "component": None,
            "xi": pts[i][k].tolist(), "xi_e": b[k].tolist()}
    lhs, rhs = lipschitz_gap(problem, pair)
    if not (lhs > rhs * (1 + 1e-9) and certified_violation(problem, pair)):
        return None
    pair.update({"lhs": lhs, "rhs": rhs})
    return pair


# ==================================================================== counterexamples, verdict


_GAP_CACHE: dict = {}


def _gap_fn(problem):
    """Jitted ``(xi, xi2, L) -> (lhs, rhs, lhs_lower, rhs_upper)`` of eqn:lip_gamma, the last
    two from outward-rounded intervals (the points and ``L`` as point intervals)."""
    key = fkey(problem)
    if key not in _GAP_CACHE:
        sides = _lip_sides(problem)
        sides_I = natural_inclusion(sides)

        def both(xi, xi2, L):
            lhs, rhs = sides(xi, xi2, L)
            lhs_I, rhs_I = sides_I(Interval(xi), Interval(xi2), Interval(L))
            return lhs, rhs, lhs_I.lower, rhs_I.upper

        _GAP_CACHE[key] = (problem, jax.jit(both))
    return _GAP_CACHE[key][1]


def lipschitz_gap(problem, pair) -> tuple[float, float]:
    """For a pair ``(xi, xi + e)``: ``(lhs, rhs)`` of eqn:lip_gamma at ``R`` (``pair`` dict).

    ``lhs = ||f(x, gamma(xi + e)) - f(x, gamma(xi))||`` with ``x = xt + xd`` of ``xi``, and
    ``rhs = L(R)^T |e|`` with the problem's claimed ``L``, in float64.
    """
    out = _gap_eval(problem, pair)
    return out[0], out[1]


def _gap_eval(problem, pair):
    L = np.asarray(problem.lipschitz(jnp.asarray(pair["R"], jnp.float64)), np.float64)
    res = _gap_fn(problem)(jnp.asarray(pair["xi"], jnp.float64),
                           jnp.asarray(pair["xi_e"], jnp.float64), jnp.asarray(L))
    return tuple(float(v) for v in res)


def certified_violation(problem, pair) -> bool:
    """Whether the interval lower bound of ``lhs`` exceeds the upper bound of ``rhs``: the
    pair breaks eqn:lip_gamma beyond any rounding of its evaluation."""
    _, _, lhs_lo, rhs_hi = _gap_eval(problem, pair)
    return bool(lhs_lo > rhs_hi)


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
