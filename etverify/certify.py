"""A certified lower bound on every inter-event time of every trajectory from a region.

Given a region of initial states (a box of ``x(0)`` and a range of reference phases) and a
horizon, :func:`certify` returns ``T_certified`` with this guarantee: for every trajectory of
the event-triggered loop (eqn:xt_trig, eqn:trig_con, Remark rem:Li) that starts in the region,
every inter-event time ``t_{i+1} - t_i`` with ``t_i`` in ``[0, horizon]`` is at least
``T_certified`` (for an input with jumps, (A5), jump instants included; see below). The method
(docs/certify.md):

1. **Where events can happen.** Along any trajectory ``V(xt(t)) <= max(V(xt(0)), alpha2(r))``
   (Lemma lem:bounded: ``V`` decreases while ``||xt|| >= r`` by eqn:Vdot_neg, and stays below
   ``alpha2(r)`` inside the ball), events need ``||xt|| >= r``, and the reference is at its own
   state at time ``phi + t``. So every event state ``xi(t_i)`` lies in
   ``E = {V(xt) <= V_bar, ||xt|| >= r} x {reference states at times in [phi_lo, phi_hi + horizon]}``
   with ``V_bar`` a certified upper bound over the initial region. ``L_i <= L_0`` (both
   policies) and ``L_0 = L(||xt(t_0)||)`` with ``||xt(t_0)||`` in ``[r, R0_max]``; with the
   adaptive policy also ``L_i <= L(||xt(t_i)||)``. So ``L_i`` is bounded on each box of ``E``.
2. **No event for a while after one.** For a box ``B`` of event states, the flow with the
   control held at ``gamma(xi(t_i))`` (``xi(t_i)`` in ``B``) is enclosed over ``[0, T]`` by an
   interval Picard iteration (a box ``Z`` with ``B + [0, T] F(Z) subset Z`` contains every
   solution). Then ``|e_j(tau)| <= tau sup_Z |xi_j'|`` (mean value theorem; plus ``k J_v`` on
   the input's components for the at most ``k = floor(T / T_v) + 1`` jumps in the window) and
   ``||xt(tau)||`` lies in the norm range of ``Z``. If ``sup L^T |e| < inf sigma alpha3 / beta``
   over that range (or ``||xt|| < r`` throughout), the trigger cannot hold in ``(0, T]``: the
   next event is at least ``T`` later. The largest such ``T`` is found by bisection.
3. **Branch and bound.** ``E`` is covered by boxes (tracking error x reference-phase cells);
   the boxes with the smallest ``T`` are split until the budget is spent or the smallest ``T``
   is within ``rtol`` of the bound at the centre points (what no finer split can beat).
   ``T_certified`` is the minimum over the boxes.

Premises (checked elsewhere): the claimed ``L(R)`` satisfies eqn:lip_gamma on ``S(R)``
(``etverify bounds``) and ``V`` satisfies (A1); both are the paper's assumptions, on which the
decrease of ``V`` (step 1) rests.

For an input with jumps, a jump adds at most ``J_v`` to ``|e_v|``, which the check includes, so
the bound also covers events fired at a jump instant, provided ``T_certified < T_v``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from etverify import interval as iv
from etverify.errors import InputError
from etverify.inclusion import natural_inclusion
from etverify.interval import Interval
from etverify.lipschitz import _run_chunked

L_POLICIES = ("adaptive", "constant")
_CHUNK = 4096  # boxes per compiled evaluation


@dataclass(frozen=True)
class Region:
    """Initial states ``x(0)`` in the box ``[x0_lo, x0_hi]``, phases in ``[phase_lo, phase_hi]``,
    events with ``t_i`` in ``[0, horizon]``."""

    x0_lo: np.ndarray
    x0_hi: np.ndarray
    phase_lo: float
    phase_hi: float
    horizon: float

    def validated(self, n: int) -> Region:
        lo = np.asarray(self.x0_lo, np.float64).reshape(-1)
        hi = np.asarray(self.x0_hi, np.float64).reshape(-1)
        if lo.shape != (n,) or hi.shape != (n,) or not (np.all(np.isfinite(lo))
                                                        and np.all(np.isfinite(hi))):
            raise InputError("x0-box", f"{n} finite lower and {n} finite upper bounds",
                             (lo.tolist(), hi.tolist()))
        if np.any(lo > hi):
            raise InputError("x0-box", "lo <= hi in every coordinate", (lo.tolist(), hi.tolist()))
        if not (math.isfinite(self.phase_lo) and math.isfinite(self.phase_hi)
                and self.phase_lo <= self.phase_hi):
            raise InputError("phases", "finite lo <= hi", (self.phase_lo, self.phase_hi))
        if not (math.isfinite(self.horizon) and self.horizon > 0):
            raise InputError("horizon", "a finite number > 0", self.horizon)
        return Region(lo, hi, float(self.phase_lo), float(self.phase_hi), float(self.horizon))


@dataclass(frozen=True)
class CertifyResult:
    """``T_certified``: the certified bound (s); ``T_centres``: the smallest bound found at a
    point of the event-state set (no refinement of this method can certify more); ``box``: the
    box that attains ``T_certified``; the rest describe the enclosure and the work done."""

    T_certified: float
    T_centres: float
    box: dict
    boxes: int
    rounds: int
    converged: bool
    seconds: float
    V_bar: float
    R0_max: float
    L0_cap: np.ndarray
    policy: str
    covers: str
    premises: tuple[str, ...]
    notes: tuple[str, ...] = ()


# ================================================================ the model in z = (xt, xd, w)


class _Model:
    """Flow, ``xi`` and ``xi'`` in coordinates ``z = [xt; xd; w]`` with the control held."""

    def __init__(self, problem, reference):
        n = problem.n

        def v_of(w, mode):
            return reference.exo_output(w, mode)

        def zdot(z, u, mode):
            xt, xd, w = z[:n], z[n:2 * n], z[2 * n:]
            v = v_of(w, mode)
            xd_dot = reference.dynamics(xd, v)
            x_dot = problem.plant(xt + xd, u)
            return jnp.concatenate([x_dot - xd_dot, xd_dot, reference.exo_dynamics(w)])

        def control(z, mode):
            xt, xd, w = z[:n], z[n:2 * n], z[2 * n:]
            return problem.controller(jnp.concatenate([xt, xd, v_of(w, mode)]))

        def xi_dot(z, u, mode):
            dz = zdot(z, u, mode)
            w = z[2 * n:]
            _, v_dot = jax.jvp(lambda ww: v_of(ww, mode), (w,), (dz[2 * n:],))
            return jnp.concatenate([dz[:2 * n], v_dot])

        self.zdot = natural_inclusion(zdot)
        self.threshold = natural_inclusion(lambda s: problem.trigger_threshold(s))
        self.control = natural_inclusion(control)
        self.xi_dot = natural_inclusion(xi_dot)
        self.lipschitz = natural_inclusion(lambda R: problem.lipschitz(R))


# ================================================================ step 1: the event-state set


def _reference_rate_bound(problem, reference) -> np.ndarray:
    """``M_j >= sup |d/dt [xd; w]_j|`` over the reference box ``[xd; v]`` and the exosystem box."""
    n = problem.n
    r_lo, r_hi = (np.asarray(b, np.float64) for b in reference.bounds)
    w_lo, w_hi = (np.asarray(b, np.float64) for b in reference.exo_bounds)
    xd_I = Interval(jnp.asarray(r_lo[:n]), jnp.asarray(r_hi[:n]))
    v_I = Interval(jnp.asarray(r_lo[n:]), jnp.asarray(r_hi[n:]))
    w_I = Interval(jnp.asarray(w_lo), jnp.asarray(w_hi))
    fr = natural_inclusion(lambda xd, v: reference.dynamics(xd, v))(xd_I, v_I)
    fw = natural_inclusion(lambda w: reference.exo_dynamics(w))(w_I)
    return np.concatenate([np.asarray(fr.magnitude()), np.asarray(fw.magnitude())])


def mode_hull(reference, lo: float, hi: float, spacing: float = 1e-3) -> Interval:
    """The exosystem modes taken at times in ``[lo, hi]``, sampled at ``spacing`` (finer than
    any dwell time of the built-in inputs, so every mode that lasts longer is seen)."""
    if not reference.has_jumps:
        m = float(np.asarray(reference.initial(jnp.float64(lo))[2]))
        return Interval(jnp.float64(m), jnp.float64(m))
    spacing = min(spacing, 0.25 * reference.dwell_time)
    t = np.arange(lo, hi + spacing, spacing)
    modes = np.asarray(jax.jit(jax.vmap(lambda p: reference.initial(p)[2]))(jnp.asarray(t)))
    return Interval(jnp.float64(modes.min()), jnp.float64(modes.max()))


def _reference_cells(reference, n: int, rate: np.ndarray, th_lo, th_hi):
    """Enclosure of ``[xd; w]`` at reference times in ``[th_lo, th_hi]`` (per cell).

    With ``r_a = r(th_lo)``, ``r_b = r(th_hi)`` and ``|r_j'| <= M_j``, every ``r_j(theta)`` in
    the cell is within ``[(r_a + r_b - h M) / 2, (r_a + r_b + h M) / 2]``, ``h = th_hi - th_lo``
    (the two cones from the ends meet there). The ends are float evaluations of
    ``reference.initial``; a pad of ``1e-9 (1 + |r|)`` covers their rounding.
    """
    def state(theta):
        xd, w, _ = reference.initial(theta)
        return jnp.concatenate([xd, w])

    ra = jax.vmap(state)(th_lo)
    rb = jax.vmap(state)(th_hi)
    h = (th_hi - th_lo)[:, None]
    mid = 0.5 * (ra + rb)
    half = 0.5 * h * jnp.asarray(rate)[None, :]
    pad = 1e-9 * (1.0 + jnp.abs(mid))
    return mid - half - pad, mid + half + pad


def _cell_edges(lo: float, hi: float, cells: int) -> np.ndarray:
    """Edges of ``cells`` equal cells of ``[lo, hi]``; one degenerate cell if ``lo == hi``."""
    return np.array([lo, lo]) if hi == lo else np.linspace(lo, hi, cells + 1)


def _grid_boxes(lo: np.ndarray, hi: np.ndarray, counts) -> tuple[np.ndarray, np.ndarray]:
    """The boxes of a regular grid over ``[lo, hi]`` with ``counts[j]`` cells along axis ``j``."""
    edges = [np.linspace(a, b, k + 1) for a, b, k in zip(lo, hi, counts)]
    idx = np.stack(np.meshgrid(*[np.arange(k) for k in counts], indexing="ij"), -1)
    idx = idx.reshape(-1, len(counts))
    blo = np.stack([edges[j][idx[:, j]] for j in range(len(counts))], -1)
    bhi = np.stack([edges[j][idx[:, j] + 1] for j in range(len(counts))], -1)
    return blo, bhi


def initial_set_bounds(problem, reference, region: Region, rate: np.ndarray,
                       per_axis: int | None = None, phase_cells: int = 256):
    """Certified ``V_bar >= max(sup V(xt(0)), alpha2(r))`` and ``R0_max >= sup max(||xt(0)||, r)``
    over the region (a grid of ``x(0)`` boxes x phase cells, natural inclusions)."""
    n = problem.n
    per_axis = per_axis or max(2, int(round(4096 ** (1.0 / n))))
    counts = [per_axis if region.x0_hi[j] > region.x0_lo[j] else 1 for j in range(n)]
    xlo, xhi = _grid_boxes(region.x0_lo, region.x0_hi, counts)
    edges = _cell_edges(region.phase_lo, region.phase_hi, phase_cells)
    rlo, rhi = _reference_cells(reference, n, rate, jnp.asarray(edges[:-1]),
                                jnp.asarray(edges[1:]))
    sup_over = _kernels(problem, reference).initial_sup
    V0, R0 = (float(a) for a in sup_over(jnp.asarray(xlo), jnp.asarray(xhi), rlo, rhi))
    r = float(problem.r)
    a2r = float(natural_inclusion(problem.lyapunov.alpha2)(Interval(r, r)).upper)
    return max(V0, a2r), max(R0, r)


# ================================================================ step 2: T for one box


def _picard(model: _Model, B: Interval, U: Interval, mode: Interval, T, iterations: int = 8):
    """A box ``Z`` containing the flow from ``B`` over ``[0, T]`` (control ``U`` held), and
    whether the a priori test ``B + [0, T] F(Z) subset Z`` passed (else ``Z`` is not valid)."""
    span = Interval(jnp.zeros_like(T), T)

    def step(Z):
        F = model.zdot(Z, U, mode)
        return iv.add(B, iv.mul(span, F))

    Z = step(B)
    # Epsilon inflation (the usual 10 % of the width plus a tiny absolute term) so that the
    # contraction test can succeed.
    grow = 0.1 * Z.width() + 1e-12 * (1.0 + Z.magnitude())
    Z = Interval(Z.lower - grow, Z.upper + grow)

    def body(_, carry):
        zl, zu, ok = carry
        Zn = step(Interval(zl, zu))
        ok_now = ok | jnp.all((Zn.lower >= zl) & (Zn.upper <= zu))
        # Once valid, Zn (contained in the valid Z) is valid and tighter; before, widen.
        g = 0.1 * Zn.width() + 1e-12 * (1.0 + Zn.magnitude())
        wl = jnp.minimum(zl, Zn.lower - g)
        wu = jnp.maximum(zu, Zn.upper + g)
        return (jnp.where(ok_now, Zn.lower, wl), jnp.where(ok_now, Zn.upper, wu), ok_now)

    zl, zu, ok = jax.lax.fori_loop(0, iterations, body, (Z.lower, Z.upper, jnp.array(False)))
    return Interval(zl, zu), ok


def _no_trigger(model: _Model, problem, B: Interval, mode: Interval, Lcap, T,
                jump_size: float, dwell_time: float, threshold_low: Callable):
    """True where the trigger provably cannot hold at any ``tau`` in ``(0, T]`` after an event
    with state in ``B`` (coordinates ``z``) and ``L_i <= Lcap``."""
    n, r = problem.n, float(problem.r)
    U = model.control(B, mode)
    Z, ok = _picard(model, B, U, mode, T)
    rate = model.xi_dot(Z, U, mode).magnitude()
    e_mag = iv.round_up(T * rate * (1.0 + 4 * iv.EPS))
    if jump_size > 0:
        k = jnp.floor(T / dwell_time) + 1.0
        e_mag = e_mag.at[2 * n:].add(iv.round_up(k * jump_size * (1.0 + 4 * iv.EPS)))
    lhs = iv.round_up(jnp.sum(Lcap * e_mag) * (1.0 + (len(Lcap) + 4) * iv.EPS))
    s = iv.norm2(Z[:n])
    thr = threshold_low(jnp.maximum(s.lower, r), jnp.maximum(s.upper, r))
    return ok & ((lhs < thr) | (s.upper < r))


class ThresholdTable(NamedTuple):
    """Suffix minima of lower bounds of the threshold over geometric cells of ``[r, s_max]``."""

    edges: jnp.ndarray
    suffix: jnp.ndarray
    s_max: jnp.ndarray


def threshold_table(problem, s_max: float, cells: int = 4096) -> ThresholdTable:
    """The table read by :func:`threshold_lower`.

    The natural inclusion of ``sigma alpha3(s) / beta(s)`` over a wide interval loses the
    correlation of ``alpha3(s)`` and ``beta(s)`` (for the spring ``s^2 / s`` gives
    ``s_lo^2 / s_hi``), so the bound is read from a table: natural inclusions over geometric
    cells of ``[r, s_max]`` (a ratio of ``~1.002`` each) and their suffix minima.
    """
    r = float(problem.r)
    s_max = max(float(s_max), 2.0 * r)
    edges = np.geomspace(r, s_max, cells + 1)
    edges[0], edges[-1] = r, s_max
    g_I = natural_inclusion(lambda s: problem.trigger_threshold(s))
    low = np.asarray(jax.jit(lambda a, b: g_I(Interval(a, b)).lower)(
        jnp.asarray(edges[:-1]), jnp.asarray(edges[1:])))
    low = np.where(np.isnan(low), -np.inf, low)
    suffix = np.minimum.accumulate(low[::-1])[::-1]
    return ThresholdTable(jnp.asarray(edges), jnp.asarray(suffix), jnp.float64(s_max))


def threshold_lower(g_I: Callable, table: ThresholdTable, s_lo, s_hi):
    """A lower bound of the threshold over ``[s_lo, s_hi]`` (``s_lo >= r``): the suffix minimum
    at the cell containing ``s_lo``, a bound over ``[s_lo, s_max]`` (``g(s_lo)`` up to a cell
    for an increasing threshold); above ``s_max`` the natural inclusion ``g_I`` covers the rest.
    """
    cells = table.suffix.shape[0]
    k = jnp.clip(jnp.searchsorted(table.edges, s_lo, side="right") - 1, 0, cells - 1)
    low = table.suffix[k]
    tail = g_I(Interval(jnp.minimum(table.s_max, s_hi), jnp.maximum(table.s_max, s_hi))).lower
    return jnp.where(s_hi > table.s_max, jnp.minimum(low, tail), low)


class BoxParams(NamedTuple):
    """Runtime data of the per-box bound (arguments, so that one compilation serves all)."""

    L0_cap: jnp.ndarray
    mode_lo: jnp.ndarray
    mode_hi: jnp.ndarray
    rate: jnp.ndarray
    table: ThresholdTable


def _box_T_kernel(model: _Model, problem, reference, policy: str, iterations: int = 22,
                  T_min: float = 1e-9, T_max: float = 10.0):
    """Jitted ``(xt_lo, xt_hi, th_lo, th_hi, params) -> T`` for a batch of boxes: the largest
    ``T`` (bisection in ``log T`` over ``[T_min, T_max]``) certified by :func:`_no_trigger`;
    0 where even ``T_min`` is not."""
    n = problem.n
    jump = float(reference.jump_size) if reference.has_jumps else 0.0
    dwell = float(reference.dwell_time) if reference.has_jumps else math.inf

    def one(xlo, xhi, rlo, rhi, p: BoxParams):
        B = Interval(jnp.concatenate([xlo, rlo]), jnp.concatenate([xhi, rhi]))
        mode = Interval(p.mode_lo, p.mode_hi)
        s = iv.norm2(Interval(xlo, xhi))
        if policy == "adaptive":  # L_i <= min(L_0, L(||xt(t_i)||)), Remark rem:Li
            Lcap = jnp.minimum(p.L0_cap, model.lipschitz(Interval(s.lower, s.upper)).upper)
        else:  # L_i = L_0
            Lcap = p.L0_cap

        def threshold_low(a, b):
            return threshold_lower(model.threshold, p.table, a, b)

        def ok_at(T):
            return _no_trigger(model, problem, B, mode, Lcap, T, jump, dwell, threshold_low)

        lo_l, hi_l = jnp.log(T_min), jnp.log(T_max)

        def body(_, bounds):
            a, b = bounds
            m = 0.5 * (a + b)
            good = ok_at(jnp.exp(m))
            return jnp.where(good, m, a), jnp.where(good, b, m)

        # ``a`` only moves up where ``exp(a)`` passed, so ``a > log T_min`` certifies ``exp(a)``.
        a, _ = jax.lax.fori_loop(0, iterations, body, (lo_l, hi_l))
        return jnp.where(a > lo_l, jnp.exp(a), 0.0)

    @jax.jit
    def batch(xlo, xhi, th_lo, th_hi, params: BoxParams):
        rlo, rhi = _reference_cells(reference, n, params.rate, th_lo, th_hi)
        return jax.vmap(one, in_axes=(0, 0, 0, 0, None))(xlo, xhi, rlo, rhi, params)

    return batch


class _Kernels(NamedTuple):
    model: _Model
    box_T: dict  # policy -> jitted per-box bound, built on first use
    keep: Callable
    initial_sup: Callable


_KERNELS: dict = {}


def _kernels(problem, reference) -> _Kernels:
    """The jitted pieces for a problem and reference, built once per process (problems and
    references compare by identity), so repeated certificates compile once."""
    key = (problem, reference)
    if key in _KERNELS:
        return _KERNELS[key]
    n, r = problem.n, float(problem.r)
    model = _Model(problem, reference)
    V_I = natural_inclusion(problem.lyapunov.V)

    @jax.jit
    def keep(lo, hi, V_bar):
        def one(a, b):
            box = Interval(a, b)
            return (V_I(box).lower <= V_bar) & (iv.norm2(box).upper >= r)

        return jax.vmap(one)(lo, hi)

    @jax.jit
    def initial_sup(xlo, xhi, rlo, rhi):
        """Upper bounds of ``max V(xt)`` and ``max ||xt||`` over ``x(0)`` boxes minus
        reference cells."""
        def one_cell(dlo, dhi):
            xt = iv.sub(Interval(xlo, xhi), Interval(dlo[None, :n], dhi[None, :n]))
            Vs = jax.vmap(lambda a, b: V_I(Interval(a, b)).upper)(xt.lower, xt.upper)
            return jnp.max(Vs), jnp.max(iv.norm2(xt, axis=1).upper)

        Vm, Rm = jax.lax.map(lambda ab: one_cell(*ab), (rlo, rhi))
        return jnp.max(Vm), jnp.max(Rm)

    _KERNELS[key] = _Kernels(model, {}, keep, initial_sup)
    return _KERNELS[key]


def _box_T(problem, reference, policy: str) -> Callable:
    kernels = _kernels(problem, reference)
    if policy not in kernels.box_T:
        kernels.box_T[policy] = _box_T_kernel(kernels.model, problem, reference, policy)
    return kernels.box_T[policy]


# ================================================================ step 3: branch and bound


def _event_domain(problem, reference, V_bar: float, per_axis: int):
    """Boxes covering ``{V(xt) <= V_bar, ||xt|| >= r}`` (inside the ball
    ``||xt|| <= alpha1^{-1}(V_bar)``); boxes that provably miss it are dropped."""
    n = problem.n
    rho = float(natural_inclusion(problem.lyapunov.alpha1_inv)(Interval(V_bar, V_bar)).upper)
    rho = iv.up(rho * (1 + 1e-12))
    lo, hi = _grid_boxes(-rho * np.ones(n), rho * np.ones(n), [per_axis] * n)
    keep = _keep_fn(problem, reference, V_bar)(lo, hi)
    return lo[keep], hi[keep], rho


def _chunked(fn: Callable, chunk: int = 4096) -> Callable:
    """``fn`` (one output) over batches of any length in fixed-size padded chunks
    (:func:`etverify.lipschitz._run_chunked`), so that a jitted ``fn`` compiles once."""

    def call(*arrays):
        out = _run_chunked(lambda *a: (fn(*a),), [np.asarray(x) for x in arrays], chunk)
        return np.zeros(0) if out is None else out[0]

    return call


def _keep_fn(problem, reference, V_bar: float) -> Callable:
    """``(lo, hi) -> mask`` of the boxes that may meet ``{V <= V_bar, ||xt|| >= r}``."""
    keep = _kernels(problem, reference).keep
    vb = jnp.float64(V_bar)
    return lambda lo, hi: _chunked(lambda a, b: keep(a, b, vb))(lo, hi).astype(bool)


def _halves(lo: np.ndarray, hi: np.ndarray, axis: int):
    """The two halves of each box (rows of ``lo``, ``hi``) along ``axis``."""
    mid = 0.5 * (lo[:, axis] + hi[:, axis])
    hi_a, lo_b = hi.copy(), lo.copy()
    hi_a[:, axis] = mid
    lo_b[:, axis] = mid
    return (lo, hi_a), (lo_b, hi)


def _refine_near_ball(problem, reference, lo: np.ndarray, hi: np.ndarray, V_bar: float,
                      max_levels: int = 40):
    """Split boxes whose norm range is wide relative to their distance from the origin
    (``s_hi > 2 max(s_lo, r)``) into ``2^n`` until none is: near the r-ball the threshold is
    small, and a box reaching from ``r`` to far out would certify almost nothing."""
    n, r = problem.n, float(problem.r)
    keep = _keep_fn(problem, reference, V_bar)
    done_lo, done_hi = [], []
    for _ in range(max_levels):
        s_lo = np.sqrt(np.sum(np.where((lo <= 0) & (hi >= 0), 0.0,
                                       np.minimum(lo * lo, hi * hi)), 1))
        s_hi = np.sqrt(np.sum(np.maximum(lo * lo, hi * hi), 1))
        wide = (s_hi > 2.0 * np.maximum(s_lo, r)) & (np.max(hi - lo, 1) > 0.25 * r)
        done_lo.append(lo[~wide])
        done_hi.append(hi[~wide])
        lo, hi = lo[wide], hi[wide]
        if len(lo) == 0:
            break
        for axis in range(n):
            (a, b), (c, d) = _halves(lo, hi, axis)
            lo, hi = np.concatenate([a, c]), np.concatenate([b, d])
        alive = keep(lo, hi)
        lo, hi = lo[alive], hi[alive]
    done_lo.append(lo)
    done_hi.append(hi)
    return np.concatenate(done_lo), np.concatenate(done_hi)


def certify(problem, reference, region: Region, *, policy: str = "adaptive",
            budget_s: float = 300.0, max_rounds: int = 200, rtol: float = 0.02,
            split_batch: int = 2048, per_axis: int = 32, theta_cell: float = 0.25,
            progress: Callable[[str], None] | None = None) -> CertifyResult:
    """Certified lower bound on the inter-event times of all trajectories from ``region``.

    **Arguments:** ``policy``: the ``L`` update, ``"adaptive"`` (Remark rem:Li) or
    ``"constant"`` (``L_i = L_0``); ``budget_s``: wall-time budget of the branch and bound;
    ``rtol``: stop when the certified bound is within ``rtol`` of the bound at box centres;
    ``split_batch``: boxes split per round; ``per_axis``, ``theta_cell``: the first grid.

    **Returns:** a :class:`CertifyResult`. Raises :class:`InputError` for a bad region.
    """
    if policy not in L_POLICIES:
        raise InputError("L", f"one of {list(L_POLICIES)}", policy)
    if isinstance(reference, str):
        reference = problem.reference(reference)
    region = region.validated(problem.n)
    t_start = time.perf_counter()
    say = progress or (lambda _msg: None)
    n = problem.n
    kernels = _kernels(problem, reference)
    th_lo, th_hi = region.phase_lo, region.phase_hi + region.horizon
    mode_I = mode_hull(reference, th_lo, th_hi)
    rate = _reference_rate_bound(problem, reference)
    V_bar, R0_max = initial_set_bounds(problem, reference, region, rate)
    r = float(problem.r)
    L0_cap = np.asarray(kernels.model.lipschitz(Interval(r, R0_max)).upper, np.float64)
    say(f"event states: V(xt) <= {V_bar:.6g}, ||xt(t_0)|| <= {R0_max:.6g}")

    xlo, xhi, rho = _event_domain(problem, reference, V_bar, per_axis)
    xlo, xhi = _refine_near_ball(problem, reference, xlo, xhi, V_bar)
    edges = _cell_edges(th_lo, th_hi, max(1, int(math.ceil((th_hi - th_lo) / theta_cell))))
    X_lo = np.repeat(xlo, len(edges) - 1, axis=0)
    X_hi = np.repeat(xhi, len(edges) - 1, axis=0)
    T_lo = np.tile(edges[:-1], len(xlo))
    T_hi = np.tile(edges[1:], len(xlo))
    params = BoxParams(jnp.asarray(L0_cap), mode_I.lower, mode_I.upper, jnp.asarray(rate),
                       threshold_table(problem, 4.0 * rho))
    keep = _keep_fn(problem, reference, V_bar)
    box_T = _box_T(problem, reference, policy)
    evaluate = _chunked(lambda *a: box_T(*a, params), _CHUNK)

    def centre_T(a, b, c, d):
        m = 0.5 * (a + b)
        t = 0.5 * (c + d)
        return evaluate(m, m, t, t)

    if len(X_lo) == 0:  # cannot happen for V_bar >= alpha2(r); kept for odd user data
        raise InputError("region", "a region whose event-state set is not empty",
                         "no box of {V(xt) <= V_bar, ||xt|| >= r}")
    Ts = evaluate(X_lo, X_hi, T_lo, T_hi)
    scale = np.concatenate([np.full(n, 2 * rho / per_axis), [theta_cell]])
    upper = float(np.min(centre_T(X_lo, X_hi, T_lo, T_hi)[np.argsort(Ts)[:split_batch]]))
    rounds, converged = 0, False
    dims = n + 1
    while True:
        best = float(Ts.min())
        if best >= upper * (1.0 - rtol):
            converged = True
            break
        if rounds >= max_rounds or time.perf_counter() - t_start > budget_s:
            break
        rounds += 1
        k = min(max(1, split_batch // dims), len(Ts))
        pick = np.argpartition(Ts, k - 1)[:k]
        rest = np.ones(len(Ts), bool)
        rest[pick] = False
        # Try a split along every axis (tracking error and reference time) and keep the one
        # whose worse half certifies most: cheaper overall than always halving the widest.
        lo = np.concatenate([X_lo[pick], T_lo[pick, None]], 1)
        hi = np.concatenate([X_hi[pick], T_hi[pick, None]], 1)
        kids_lo, kids_hi = [], []
        for axis in range(dims):
            for half in _halves(lo, hi, axis):
                kids_lo.append(half[0])
                kids_hi.append(half[1])
        kl = np.concatenate(kids_lo)  # (2 dims k, dims): axis-major, then half, then box
        kh = np.concatenate(kids_hi)
        alive = keep(kl[:, :n], kh[:, :n])
        Tk = np.full(len(kl), np.inf)
        Tk[alive] = evaluate(kl[alive, :n], kh[alive, :n], kl[alive, n], kh[alive, n])
        Tk = Tk.reshape(dims, 2, k)
        score = Tk.min(1)  # (dims, k): the worse half of each split
        widths = ((hi - lo) / scale[None, :]).T  # tie-break: the widest axis
        score_tb = np.where(score >= score.max(0, keepdims=True) * (1 - 1e-9), widths, -1.0)
        axis = np.argmax(score_tb, 0)
        sel = (axis[None, :] * 2 + np.arange(2)[:, None]) * k + np.arange(k)[None, :]
        sel = sel.reshape(-1)
        sel = sel[alive[sel]]
        new_lo, new_hi, Tn = kl[sel], kh[sel], Tk.reshape(-1)[sel]
        if len(sel):
            cT = centre_T(new_lo[:, :n], new_hi[:, :n], new_lo[:, n], new_hi[:, n])
            upper = min(upper, float(cT.min()))
        X_lo = np.concatenate([X_lo[rest], new_lo[:, :n]])
        X_hi = np.concatenate([X_hi[rest], new_hi[:, :n]])
        T_lo = np.concatenate([T_lo[rest], new_lo[:, n]])
        T_hi = np.concatenate([T_hi[rest], new_hi[:, n]])
        Ts = np.concatenate([Ts[rest], Tn])
        if len(Ts) == 0:
            break
        say(f"round {rounds}: {len(Ts)} boxes, certified {float(Ts.min()):.6g} s, "
            f"centre bound {upper:.6g} s")
    i = int(np.argmin(Ts))
    notes = []
    covers = (f"every inter-event time t_(i+1) - t_i with t_i in [0, {region.horizon:g}] s of "
              f"every trajectory from the region, L_i {policy}")
    if reference.has_jumps:
        covers += (f"; events at jumps of v included (a jump adds at most J_v = "
                   f"{reference.jump_size:g} to |e_v|; jumps >= T_v = {reference.dwell_time:.4g} "
                   f"s apart)")
    premises = ("the claimed L(R) satisfies eqn:lip_gamma on S(R) for R <= R0_max "
                "(etverify bounds checks it)",
                "V, alpha1..alpha3, beta satisfy (A1) and eqn:beta for the continuous loop",
                "so V decreases wherever ||xt|| >= r (eqn:Vdot_neg): event states have "
                "V(xt) <= V_bar")
    box = {"xt_lo": X_lo[i].tolist(), "xt_hi": X_hi[i].tolist(),
           "reference_time_lo": float(T_lo[i]), "reference_time_hi": float(T_hi[i])}
    return CertifyResult(
        T_certified=float(Ts[i]), T_centres=float(upper), box=box, boxes=int(len(Ts)),
        rounds=rounds, converged=converged, seconds=time.perf_counter() - t_start,
        V_bar=V_bar, R0_max=R0_max, L0_cap=L0_cap, policy=policy, covers=covers,
        premises=premises, notes=tuple(notes))
