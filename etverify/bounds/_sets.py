"""The set ``S(R)`` covered by a claim of eqn:lip_gamma: its description, membership, box cover and
sampling.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction

import jax
import jax.numpy as jnp
import numpy as np

from etverify._cache import kernel, problem_kernel
from etverify.bounds import interval as iv
from etverify.bounds._bnb import REFERENCE_SETS
from etverify.bounds._interpreter import natural_inclusion
from etverify.bounds._interval_ops import Interval
from etverify.errors import InputError

# ==================================================================================== the set


def _interval_scalar_fn(fn, x) -> Interval:
    """Natural inclusion of a scalar function at a float or an interval (jitted, cached)."""
    inc = kernel("interval_scalar", fn, build=lambda: jax.jit(natural_inclusion(
        lambda s: jnp.asarray(fn(s), jnp.float64))))
    return inc(x if isinstance(x, Interval) else Interval(jnp.float64(x)))


def certified_d(reference) -> float:
    """``d >= max ||[xd; v]||`` over the reference box (A3), by interval evaluation."""
    def build():
        lo_, hi_ = (np.asarray(b, np.float64) for b in reference.bounds)
        return iv.norm_up_f(np.maximum(np.abs(lo_), np.abs(hi_)))

    return kernel("certified_d", reference, build=build)


def _inverse_diagonal_exact(P: np.ndarray) -> list[Fraction]:
    """The diagonal of ``P^-1`` in exact rational arithmetic (Gauss-Jordan on the floats of
    ``P``, read exactly); ``None`` entries if ``P`` is singular."""
    n = P.shape[0]
    rows = [[Fraction(float(v)) for v in P[i]] + [Fraction(int(i == j)) for j in range(n)]
            for i in range(n)]
    for c in range(n):
        pivot = next((r for r in range(c, n) if rows[r][c] != 0), None)
        if pivot is None:
            return [None] * n
        rows[c], rows[pivot] = rows[pivot], rows[c]
        pv = rows[c][c]
        rows[c] = [v / pv for v in rows[c]]
        for r in range(n):
            if r != c and rows[r][c] != 0:
                f = rows[r][c]
                rows[r] = [a - f * b for a, b in zip(rows[r], rows[c])]
    return [rows[j][n + j] for j in range(n)]


def _sqrt_up(q: Fraction) -> float:
    """A float ``>= sqrt(q)`` for an exact rational ``q >= 0`` (checked by squaring exactly)."""
    s = math.sqrt(float(q))
    while Fraction(s) ** 2 < q:
        s = math.nextafter(s, math.inf)
    return s


def xt_half_widths(lyapunov, R: float) -> np.ndarray:
    """Half-widths of a box containing the sublevel set ``{V(xt) <= alpha2(R)}``.

    Quadratic ``V = xt^T P xt``: ``sqrt(alpha2(R) (P^-1)_jj)``, from the float inverse padded
    by 1e-9 relative; each half-width is checked against the exact rational value of
    ``alpha2(R) (P^-1)_jj`` and raised to its rounded-up square root where the pad falls short
    (an ill-conditioned ``P``), so the box holds the set whatever the inversion's error.
    Otherwise the ball ``||xt|| <= mu(R)`` of eqn:S0_bound.
    """
    a2 = float(_interval_scalar_fn(lyapunov.alpha2, R).upper)
    if lyapunov.P is not None:
        P = np.asarray(lyapunov.P, np.float64)
        Pinv = np.linalg.inv(P)
        hw = np.sqrt(np.maximum(a2 * np.diag(Pinv), 0.0)) * (1 + 1e-9) + 1e-300
        for j, inv_jj in enumerate(_inverse_diagonal_exact(P)):
            if inv_jj is None or inv_jj < 0 or not math.isfinite(a2):
                hw[j] = math.inf  # not positive definite: no bounded sublevel box
            elif Fraction(float(hw[j])) ** 2 < Fraction(a2) * inv_jj:
                hw[j] = _sqrt_up(Fraction(a2) * inv_jj)
        return hw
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


def inside_fn(problem, cover: CoveredSet) -> Callable:
    """A jitted batched membership test of ``S(R)``: ``points (B, 2n+q) -> bool (B,)``."""
    fn = problem_kernel("inside", problem, cover.kind, build=lambda: jax.jit(jax.vmap(
        _membership(problem, cover.kind)[1], in_axes=(0, None))))
    params = set_params(cover)
    return lambda pts: fn(jnp.asarray(pts, jnp.float64).reshape(-1, cover.lo.shape[0]), params)


# ============================================================================== sampling S(R)

def _batched_V(V) -> Callable:
    """``jit(vmap(V))``, one per function (a fresh ``jit`` per call would retrace and
    recompile it every time)."""
    return kernel("batched_V", V, build=lambda: jax.jit(jax.vmap(V)))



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
