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

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from jax.extend import core as jcore

from etverify._cache import problem_kernel
from etverify._config import interval_jit, require_x64
from etverify._stored_kernels import content_key
from etverify.bounds import interval as iv
from etverify.bounds._bnb import CHUNK, REFERENCE_SETS, _run_chunked, branch_and_bound
from etverify.bounds._interpreter import natural_inclusion
from etverify.bounds._interval_ops import Interval
from etverify.bounds._jaxpr import call_body
from etverify.bounds._sets import (
    CoveredSet,
    _batched_V,
    _membership,
    call_batched,
    covered_set,
    inside_fn,
    sample_set,
    sample_trajectory,
    set_params,
)
from etverify.bounds._tight_jvp import tight_jvp
from etverify.errors import InputError

# ============================================================================ L(R) bracket


def _controller_jac_fn(problem):
    """``(x, zeta) -> d/dzeta f(x, gamma(zeta))``, shape ``(n, 2n+q)``; ``tanh`` and
    ``logistic`` differentiated in the square form that intervals enclose tightly
    (:mod:`etverify.bounds._tight_jvp`)."""

    def F(x, zeta):
        return problem.plant(x, problem.controller(zeta))

    return jax.jacfwd(tight_jvp(F), argnums=1)




def _lip_kernels(problem, kind: str):
    """Jitted box and point kernels of the L(R) branch and bound, ``(lo, hi, params)`` and
    ``(points, params)``. One compile per problem (and ``params`` shape) serves every set
    kind: the kind is a traced index that selects the membership tests (the Jacobian
    enclosure, most of the kernel's tracing and compile time, is the same for all)."""
    if kind not in REFERENCE_SETS:
        raise InputError("reference_set", f"one of {REFERENCE_SETS}", kind)

    def build():
        n = problem.n
        dxi = 2 * n + problem.q
        jac = _controller_jac_fn(problem)
        jac_I = natural_inclusion(jac)
        ex_v, _ = _membership(problem, "box")  # the V test; "box" adds nothing to it
        points = [_membership(problem, k)[1] for k in REFERENCE_SETS]

        def box_ub(lo_, hi_, params, which):
            box = Interval(lo_, hi_)
            zeta, x = box[:dxi], box[dxi:]
            J = jac_I(x, zeta)
            col = iv.norm2(J, axis=0)
            sub = box[:dxi]
            out = ex_v(sub, params)
            out_w = iv.norm2_squared(sub[n:], axis=0).lower > params[1]
            is_ball = which == REFERENCE_SETS.index("ball")
            return col.upper, out | (is_ball & out_w)

        def point_val(p, params, which):
            zeta = p[:dxi]
            x = zeta[:n] + zeta[n:2 * n]
            J = jac(x, zeta)
            ok = jnp.stack([t(zeta, params) for t in points])
            return jnp.sqrt(jnp.sum(J**2, axis=0)), ok[which]

        return (interval_jit(jax.vmap(box_ub, in_axes=(0, 0, None, None)),
                             keep=content_key("lipschitz box", problem)),
                jax.jit(jax.vmap(point_val, in_axes=(0, None, None))))

    box_k, point_k = problem_kernel("lipschitz", problem, build=build)
    which = jnp.asarray(REFERENCE_SETS.index(kind))
    return (lambda lo_, hi_, params: box_k(lo_, hi_, params, which),
            lambda p, params: point_k(p, params, which))


def _dependent_outputs(jaxpr, dep_in: list[bool]) -> list[bool]:
    """Per output of ``jaxpr``, whether it may depend on the inputs flagged in ``dep_in``: an
    equation's outputs depend on its inputs whenever one input does, except a call's
    (:func:`etverify.bounds._jaxpr.call_body`), whose body is followed."""
    dep = {v for v, d in zip(jaxpr.invars, dep_in) if d}

    def dependent(v) -> bool:
        return not isinstance(v, jcore.Literal) and v in dep

    for eqn in jaxpr.eqns:
        ins = [dependent(v) for v in eqn.invars]
        if not any(ins):
            continue
        body = call_body(eqn)
        outs = _dependent_outputs(body[0], ins) if body is not None else [True] * len(
            eqn.outvars)
        dep.update(v for v, d in zip(eqn.outvars, outs) if d)
    return [dependent(v) for v in jaxpr.outvars]


def _depends_on(fn, args, argnum: int) -> bool:
    """Whether an output of ``fn(*args)`` may depend on ``args[argnum]``: forward data flow
    over its jaxpr and its calls' bodies (:func:`_dependent_outputs`; conservative: False only
    where no path exists)."""
    closed = jax.make_jaxpr(fn)(*args)
    flat = [len(jax.tree.leaves(a)) for a in args]
    start = sum(flat[:argnum])
    n_in = len(closed.jaxpr.invars)
    return any(_dependent_outputs(closed.jaxpr,
                                  [start <= k < start + flat[argnum] for k in range(n_in)]))


def lipschitz_jumps(problem) -> tuple[str, ...]:
    """Where ``zeta -> f(x, gamma(zeta))`` may jump (:func:`etverify.bounds._jumps.jump_sites`):
    where it can, a sup of its Jacobian bounds no difference (eqn:lip_gamma needs the mean
    value theorem), so the certified ``L`` is infinite there."""
    from etverify.bounds._jumps import jump_sites

    def F(x, zeta):
        return problem.plant(x, problem.controller(zeta))

    return problem_kernel("lipschitz_jumps", problem, build=lambda: jump_sites(
        F, (jnp.zeros(problem.n), jnp.zeros(problem.xi_dim)), 1))


def _jacobian_uses_x(problem) -> bool:
    """Whether ``d/dzeta f(x, gamma(zeta))`` depends on ``x`` (False for a plant affine in
    ``u`` with a constant input matrix: the spring, the flexible joint in its coordinates)."""
    return problem_kernel("jacobian_uses_x", problem, build=lambda: _depends_on(
        _controller_jac_fn(problem), (jnp.zeros(problem.n), jnp.zeros(problem.xi_dim)), 0))


def x_box(problem, cover: CoveredSet):
    """A box containing ``X(R) = {xt + xd : xi in S(R)}``; a point (its centre) when the
    Jacobian does not depend on ``x`` (:func:`_jacobian_uses_x`), so that the branch and bound
    does not split those coordinates for nothing."""
    n = problem.n
    lo_ = np.nextafter(cover.lo[:n] + cover.lo[n:2 * n], -np.inf)
    hi_ = np.nextafter(cover.hi[:n] + cover.hi[n:2 * n], np.inf)
    if not _jacobian_uses_x(problem):
        mid = 0.5 * lo_ + 0.5 * hi_
        return mid, mid.copy()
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
    # the trajectory set: the samples' and maximisers' reference times (their [xd; v] are the
    # reference's true states there), and the sampled values over the enclosure's bounding
    # box (the branch and bound's points, mostly off the orbit: evidence about the
    # enclosure, never a counterexample)
    sample_times: np.ndarray | None = None
    argmax_times: np.ndarray | None = None
    enclosure_sampled: np.ndarray | None = None
    stopped_by: str = ""  # why the last refinement stopped (BnBResult.stopped_by), and its cap
    max_boxes: int = 0


def lipschitz_bracket(problem, reference, R: float, *, reference_set="ball",
                      rtol: float = 1e-2, n_samples: int = 2000, seed: int = 0,
                      max_boxes: int = 400_000, targets=None,
                      weights=None) -> LipschitzBracket:
    """Sampled lower and certified upper bounds of the minimal ``L(R)`` of eqn:lip_gamma.

    **Arguments:** ``R``: the radius (``S(R)`` of eqn:Sdef); ``reference_set``: a
    :class:`~etverify.bounds._refset.ReferenceSet` or ``"trajectory"`` (what the reference
    visits), ``"ball"`` (the paper's ``||[xd; v]|| <= d``), ``"box"`` (the reference's
    bounds box); ``rtol``: relative tolerance of the branch and bound. ``targets``,
    ``weights``: a claim to decide instead of a bracket to tighten
    (:func:`~etverify.bounds._bnb.branch_and_bound`): boxes retire once below ``targets``, and
    only the components with weight 1 drive the refinement (all 0: the samples and one
    enclosure of the whole set only). A bracket (no ``targets``) stops early, not converged,
    once the rate at which it closes says ``rtol`` is out of reach within ``max_boxes``
    (:func:`~etverify.bounds._bnb._stalled`).

    **Returns:** :class:`LipschitzBracket` with vectors of length ``2n + q``.
    """
    require_x64()
    cover = covered_set(problem, reference, R, reference_set)
    dxi = problem.xi_dim
    xlo, xhi = x_box(problem, cover)
    box_k, point_k = _lip_kernels(problem, cover.kind)
    params = set_params(cover)

    def box_ub(lo_, hi_):
        return box_k(lo_, hi_, params)

    def point_val(p):
        return point_k(p, params)

    traj = cover.kind == "trajectory"
    if traj:
        drawn, times = sample_trajectory(problem, cover, n_samples, seed)
    else:
        drawn, times = sample_set(problem, cover, n_samples, seed), None
    project = _projector(problem, cover)
    lo_all = np.concatenate([cover.lo, xlo])
    hi_all = np.concatenate([cover.hi, xhi])

    def run(points, budget):
        # the point kernel reads x from zeta; pad samples with an (unused) x part
        pts = np.concatenate([points, np.zeros((len(points), problem.n))], axis=1)
        return branch_and_bound(box_ub, point_val, lo_all, hi_all, rtol=rtol, atol=1e-12,
                                max_boxes=budget, extra_points=pts, project=project,
                                targets=targets, weights=weights,
                                stop_stalled=targets is None)

    if lipschitz_jumps(problem):  # no Jacobian bound: the samples alone (no box kernel)
        sampled, best, best_t = _best_points(problem, cover, drawn, times)
        return LipschitzBracket(float(R), cover, sampled, np.full(dxi, np.inf),
                                best, 0, False, drawn, times, best_t)
    res = run(drawn, 1)  # the whole bounding box against the samples
    if not res.converged and (weights is None or np.any(np.asarray(weights) > 0)):
        if traj:
            climbed, c_times = _climb_trajectory(problem, cover, drawn, times)
            drawn, times = np.concatenate([drawn, climbed]), np.concatenate([times, c_times])
        else:
            drawn = np.concatenate([drawn, _ascend(problem, cover, drawn, project)])
        res = run(drawn, max_boxes)
    if traj:  # the sampled bound from true states only
        sampled, best, best_t = _best_points(problem, cover, drawn, times)
        return LipschitzBracket(float(R), cover, sampled, res.certified, best, res.boxes,
                                res.converged, drawn, times, best_t, res.sampled)
    return LipschitzBracket(float(R), cover, res.sampled, res.certified,
                            res.argmax[:, :dxi], res.boxes, res.converged, drawn)


def _column_norms(problem, cover: CoveredSet, pts: np.ndarray) -> np.ndarray:
    """``||d_j F_x(xi)||`` at points ``(B, 2n+q)`` (``x = xt + xd``), ``-inf`` at points the
    membership test refuses or where a value is not finite; ``(B, 2n+q)``."""
    _, point_k = _lip_kernels(problem, cover.kind)
    params = set_params(cover)
    pts = np.asarray(pts, np.float64)
    if len(pts) == 0:
        return np.zeros((0, problem.xi_dim))
    padded = np.concatenate([pts, np.zeros((len(pts), problem.n))], axis=1)
    vals, ok = _run_chunked(lambda a: point_k(a, params), [padded], CHUNK)
    return np.where(ok[:, None] & np.isfinite(vals), vals, -np.inf)


def _best_points(problem, cover: CoveredSet, pts, times):
    """``(sampled, argmax, argmax_times)``: the largest value of each column norm over
    ``pts`` and where it was attained (``argmax_times`` None when ``times`` is)."""
    vals = _column_norms(problem, cover, pts)
    m = problem.xi_dim
    if len(vals) == 0:
        return np.full(m, -np.inf), np.full((m, m), np.nan), None
    best = np.argmax(vals, axis=0)
    sampled = vals[best, np.arange(m)]
    return sampled, pts[best], None if times is None else np.asarray(times)[best]


def _climb_trajectory(problem, cover: CoveredSet, pts: np.ndarray, times: np.ndarray,
                      n_start: int = 4, rounds: int = 80) -> tuple[np.ndarray, np.ndarray]:
    """A pattern search of each column norm over true states of the trajectory set: from
    the ``n_start`` best points per component, moves of ``xt`` along each axis (pulled
    radially back into ``{V <= alpha2(R)}``) and of the reference time (``[xd; v]`` then the
    reference's state at the new time), each step halved where no move improves. Returns
    ``(points, times)``, true states all: the sampled bound gets close to a supremum attained
    between the table's times or inside the ellipsoid."""
    n = problem.n
    vals = _column_norms(problem, cover, pts)
    m = vals.shape[1]
    if len(pts) == 0:
        return np.zeros((0, problem.xi_dim)), np.zeros(0)
    idx = np.concatenate([np.argsort(-vals[:, j])[:n_start] for j in range(m)])
    comp = np.repeat(np.arange(m), [min(n_start, len(pts))] * m)
    xt, T = pts[idx, :n].copy(), np.asarray(times, np.float64)[idx].copy()
    cur = vals[idx, comp]
    t_lo, t_hi = cover.time_range
    st = np.full(len(T), (t_hi - t_lo) / max(len(cover.orbit_t) - 1, 1))
    sx = 0.05 * np.maximum(cover.hi[:n] - cover.lo[:n], 1e-300)[None, :].repeat(len(T), 0)
    a2 = cover.alpha2_R * (1 - 1e-12)
    V_b = _batched_V(problem.lyapunov.V)
    k = 2 * n + 2
    rows = np.arange(len(T))
    for _ in range(rounds):
        c_xt = np.repeat(xt[:, None, :], k, axis=1)
        c_t = np.repeat(T[:, None], k, axis=1)
        for i in range(n):
            c_xt[:, 2 * i, i] += sx[:, i]
            c_xt[:, 2 * i + 1, i] -= sx[:, i]
        c_t[:, 2 * n] += st
        c_t[:, 2 * n + 1] -= st
        c_t = np.clip(c_t, t_lo, t_hi)
        flat = c_xt.reshape(-1, n)
        V = np.asarray(V_b(jnp.asarray(flat)))
        scale = np.where(V > a2, np.sqrt(a2 / np.maximum(V, 1e-300)) * (1 - 1e-12), 1.0)
        flat = flat * scale[:, None]
        cand = np.concatenate([flat, cover.orbit_fn(c_t.reshape(-1))], axis=1)
        v = _column_norms(problem, cover, cand).reshape(len(T), k, m)[rows, :, comp]
        best = np.argmax(v, axis=1)
        better = v[rows, best] > cur
        xt = np.where(better[:, None], flat.reshape(len(T), k, n)[rows, best], xt)
        T = np.where(better, c_t[rows, best], T)
        cur = np.where(better, v[rows, best], cur)
        st = np.where(better, st, 0.5 * st)
        sx = np.where(better[:, None], sx, 0.5 * sx)
        if np.all(st < 1e-13 * (1.0 + abs(t_hi))):
            break
    return np.concatenate([xt, cover.orbit_fn(T)], axis=1), T


def _ascend(problem, cover: CoveredSet, points: np.ndarray, project, n_start: int = 6,
            iterations: int = 60) -> np.ndarray:
    """Projected ascent of each column norm ``||d_j F_x(xi)||`` (``x`` coupled to ``xi``) from
    the best sampled points: better sampled lower bounds where the maximizer is a corner of
    ``S(R)`` that random points miss. Returns the final points (all in ``S(R)`` by the
    membership test; points that leave it are not moved).

    The direction is a forward-difference gradient from the branch and bound's own point
    kernel (values and membership, :func:`_lip_kernels`, already compiled at its chunk
    size): the points found are only lower bounds, and a kernel of second derivatives took
    longer to trace and compile (some 5 s for the flexible joint) than the ascent runs."""
    n = problem.n
    dxi = problem.xi_dim
    if len(points) == 0:
        return np.zeros((0, dxi))
    _, point_k = _lip_kernels(problem, cover.kind)
    params = set_params(cover)

    def evaluate(pts):
        """Column norms and membership at points ``(B, dxi)`` (chunks of ``CHUNK``)."""
        padded = np.concatenate([pts, np.zeros((len(pts), n))], axis=1)
        vals, ok = _run_chunked(lambda a: point_k(a, params), [padded], CHUNK)
        return vals, ok & np.all(np.isfinite(vals), axis=1)

    vals, _ = evaluate(np.asarray(points, np.float64))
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
    cur = np.sum(np.nan_to_num(evaluate(P)[0]) * W, axis=1)
    scale = np.maximum(cover.hi - cover.lo, 1e-12)
    h = 1e-7 * scale  # forward-difference steps, relative to the set's extent
    step = 0.05
    pad = np.zeros((len(P), n))
    for _ in range(iterations):
        shifted = P[:, None, :] + np.diag(h)[None, :, :]
        fd = np.sum(evaluate(shifted.reshape(-1, dxi))[0].reshape(len(P), dxi, m)
                    * W[:, None, :], axis=2)
        g = np.nan_to_num((fd - cur[:, None]) / h) * scale
        norm = np.linalg.norm(g, axis=1, keepdims=True)
        d = np.where(norm > 0, g / np.maximum(norm, 1e-300), 0.0) * scale
        cand = P + step * d
        cand = np.asarray(project(np.concatenate([cand, pad], axis=1)))[:, :dxi]
        vals_c, ok = evaluate(cand)
        new = np.sum(np.nan_to_num(vals_c) * W, axis=1)
        better = ok & (new > cur)
        P = np.where(better[:, None], cand, P)
        cur = np.where(better, new, cur)
        if not np.any(better):
            step *= 0.5
            if step < 1e-6:
                break
    return P


def _projector(problem, cover: CoveredSet):
    """Points ``(B, D)`` -> the same with ``xi`` pulled into ``S(R)``: ``xt`` scaled by
    ``sqrt(alpha2(R) / V(xt))`` where ``V > alpha2(R)`` (onto the boundary for a quadratic
    ``V``), ``[xd; v]`` scaled into the ball, clipped into the box (the trajectory set: the
    enclosure's bounding box), just inside. The membership test still decides whether a
    projected point counts."""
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

    fn = problem_kernel("projector", problem, cover.kind, build=build)
    params = set_params(cover)
    return lambda pts: call_batched(fn, np.asarray(pts, np.float64), params)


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
    def build():
        sides = _lip_sides(problem)

        def ratio(a, b, L):
            lhs, rhs = sides(a, b, L)
            return lhs / jnp.maximum(rhs, 1e-300)

        return jax.jit(jax.vmap(ratio, in_axes=(0, 0, None)))

    fn = problem_kernel("pair_ratio", problem, build=build)
    rng = np.random.default_rng(seed)
    i = rng.integers(0, len(pts), n_pairs)
    j = rng.integers(0, len(pts), n_pairs)
    # half of the pairs differ in one coordinate only (the component-wise structure of L);
    # on the trajectory set only in an xt coordinate ([xd; v] stays a state of the orbit)
    traj = bracket.sample_times is not None
    b = pts[j].copy()
    b_times = None if not traj else np.asarray(bracket.sample_times)[j].copy()
    single = rng.random(n_pairs) < 0.5
    coord = rng.integers(0, problem.n if traj else pts.shape[1], n_pairs)
    b[single] = pts[i][single]
    b[single, coord[single]] = pts[j][single, coord[single]]
    if traj:
        b_times[single] = np.asarray(bracket.sample_times)[i][single]
    r = np.asarray(fn(jnp.asarray(pts[i]), jnp.asarray(b), jnp.asarray(claimed)))
    ok = np.asarray(inside_fn(problem, bracket.cover)(b))  # mixed coordinates may leave S(R)
    r = np.where(np.isfinite(r) & np.any(pts[i] != b, axis=1) & ok, r, 0.0)
    k = int(np.argmax(r))
    if not r[k] > 1.0 + 1e-9:
        return None
    times = None if not traj else (float(bracket.sample_times[i[k]]), float(b_times[k]))
    return violating_pair(problem, bracket.cover, None, pts[i][k], b[k], times=times)


def _gap_fn(problem):
    """Jitted ``(xi, xi2, L) -> (lhs, rhs, lhs_lower, rhs_upper)`` of eqn:lip_gamma, the last
    two from outward-rounded intervals (the points and ``L`` as point intervals)."""
    def build():
        sides = _lip_sides(problem)
        sides_I = natural_inclusion(sides)

        def both(xi, xi2, L):
            lhs, rhs = sides(xi, xi2, L)
            lhs_I, rhs_I = sides_I(Interval(xi), Interval(xi2), Interval(L))
            return lhs, rhs, lhs_I.lower, rhs_I.upper

        return jax.jit(both)

    return problem_kernel("gap", problem, build=build)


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


def violating_pair(problem, cover: CoveredSet, component, xi, xi_e,
                   times=None) -> dict | None:
    """The counterexample dict of ``(xi, xi_e)`` (``component``: the coordinate they differ
    in, or None) if it breaks eqn:lip_gamma in float64 (beyond 1e-9 relative) and beyond the
    rounding of its evaluation (:func:`certified_violation`), else None; one evaluation of
    the gap kernel for both tests. Membership of ``S(R)`` is the caller's. ``times``: on the
    trajectory set, the reference times ``(t, t_e)`` whose true states the points' ``[xd; v]``
    are (in the dict as ``t``, ``t_e``: the replay recomputes those states)."""
    if cover.kind == "trajectory" and times is None:
        raise ValueError("a pair of the trajectory set needs its reference times")
    pair = {"R": cover.R, "reference_set_spec": cover.spec.to_dict(),
            "reference_set": cover.kind, "component": component,
            "xi": np.asarray(xi).tolist(), "xi_e": np.asarray(xi_e).tolist()}
    if times is not None:
        pair.update({"t": float(times[0]), "t_e": float(times[1])})
    lhs, rhs, lhs_lo, rhs_hi = _gap_eval(problem, pair)
    if not (lhs > rhs * (1 + 1e-9) and lhs_lo > rhs_hi):
        return None
    pair.update({"lhs": lhs, "rhs": rhs})
    return pair


def certified_violation(problem, pair) -> bool:
    """Whether the interval lower bound of ``lhs`` exceeds the upper bound of ``rhs``: the
    pair breaks eqn:lip_gamma beyond any rounding of its evaluation."""
    _, _, lhs_lo, rhs_hi = _gap_eval(problem, pair)
    return bool(lhs_lo > rhs_hi)


def jump_search(problem, bracket: LipschitzBracket, claimed, n_segments: int = 1024,
                grid: int = 32, levels: int = 9, seed: int = 0) -> dict | None:
    """A pair of ``S(R)`` breaking eqn:lip_gamma across a jump of ``f(x, gamma(.))``, or None.

    Segments along one coordinate between sampled points are cut into ``grid`` pieces; the
    piece whose change of ``f(x, gamma(.))`` (``x`` of the segment's start) stands out most
    from its neighbours' (a jump adds its size to one piece, a smooth function's pieces
    differ by ~ its curvature times the piece squared) becomes the next segment, ``levels``
    times. Across a jump the difference quotient then grows without bound; a continuous
    function's tends to its slope. The best end pair is returned when it beats the claim
    beyond rounding (:func:`certified_violation`)."""
    pts = bracket.samples
    if pts is None or len(pts) < 2:
        return None
    n = problem.n

    def build():
        def values(p0, ts, lo, hi):  # f(x, gamma(lo + t (hi - lo))) at the grid, x of p0
            x = p0[:n] + p0[n:2 * n]
            return jax.vmap(lambda t: problem.plant(x, problem.controller(lo + t * (hi - lo))))(ts)

        return jax.jit(jax.vmap(values, in_axes=(0, None, 0, 0)))

    values = problem_kernel("jump_values", problem, build=build)
    rng = np.random.default_rng(seed)
    traj = bracket.sample_times is not None  # segments along xt only: [xd; v] a true state
    i = rng.integers(0, len(pts), n_segments)
    k = rng.integers(0, len(pts), n_segments)
    coord = rng.integers(0, n if traj else pts.shape[1], n_segments)
    rows = np.arange(n_segments)
    lo = pts[i].copy()
    hi = lo.copy()
    hi[rows, coord] = pts[k, coord]
    inside = inside_fn(problem, bracket.cover)
    keep = (hi[rows, coord] != lo[rows, coord]) & np.asarray(inside(hi))
    lo, hi, coord = lo[keep], hi[keep], coord[keep]
    seg_t = None if not traj else np.asarray(bracket.sample_times)[i][keep]
    if not len(lo):
        return None
    start = lo.copy()
    ts = jnp.linspace(0.0, 1.0, grid + 1)
    rows = np.arange(len(lo))
    for _ in range(levels):
        F = np.asarray(values(jnp.asarray(start), ts, jnp.asarray(lo), jnp.asarray(hi)))
        step = np.diff(F, axis=1)  # (segments, grid, n)
        nb = np.concatenate([step[:, 1:2], 0.5 * (step[:, :-2] + step[:, 2:]),
                             step[:, -2:-1]], axis=1)
        dev = np.linalg.norm(step - nb, axis=2)
        piece = np.argmax(np.where(np.isfinite(dev), dev, -1.0), axis=1)
        t_lo = np.asarray(ts)[piece][:, None]
        t_hi = np.asarray(ts)[piece + 1][:, None]
        lo, hi = lo + t_lo * (hi - lo), lo + t_hi * (hi - lo)
    width = np.abs(hi[rows, coord] - lo[rows, coord])
    Fe = np.asarray(values(jnp.asarray(lo), jnp.asarray([0.0, 1.0]), jnp.asarray(lo),
                           jnp.asarray(hi)))
    change = np.linalg.norm(Fe[:, 1] - Fe[:, 0], axis=1)
    quotient = change / np.maximum(np.asarray(claimed, np.float64)[coord] * width, 1e-300)
    quotient = np.where(np.isfinite(quotient) & (width > 0), quotient, 0.0)
    for idx in np.argsort(-quotient)[:8]:
        if not quotient[idx] > 1.0 + 1e-9:
            break
        if not bool(np.all(inside(np.stack([lo[idx], hi[idx]])))):
            continue
        times = None if seg_t is None else (float(seg_t[idx]), float(seg_t[idx]))
        pair = violating_pair(problem, bracket.cover, int(coord[idx]), lo[idx], hi[idx],
                              times=times)
        if pair is not None:
            return pair
    return None
