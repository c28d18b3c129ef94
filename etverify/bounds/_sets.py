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
from etverify.bounds._bnb import CHUNK, _run_chunked
from etverify.bounds._interpreter import natural_inclusion
from etverify.bounds._interval_ops import Interval
from etverify.bounds._refset import ReferenceSet, as_reference_set
from etverify.errors import InputError
from etverify.problem import (
    check_beta,
    check_finite_at_reference,
    check_lyapunov_sandwich,
    check_reference_box,
)

# ==================================================================================== the set


def scalar_inclusion(fn, x) -> Interval:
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

    Quadratic ``V = xt^T P xt``: ``sqrt(alpha2(R) (P^-1)_jj)`` with ``alpha2(R)`` the upper
    end of its interval and ``(P^-1)_jj`` exact (rational arithmetic on the floats of ``P``),
    rounded up to the next float whose square is at least it: the box holds the set whatever
    the inversion's error, and lies within an ulp or two of its exact extent (a claim equal
    to a supremum attained at the edge of ``S(R)`` is certified within ``ROUNDING_RTOL``, not
    a pad above it). Otherwise the ball ``||xt|| <= mu(R)`` of eqn:S0_bound, ``mu(R)`` the
    upper end of its interval.
    """
    a2 = float(scalar_inclusion(lyapunov.alpha2, R).upper)
    if lyapunov.P is not None:
        P = np.asarray(lyapunov.P, np.float64)
        hw = np.zeros(P.shape[0])
        for j, inv_jj in enumerate(_inverse_diagonal_exact(P)):
            if inv_jj is None or inv_jj < 0 or not math.isfinite(a2):
                hw[j] = math.inf  # not positive definite: no bounded sublevel box
            else:
                hw[j] = max(_sqrt_up(Fraction(a2) * inv_jj), 1e-300)
        return hw
    mu = float(scalar_inclusion(lyapunov.mu, R).upper)
    return None if not np.isfinite(mu) else np.full(1, mu)


@dataclass(frozen=True)
class CoveredSet:
    """``S(R) = {V(xt) <= alpha2(R)} x W``, with the box that holds it (eqn:Sdef).

    ``W`` is the ball ``||[xd; v]|| <= d`` (``kind="ball"``), the reference box (``"box"``) or
    the states the reference visits (``"trajectory"``): their enclosure by the time-cell
    boxes ``cells_lo, cells_hi``, whose bounding box ``lo, hi`` holds (inside the reference
    box) is where certified bounds are taken, and the true states ``orbit_w`` at the reference
    times ``orbit_t`` (with ``orbit_fn(times) -> [xd; v]`` for any others), the only points
    drawn as states of the problem (samples, counterexamples).
    """

    R: float
    kind: str
    n: int
    q: int
    alpha2_R: float  # upper end of alpha2(R)
    d: float
    lo: np.ndarray  # bounding box of S(R) in xi
    hi: np.ndarray
    spec: ReferenceSet | None = None
    cells_lo: np.ndarray | None = None  # (cells, n + q), "trajectory" only
    cells_hi: np.ndarray | None = None
    orbit_t: np.ndarray | None = None  # (K,) reference times, "trajectory" only
    orbit_w: np.ndarray | None = None  # (K, n + q) the true [xd; v] there
    orbit_fn: Callable | None = None  # times (B,) -> [xd; v] (B, n + q)

    @property
    def time_range(self) -> tuple[float, float]:
        """The reference times ``[phase_lo, phase_hi + horizon]`` of the trajectory set."""
        return (float(self.spec.phases[0]),
                float(self.spec.phases[1]) + float(self.spec.horizon))

    def describe_w(self) -> str:
        """The W-part in words (named in every output)."""
        if self.kind == "ball":
            src = "user-given" if self.spec is not None and self.spec.d is not None else \
                "norm of the reference box's corner"
            return f"ball ||[xd; v]|| <= d = {self.d:.6g} ({src})"
        if self.kind == "box":
            return "box: [xd; v] in the reference's bounds box"
        sp = self.spec
        return (f"trajectory: [xd; v] along the reference at times in [{sp.phases[0]:.6g}, "
                f"{sp.phases[1]:.6g} + {sp.horizon:.6g}] (samples and counterexamples at its "
                f"true states; certified bounds over the bounding box of "
                f"{len(self.cells_lo)} time-cell boxes enclosing them)")

    def describe(self) -> str:
        return (f"S(R) = {{V(xt) <= alpha2(R) = {self.alpha2_R:.6g}}} x W at R = {self.R:.6g}, "
                f"W = {self.describe_w()}")

    def to_dict(self) -> dict:
        out = {"R": self.R, "reference_set": self.kind, "alpha2_R": self.alpha2_R,
               "d": self.d, "box_lo": self.lo.tolist(), "box_hi": self.hi.tolist(),
               "W": self.describe_w(), "description": self.describe()}
        if self.kind == "trajectory":
            out.update({"phases": list(self.spec.phases), "horizon": self.spec.horizon,
                        "cells": len(self.cells_lo)})
        return out


def reference_cells(problem, reference, spec: ReferenceSet) -> tuple[np.ndarray, np.ndarray]:
    """Boxes ``(cells, n + q)`` enclosing ``[xd; v]`` at reference times in
    ``[phase_lo, phase_hi + horizon]``, one per time cell (certify's ``reference_state_cells`` for
    ``[xd; w]``, then ``v = exo_output(w, mode)`` by natural inclusion over the modes taken),
    each intersected with the reference box (A3: the rate bound is taken over it)."""
    from etverify.bounds._reference import mode_hull, reference_rates, reference_state_cells

    n = problem.n
    th_lo, th_hi = float(spec.phases[0]), float(spec.phases[1]) + float(spec.horizon)

    def build():
        edges = np.array([th_lo, th_hi]) if th_hi == th_lo else \
            np.linspace(th_lo, th_hi, spec.cells + 1)
        rate = reference_rates(problem, reference)
        mode_I = mode_hull(reference, th_lo, th_hi)
        out_I = natural_inclusion(lambda w, m: jnp.asarray(reference.exo_output(w, m),
                                                           jnp.float64))

        @jax.jit
        def cells(a, b):
            lo_, hi_ = reference_state_cells(reference, n, rate, a, b)
            v_I = jax.vmap(lambda c, d: out_I(Interval(c, d), mode_I))(lo_[:, n:], hi_[:, n:])
            return lo_[:, :n], hi_[:, :n], v_I.lower, v_I.upper

        xd_lo, xd_hi, v_lo, v_hi = (np.asarray(a) for a in cells(jnp.asarray(edges[:-1]),
                                                                  jnp.asarray(edges[1:])))
        r_lo, r_hi = (np.asarray(b, np.float64) for b in reference.bounds)
        c_lo = np.maximum(np.concatenate([xd_lo, v_lo], 1), r_lo)
        c_hi = np.minimum(np.concatenate([xd_hi, v_hi], 1), r_hi)
        c_hi = np.maximum(c_hi, c_lo)  # an empty intersection would mean a wrong box claim
        if len(c_lo) < spec.cells:  # a fixed count keeps the kernels' shapes
            c_lo = np.concatenate([c_lo, np.repeat(c_lo[-1:], spec.cells - len(c_lo), 0)])
            c_hi = np.concatenate([c_hi, np.repeat(c_hi[-1:], spec.cells - len(c_hi), 0)])
        return c_lo, c_hi

    return kernel("reference_cells", reference, n, th_lo, th_hi, spec.cells, build=build)


ORBIT_PER_CELL = 8  # true reference states per time cell in the trajectory set's table


def reference_states(reference) -> Callable:
    """Jitted ``times (B,) -> [xd; v] (B, n + q)``: the reference's true states at those
    reference times (``initial(t)``, ``v = exo_output(w, mode)``)."""
    def build():
        def state(t):
            xd, w, mode = reference.initial(t)
            return jnp.concatenate([jnp.asarray(xd, jnp.float64),
                                    jnp.asarray(reference.exo_output(w, mode), jnp.float64)])

        fn = jax.jit(jax.vmap(state))
        return lambda times: np.asarray(fn(jnp.asarray(times, jnp.float64).reshape(-1)))

    return kernel("reference_states", reference, build=build)


def orbit_table(reference, spec: ReferenceSet) -> tuple[np.ndarray, np.ndarray]:
    """The trajectory set's table of true states: ``ORBIT_PER_CELL`` reference times per time
    cell (the cells' edges among them) and ``[xd; v]`` there."""
    th_lo, th_hi = float(spec.phases[0]), float(spec.phases[1]) + float(spec.horizon)

    def build():
        times = np.array([th_lo]) if th_hi == th_lo else \
            np.linspace(th_lo, th_hi, ORBIT_PER_CELL * spec.cells + 1)
        return times, reference_states(reference)(times)

    return kernel("orbit_table", reference, th_lo, th_hi, spec.cells, build=build)


def covered_set(problem, reference, R: float, reference_set="ball") -> CoveredSet:
    """The set ``S(R)`` of eqn:Sdef for a problem and reference, with its bounding box.

    ``reference_set``: a :class:`ReferenceSet` or a kind name (``"trajectory"``, ``"ball"``,
    ``"box"``)."""
    spec = as_reference_set(reference_set)
    R = float(R)
    if not (np.isfinite(R) and R >= 0):
        raise InputError("R", "a finite number >= 0", R)
    # (A3) at the reference times W stands for: the box (or its corner norm) is built on
    check_reference_box(problem, reference, float(spec.phases[0]),
                        float(spec.phases[1]) + float(spec.horizon))
    check_finite_at_reference(problem, reference, float(spec.phases[0]),
                              float(spec.phases[1]) + float(spec.horizon))
    n, q = problem.n, problem.q
    lyap = problem.lyapunov
    a2 = float(scalar_inclusion(lyap.alpha2, R).upper)
    # the box of S(R) is built from mu(R) = alpha1^{-1}(alpha2(R)): the alphas as claims
    mu_R = float(scalar_inclusion(lyap.mu, R).upper)
    check_lyapunov_sandwich(problem, mu_R)
    # and beta, which the threshold sigma alpha3 / beta (Theorems 1-3, r_min) divides by
    check_beta(problem, reference, mu_R)
    hw = xt_half_widths(lyap, R)
    hw = np.broadcast_to(hw, (n,)).astype(np.float64)
    d = certified_d(reference) if spec.d is None else float(spec.d)
    r_lo, r_hi = (np.asarray(b, np.float64) for b in reference.bounds)
    cells = (None, None)
    orbit = (None, None, None)
    if spec.kind == "ball":
        w_lo, w_hi = np.full(n + q, -d), np.full(n + q, d)
    elif spec.kind == "box":
        w_lo, w_hi = r_lo, r_hi
    else:
        cells = reference_cells(problem, reference, spec)
        # the enclosure's bounding box, inside the reference box (each cell is, A3) and
        # holding every true state drawn (rounding of the cells' ends aside)
        orbit = (*orbit_table(reference, spec), reference_states(reference))
        w_lo = np.maximum(np.minimum(cells[0].min(axis=0), orbit[1].min(axis=0)), r_lo)
        w_hi = np.minimum(np.maximum(cells[1].max(axis=0), orbit[1].max(axis=0)), r_hi)
    lo_ = np.concatenate([-hw, w_lo])
    hi_ = np.concatenate([hw, w_hi])
    return CoveredSet(R, spec.kind, n, q, a2, d, lo_, hi_, spec, *cells, *orbit)


def set_params(cover: CoveredSet) -> jnp.ndarray:
    """The numbers that pin ``S(R)`` down for the jitted kernels: ``[alpha2(R), d^2, W box]``
    (for ``"trajectory"`` the W box is the enclosure's bounding box: the same shapes, hence
    the same compiled kernels, as ``"box"``)."""
    d2 = iv.mul_up_f(cover.d, cover.d)
    n = cover.n
    return jnp.asarray(np.concatenate([[cover.alpha2_R, d2], cover.lo[n:], cover.hi[n:]]))


def _membership(problem, kind: str):
    """(interval exclusion test, point membership test) for ``S(R)``, given ``set_params``.

    The exclusion test is sound: it says "outside" only when the interval lower bound of
    ``V(xt)`` exceeds ``alpha2(R)`` (or that of ``||[xd; v]||^2`` exceeds ``d^2``). The point
    test keeps a relative margin of 1e-12 so that a point it accepts is in the set.
    ``"trajectory"`` excludes by ``V`` only (bounds cover the cells' bounding box, the
    domain of the branch and bound); its points must lie in a cell.
    """
    kind = getattr(kind, "kind", kind)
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


SMALL_BATCH = 256  # batches up to this length are evaluated as they are, larger ones in chunks


def call_batched(fn, pts: np.ndarray, params) -> np.ndarray:
    """``fn(pts, params)`` (jitted, batched over ``pts``) in fixed-size chunks: at most two
    compilations (``SMALL_BATCH`` and ``CHUNK`` points) whatever the batch lengths, and a
    per-point intermediate (the trajectory set's points x cells) bounded by the chunk."""
    if len(pts) == 0:
        return np.asarray(fn(jnp.asarray(pts), params))
    return _run_chunked(lambda a: (fn(a, params),), [pts],
                        SMALL_BATCH if len(pts) <= SMALL_BATCH else CHUNK)[0]


def inside_fn(problem, cover: CoveredSet) -> Callable:
    """A jitted batched membership test of ``S(R)``: ``points (B, 2n+q) -> bool (B,)`` (for
    ``"trajectory"``: of the enclosure's bounding box, see :func:`_membership`)."""
    fn = problem_kernel("inside", problem, cover.kind, build=lambda: jax.jit(jax.vmap(
        _membership(problem, cover.kind)[1], in_axes=(0, None))))
    params = set_params(cover)
    return lambda pts: call_batched(
        fn, np.asarray(pts, np.float64).reshape(-1, cover.lo.shape[0]), params)


# ============================================================================== sampling S(R)

def _batched_V(V) -> Callable:
    """``jit(vmap(V))``, one per function (a fresh ``jit`` per call would retrace and
    recompile it every time)."""
    return kernel("batched_V", V, build=lambda: jax.jit(jax.vmap(V)))



def sample_set(problem, cover: CoveredSet, n_points: int, seed: int = 0) -> np.ndarray:
    """Points of ``S(R)``: uniform (rejection from the bounding box), on the boundary
    ``V = alpha2(R)`` (radial bisection, just inside), at the extreme points of the
    ellipsoid along each axis, and at the corners of the reference box (inside ``W``). For the
    trajectory set, ``[xd; v]`` are true reference states (:func:`sample_trajectory`)."""
    return _sample(problem, cover, n_points, seed)[0]


def sample_trajectory(problem, cover: CoveredSet, n_points: int,
                      seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Points of ``S(R)`` for the trajectory set, each ``[xt; xd(t); v(t)]`` with ``xt`` in
    ``{V <= alpha2(R)}`` and a true reference state from the table ``orbit_t, orbit_w``
    (every table state with each extreme ``xt``, random ones with the others); returns
    ``(points, times)``, the reference time of each point."""
    return _sample(problem, cover, n_points, seed)


def _sample(problem, cover: CoveredSet, n_points: int, seed: int):
    rng = np.random.default_rng(seed)
    n = problem.n
    traj = cover.kind == "trajectory"
    inside_b = inside_fn(problem, cover)
    V_b = _batched_V(problem.lyapunov.V)
    dim = len(cover.lo)
    n_orbit = len(cover.orbit_t) if traj else 0
    pts, rows = [], []
    got = 0
    tries = 0
    while got < n_points and tries < 50:
        cand = rng.uniform(cover.lo, cover.hi, size=(max(2 * n_points, 64), dim))
        if traj:  # the hull box is mostly empty: [xd; v] from the reference's true states
            row = rng.integers(0, n_orbit, len(cand))
            cand[:, n:] = cover.orbit_w[row]
        ok = np.asarray(inside_b(cand))
        pts.append(cand[ok])
        if traj:
            rows.append(row[ok])
        got += int(ok.sum())
        tries += 1
    uniform = np.concatenate(pts)[:n_points] if pts else np.zeros((0, dim))
    u_rows = np.concatenate(rows)[:n_points] if traj else None
    out, out_rows = [uniform], [u_rows]
    if len(uniform) and cover.R > 0:
        # boundary: scale xt radially onto V = alpha2(R) (V increases along rays for a
        # Lyapunov function with alpha1 <= V <= alpha2), by bisection on the factor
        xt = uniform[:, :n]
        lo_s = np.zeros(len(xt))
        hi_s = np.full(len(xt), 1.0)
        # grow hi until outside
        for _ in range(60):
            v = np.asarray(V_b(xt * hi_s[:, None]))
            grow = v <= cover.alpha2_R
            if not np.any(grow):
                break
            hi_s = np.where(grow, hi_s * 2, hi_s)
        for _ in range(60):
            mid = 0.5 * (lo_s + hi_s)
            v = np.asarray(V_b(xt * mid[:, None]))
            inside_m = v <= cover.alpha2_R * (1 - 1e-12)
            lo_s = np.where(inside_m, mid, lo_s)
            hi_s = np.where(inside_m, hi_s, mid)
        boundary = uniform.copy()
        boundary[:, :n] = xt * lo_s[:, None]
        out.append(boundary)
        out_rows.append(u_rows)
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
    w_rows = None
    if cover.kind == "ball":
        w_pts = [np.zeros(len(w_lo))]
        for j in range(len(w_lo)):
            for s in (-1, 1):
                e = np.zeros(len(w_lo))
                e[j] = s * cover.d * (1 - 1e-9)
                w_pts.append(e)
    elif traj:
        w_rows = np.arange(n_orbit)
        w_pts = list(cover.orbit_w)
    else:
        w_pts = list(np.array(np.meshgrid(*[[a, b] for a, b in zip(w_lo, w_hi)],
                                          indexing="ij")).reshape(len(w_lo), -1).T)
    combo = np.array([np.concatenate([x, w]) for x in extremes for w in w_pts])
    ok = np.asarray(inside_b(combo))
    out.append(combo[ok])
    if traj:
        out_rows.append(np.tile(w_rows, len(extremes))[ok])
    # the same extreme xt with random admissible w
    if len(uniform):
        k = min(len(uniform), 256)
        rnd = np.array([np.concatenate([x, uniform[i, n:]]) for x in extremes for i in range(k)])
        ok = np.asarray(inside_b(rnd))
        out.append(rnd[ok])
        if traj:
            out_rows.append(np.tile(u_rows[:k], len(extremes))[ok])
    points = np.concatenate(out)
    times = cover.orbit_t[np.concatenate(out_rows)] if traj else None
    return points, times
