"""The constants of the paper's proofs and its lower bounds on inter-execution times.

Everything here is computed from the problem by interval enclosures and branch and bound
(:mod:`etverify.bounds`), never typed in per example:

- ``d >= ||[xd; v]||`` (A3) and ``d_v >= ||v||`` over the reference box; ``c >= ||v'||``
  (A4; between jumps for (A5)) over the exosystem box; ``J_v``, ``T_v`` of (A5) from the
  reference;
- ``P1 >= sup ||dG/dxt||`` over ``S0`` and ``P2 >= sup ||dG/d[xd; v]||`` over
  ``{xt = 0} x hull(W, 0)``, for the continuous closed-loop error dynamics
  ``G(xi) = f(xt + xd, gamma(xi)) - f_r(xd, v)`` (eqn:xt_uc), so that
  ``||G(xi)|| <= P1 ||xt|| + P2 ||[xd; v]|| + ||G(0)||`` by the mean value theorem (segments
  from ``(0, w)`` to ``(xt, w)`` and from ``0`` to ``(0, w)``); ``P3 d >= sup ||f_r||``;
- ``mu0 = mu(R0)``, ``R0 = max(||xt(0)||, r)`` (``||xt(t_0)|| <= R0``), eqn:S0_bound;
- ``Delta_r^{mu0}`` of eqn:Delta as a certified minimum (a lower bound) over ``[r, mu0]``;
- ``T`` of eqn:T_case1 (Theorem thm:vdot_bound), eqn:T_case2 (thm:v_bound) and eqn:T_case3
  (thm:v_jump_dwell), each with its feasibility condition, and the smallest admissible ``r``;
- the decrease condition of (A1) over ``S(R)``, sampled and certified;
- a certified ``L(R)`` table, monotone and read at the next grid point above (Remark rem:Li).

Directions of rounding: ``T`` is a lower bound, so it is computed from a lower bound of
``Delta`` and upper bounds of ``P0``, ``c``, ``||L0||``, with outward-rounded intervals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from etverify._cache import forget_problem_kernel, kernel, problem_kernel
from etverify._config import interval_jit, release_freed_memory, require_x64
from etverify._stored_kernels import content_key
from etverify.bounds import interval as iv
from etverify.bounds._bnb import branch_and_bound
from etverify.bounds._interpreter import natural_inclusion
from etverify.bounds._interval_ops import Interval
from etverify.bounds._sets import (
    CoveredSet,
    _membership,
    certified_d,
    covered_set,
    sample_set,
    scalar_inclusion,
    set_params,
)
from etverify.errors import InputError
from etverify.loop import StaticTrigger, error_dynamics

# ====================================================================== small enclosures


def _I(fn, x) -> Interval:
    """Natural inclusion of a scalar function of a scalar, at an interval or a float."""
    return scalar_inclusion(fn, x)


def matrix_norm2_upper(J: Interval) -> Array:
    """An upper bound of ``max ||A||_2`` over the interval matrix ``J`` (last two axes).

    ``||A||_2 <= || |A| ||_2 <= ||M||_2`` with ``M`` the entry-wise magnitude of ``J``; for the
    non-negative ``B = M^T M``, ``lambda_max(B) <= max_i (B x)_i / x_i`` for any positive ``x``
    (Collatz-Wielandt), ``x`` from a few power iterations. The smaller of that and the
    Frobenius norm is returned. All terms are non-negative, so float sums and products are
    within a relative ``gamma_n`` of the exact ones: each result is inflated by
    ``1 + 2 (n + 2) eps`` per stage and rounded up.
    """
    M = J.magnitude()
    r, k = M.shape[-2], M.shape[-1]
    grow = lambda v, n: iv.round_up(v * (1.0 + 2.0 * (n + 2) * iv.EPS) + 4.0 * iv.TINY)
    fro = grow(jnp.sqrt(grow(jnp.sum(M * M, axis=(-2, -1)), r * k)), 1)
    # element-wise products and sums (no dot: cheaper to compile for tiny matrices)
    B = grow(jnp.sum(M[..., :, :, None] * M[..., :, None, :], axis=-3), r)
    x = jnp.ones(B.shape[:-1])
    for _ in range(6):
        x = jnp.sum(B * x[..., None, :], axis=-1)
        x = x / jnp.maximum(jnp.max(x, axis=-1, keepdims=True), 1e-300)
    x = jnp.maximum(x, 1e-30)
    Bx = grow(jnp.sum(B * x[..., None, :], axis=-1), k)
    lam = grow(jnp.max(Bx / x, axis=-1), 1)
    cw = grow(jnp.sqrt(lam), 1)
    return jnp.minimum(fro, cw)


Array = jnp.ndarray


def closed_loop_error(problem, reference):
    """``G(xi) = f(xt + xd, gamma(xi)) - f_r(xd, v)``: the error dynamics of eqn:xt_uc
    (:func:`etverify.loop.error_dynamics`)."""
    return error_dynamics(problem, reference)


def _sup_bnb(fn_point, fn_box, lo, hi, *, params=None, rtol=1e-2, atol=1e-12,
             max_boxes=400_000, extra_points=None, excluded=None, inside=None, cache=None,
             keep=None):
    """Certified sup of a scalar function over a box (optionally minus an excluded region).

    ``cache``: ``(kind, owner, *depends)`` naming the compiled kernels in the kernel cache
    (:func:`etverify._cache.kernel`: the functions they trace and the values they close over),
    so that repeated calls reuse them; ``params`` are traced. ``keep``: the box kernel's
    content key (:func:`etverify._stored_kernels.content_key` of the same), to keep it
    across runs.
    """
    def build():
        def box_k(lo_, hi_, p):
            box = Interval(lo_, hi_)
            ub = fn_box(box)
            ex = excluded(box, p) if excluded is not None else jnp.zeros((), bool)
            return jnp.reshape(ub, (1,)), ex

        def point_k(x, p):
            ok = inside(x, p) if inside is not None else jnp.ones((), bool)
            return jnp.reshape(fn_point(x), (1,)), ok

        return (interval_jit(jax.vmap(box_k, in_axes=(0, 0, None)), keep=keep),
                jax.jit(jax.vmap(point_k, in_axes=(0, None))))

    bk, pk = build() if cache is None else kernel(*cache, build=build)
    p = jnp.zeros(1) if params is None else params
    res = branch_and_bound(lambda a, b: bk(a, b, p), lambda x: pk(x, p), lo, hi, rtol=rtol,
                           atol=atol, max_boxes=max_boxes, extra_points=extra_points)
    return res


@dataclass(frozen=True)
class Bound:
    """A certified quantity: ``value`` is the sound end, ``sampled`` the attained one."""

    value: float
    sampled: float
    boxes: int = 0
    converged: bool = True

    def to_dict(self):
        return {"value": self.value, "sampled": self.sampled, "boxes": self.boxes,
                "converged": self.converged}


# =============================================================================== constants


def initial_radius(problem, reference, x0=None, phase: float = 0.0) -> float:
    """``R0 >= ||xt(t_0)||``: ``max(||x(0) - xd(0)||, r)`` (upper end of its enclosure)."""
    x0 = np.asarray(problem.x0 if x0 is None else x0, np.float64)
    xd0, _, _ = reference.initial(jnp.asarray(phase, jnp.float64))
    return max(float(_diff_norm_upper(x0, jnp.asarray(xd0, jnp.float64))),
               float(problem.r))


@jax.jit
def _diff_norm_upper(a, b):
    return iv.norm2(iv.sub(Interval(a), Interval(b))).upper


def delta_min(problem, s1: float, s2: float, rtol: float = 1e-6) -> Bound:
    """``Delta_{s1}^{s2}`` of eqn:Delta: a certified lower bound (``value``) of
    ``min sigma alpha3(s) / beta(s)`` over ``[s1, s2]``, and the sampled minimum."""
    s1, s2 = float(s1), float(s2)
    if not (0 < s1 <= s2 and np.isfinite(s2)):
        raise InputError("Delta range", "0 < s1 <= s2 < inf", (s1, s2))
    sigma = float(problem.sigma)
    g = StaticTrigger(problem).threshold  # sigma alpha3(s) / beta(s), eqn:trig_con
    g_I = natural_inclusion(lambda s: jnp.asarray(g(s), jnp.float64))
    pts = np.linspace(s1, s2, 257).reshape(-1, 1)
    res = _sup_bnb(lambda x: -g(x[0]), lambda b: -g_I(b[0]).lower, [s1], [s2], rtol=rtol,
                   atol=1e-300, extra_points=pts, max_boxes=200_000,
                   cache=("delta", problem.lyapunov, sigma),
                   keep=content_key("Delta box", problem, None, sigma))
    return Bound(-float(res.certified[0]), -float(res.sampled[0]), res.boxes, res.converged)


def _mode_hull(reference, n_phase: int = 721) -> Interval:
    phases = jnp.linspace(0.0, 2 * math.pi, n_phase)
    # jitted once per reference (shared with bounds/_reference.py's mode_hull): evaluated
    # eagerly, each op of ``initial`` compiles on its own
    modes_of = kernel("reference_modes", reference,
                      build=lambda: jax.jit(jax.vmap(lambda p: reference.initial(p)[2])))
    modes = np.asarray(modes_of(phases), np.float64)
    return Interval(float(np.min(modes)), float(np.max(modes)))


def input_rate_bound(reference, rtol: float = 1e-3) -> Bound:
    """``c >= sup ||v'||`` (A4), ``v' = d exo_output / dw . exo_dynamics(w)`` over the
    exosystem box, the mode ranging over those the reference takes (between jumps for (A5))."""
    w_lo, w_hi = (np.asarray(b, np.float64) for b in reference.exo_bounds)
    mode_I = _mode_hull(reference)

    def vdot(w, mode):
        _, t = jax.jvp(lambda ww: reference.exo_output(ww, mode), (w,),
                       (reference.exo_dynamics(w),))
        return t

    vdot_I = natural_inclusion(vdot)
    mode_mid = float(mode_I.midpoint())

    def fb(box):
        return iv.norm2(vdot_I(box, mode_I), axis=0).upper

    def fp(w):
        return jnp.linalg.norm(vdot(w, mode_mid))

    res = _sup_bnb(fp, fb, w_lo, w_hi, rtol=rtol, atol=1e-12,
                   extra_points=np.random.default_rng(0).uniform(w_lo, w_hi, (512, len(w_lo))),
                   cache=("vdot", reference, float(mode_I.lower), float(mode_I.upper)))
    return Bound(float(res.certified[0]), float(res.sampled[0]), res.boxes, res.converged)


def reference_rate_bound(reference, n: int, rtol: float = 1e-3) -> Bound:
    """``P3 d >= sup ||f_r(xd, v)||`` over the reference box."""
    lo_, hi_ = (np.asarray(b, np.float64) for b in reference.bounds)
    fr_I = natural_inclusion(lambda w: reference.dynamics(w[:n], w[n:]))

    def fb(box):
        return iv.norm2(fr_I(box), axis=0).upper

    def fp(w):
        return jnp.linalg.norm(reference.dynamics(w[:n], w[n:]))

    corners = np.array(np.meshgrid(*[[a, b] for a, b in zip(lo_, hi_)], indexing="ij")
                       ).reshape(len(lo_), -1).T
    res = _sup_bnb(fp, fb, lo_, hi_, rtol=rtol, atol=1e-12, extra_points=corners,
                   cache=("fr", reference.dynamics, n))
    return Bound(float(res.certified[0]), float(res.sampled[0]), res.boxes, res.converged)


def closed_loop_jumps(problem, reference) -> tuple[str, ...]:
    """Where ``G`` may jump in ``xi`` (:func:`etverify.bounds._jumps.jump_sites`): there
    ``P1``, ``P2`` (sups of its Jacobian) bound nothing and are infinite."""
    from etverify.bounds._jumps import jump_sites

    return problem_kernel("closed_loop_jumps", problem, reference.dynamics,
                          build=lambda: jump_sites(closed_loop_error(problem, reference),
                                                   (jnp.zeros(problem.xi_dim),), 0))


def _closed_loop_kernels(problem, reference):
    """Jitted kernels: box -> upper bounds of ``(||dG/dxt||_2, ||dG/d[xd; v]||_2)`` by affine
    arithmetic (the cancellations of a feedback-linearizing ``gamma`` stay exact to first
    order), and the same norms at points; membership of ``{V <= alpha2} x box``."""
    return problem_kernel("closed_loop", problem, reference.dynamics,  # G uses f_r only
                          build=lambda: _build_closed_loop_kernels(problem, reference))


def _build_closed_loop_kernels(problem, reference):
    from etverify.bounds._affine_rules import affine_inclusion

    n = problem.n
    G = closed_loop_error(problem, reference)
    jac = jax.jacfwd(G)
    jac_A = affine_inclusion(jac, intersect=False)
    excluded, inside = _membership(problem, "box")

    def box_k(lo_, hi_, params):
        box = Interval(lo_, hi_)
        J = jac_A(box)
        ub = jnp.stack([matrix_norm2_upper(J[:, :n]), matrix_norm2_upper(J[:, n:])])
        return ub, excluded(box, params)

    def point_k(x, params):
        Jx = jac(x)
        val = jnp.stack([jnp.linalg.norm(Jx[:, :n], ord=2), jnp.linalg.norm(Jx[:, n:], ord=2)])
        return val, inside(x, params)

    return (interval_jit(jax.vmap(box_k, in_axes=(0, 0, None)),
                         keep=content_key("closed-loop box", problem, reference)),
            jax.jit(jax.vmap(point_k, in_axes=(0, None))))


def _G0_upper(problem, reference) -> float:
    """Upper end of ``||G(0)||`` (interval evaluation, jitted once per problem and ``f_r``:
    evaluated eagerly the interval interpreter compiles each of its many small ops)."""
    def build():
        G = natural_inclusion(closed_loop_error(problem, reference))
        return interval_jit(lambda box: iv.norm2(G(box)).upper,
                            keep=content_key("G(0) norm", problem, reference))

    fn = problem_kernel("G0", problem, reference.dynamics, build=build)
    return float(fn(Interval(jnp.zeros(problem.xi_dim, jnp.float64))))


def jacobian_norm_bound(problem, reference, R: float, block: str, *, rtol: float = 1e-2,
                        atol: float = 1e-9, max_boxes: int = 400_000) -> Bound:
    """``P1`` (``block="xt"``: ``sup ||dG/dxt||_2`` over ``S(R) = {V <= alpha2(R)} x box``) or
    ``P2`` (``block="w"``: ``sup ||dG/d[xd; v]||_2`` over ``{xt = 0} x hull(box, 0)``), by
    branch and bound with affine-arithmetic Jacobian enclosures."""
    n = problem.n
    jumps = closed_loop_jumps(problem, reference)
    box_k, point_k = _closed_loop_kernels(problem, reference)
    cover = covered_set(problem, reference, R, "box")
    lo_, hi_ = cover.lo.copy(), cover.hi.copy()
    if block == "w":
        lo_[:n] = 0.0
        hi_[:n] = 0.0
        lo_[n:] = np.minimum(lo_[n:], 0.0)
        hi_[n:] = np.maximum(hi_[n:], 0.0)
        cover_w = CoveredSet(cover.R, "box", cover.n, cover.q, cover.alpha2_R, cover.d,
                             lo_, hi_)
        params = set_params(cover_w)
        pts = np.random.default_rng(1).uniform(lo_, hi_, (2000, len(lo_)))
        weights = np.array([0.0, 1.0])
        comp = 1
    elif block == "xt":
        params = set_params(cover)
        pts = sample_set(problem, cover, 2000, seed=1)
        weights = np.array([1.0, 0.0])
        comp = 0
    else:
        raise InputError("block", "'xt' or 'w'", block)
    if jumps:  # a Jacobian bounds no jump (the mean value theorem needs G continuous)
        vals, ok = (np.asarray(a) for a in point_k(jnp.asarray(pts), params))
        sampled = vals[ok & np.isfinite(vals[:, comp]), comp]
        return Bound(math.inf, float(sampled.max()) if len(sampled) else math.nan, 0, False)
    res = branch_and_bound(lambda a, b: box_k(a, b, params), lambda x: point_k(x, params),
                           lo_, hi_, rtol=rtol, atol=atol, max_boxes=max_boxes,
                           extra_points=pts, weights=weights)
    value = float(res.certified[comp])
    # a NaN enclosure (0 * inf in a wide box the budget left unsplit) knows nothing: inf
    return Bound(math.inf if math.isnan(value) else value, float(res.sampled[comp]),
                 res.boxes, res.converged)


@dataclass(frozen=True)
class Constants:
    """The constants of the proofs of Theorems 1-3 for one problem, reference and ``R0``."""

    R0: float
    mu0: float
    r: float
    d: float
    d_v: float
    c: Bound
    P1: Bound
    P2: Bound
    P3d: Bound  # sup ||f_r|| = P3 d
    g0: float  # ||G(0)||, 0 under (A1)
    Delta: Bound  # Delta_r^{mu0}
    L0: np.ndarray  # the L(R0) in use (claimed, or a certified table's)
    J_v: float
    T_v: float

    @property
    def P3(self) -> float:
        return self.P3d.value / self.d if self.d > 0 else 0.0

    def P0(self) -> float:
        """``P0 = P1 mu0 + (P2 + P3) d`` (+ ``||G(0)||``, 0 under (A1)), rounded up."""
        return iv.add_up_f(iv.mul_up_f(self.P1.value, self.mu0),
                           iv.mul_up_f(self.P2.value, self.d), self.P3d.value, self.g0)

    def norm_L0(self) -> float:
        return iv.norm_up_f(self.L0)

    def to_dict(self) -> dict:
        return {
            "R0": self.R0, "mu0": self.mu0, "r": self.r, "d": self.d, "d_v": self.d_v,
            "c": self.c.value, "P1": self.P1.value, "P2": self.P2.value, "P3": self.P3,
            "P3d": self.P3d.value, "G0": self.g0, "P0": self.P0(),
            "Delta_r_mu0": self.Delta.value, "L0": self.L0.tolist(), "norm_L0": self.norm_L0(),
            "J_v": self.J_v, "T_v": self.T_v,
            "sampled": {"c": self.c.sampled, "P1": self.P1.sampled, "P2": self.P2.sampled,
                        "P3d": self.P3d.sampled, "Delta_r_mu0": self.Delta.sampled},
        }


def _done_with(kind: str, problem, reference, keep: bool) -> None:
    if not keep:  # before the next compile, so that the two do not add up
        forget_problem_kernel(kind, problem, reference.dynamics)
        release_freed_memory()


def compute_constants(problem, reference, R0: float | None = None, *, L=None,
                      rtol: float = 1e-2, keep_kernels: bool = True) -> Constants:
    """All constants of Theorems 1-3 at ``R0`` (default: the problem's initial state).

    ``L``: the ``L(R)`` the trigger uses (default: the problem's claimed ``lipschitz``).
    ``keep_kernels``: False drops the closed-loop Jacobian and ``G(0)`` kernels once used (a
    one-off call: some 100 and 50 MB for the flexible joint; another call compiles them again).
    """
    require_x64()
    R0 = initial_radius(problem, reference) if R0 is None else max(float(R0), problem.r)
    lyap = problem.lyapunov
    mu0 = float(_I(lyap.mu, R0).upper)
    d = certified_d(reference)
    n = problem.n
    r_lo, r_hi = (np.asarray(b, np.float64) for b in reference.bounds)
    d_v = iv.norm_up_f(np.maximum(np.abs(r_lo[n:]), np.abs(r_hi[n:])))
    c = input_rate_bound(reference)
    P1 = jacobian_norm_bound(problem, reference, R0, "xt", rtol=rtol)
    # P2 enters P0 as P2 d: resolve it to 1% of P1 mu0
    atol2 = max(1e-2 * P1.sampled * mu0 / max(d, 1e-12), 1e-9)
    P2 = jacobian_norm_bound(problem, reference, R0, "w", rtol=rtol, atol=atol2)
    _done_with("closed_loop", problem, reference, keep_kernels)
    P3d = reference_rate_bound(reference, n)
    g0 = _G0_upper(problem, reference)
    _done_with("G0", problem, reference, keep_kernels)
    Delta = delta_min(problem, problem.r, max(mu0, problem.r))
    Lfun = problem.lipschitz if L is None else L
    L0 = np.asarray(Lfun(jnp.asarray(R0, jnp.float64)), np.float64)
    return Constants(R0, mu0, float(problem.r), d, d_v, c, P1, P2, P3d, g0, Delta, L0,
                     float(reference.jump_size), float(reference.dwell_time))
