"""Step 2 of certify: the largest ``T`` for one box of event states (Picard enclosure of the held-
control flow, the trigger's threshold).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from etverify._cache import kernel
from etverify.bounds import interval as iv
from etverify.bounds._interpreter import natural_inclusion
from etverify.bounds._interval_ops import Interval
from etverify.certify._event_set import _reference_cells
from etverify.certify._model import _Model
from etverify.loop import StaticTrigger, next_L

# ================================================================ step 2: T for one box


def picard_fixed_point(step: Callable, start: Interval, iterations: int = 8):
    """A box ``Z`` with ``step(Z) subset Z`` (the a priori test of an interval Picard
    iteration, ``step(Z) = B + [0, T] F(Z)``), iterated from ``step(start)`` with epsilon
    inflation, and whether the test passed (else ``Z`` is not valid)."""
    Z = step(start)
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


def _picard(model: _Model, B: Interval, U: Interval, mode: Interval, T, iterations: int = 8):
    """A box ``Z`` containing the flow from ``B`` over ``[0, T]`` (control ``U`` held), and
    whether the a priori test ``B + [0, T] F(Z) subset Z`` passed (else ``Z`` is not valid)."""
    span = Interval(jnp.zeros_like(T), T)

    def step(Z):
        F = model.zdot(Z, U, mode)
        return iv.add(B, iv.mul(span, F))

    return picard_fixed_point(step, B, iterations)


def _no_trigger(model: _Model, problem, B: Interval, mode: Interval, Lcap, T,
                jump_size: float, dwell_time: float, threshold_low: Callable,
                rate_event=None):
    """True where the trigger provably cannot hold at any ``tau`` in ``(0, T]`` after an event
    with state in ``B`` (coordinates ``z``) and ``L_i <= Lcap``.

    ``|e(tau)| <= tau sup_Z |xi'|`` (first order) and, where ``rate_event >= |xi'(0)|`` over
    ``B`` is given (inputs without jumps), also ``|e(tau)| <= tau |xi'(0)| + tau^2 / 2
    sup_Z |xi''|`` (Taylor with the integral remainder, ``xi'' = (d xi'/dz) z'`` along the
    held-control flow); the smaller of the two, per component."""
    n, r = problem.n, float(problem.r)
    U = model.control(B, mode)
    Z, ok = _picard(model, B, U, mode, T)
    rate = model.xi_dot(Z, U, mode).magnitude()
    # Upper bounds in round-to-nearest (u = 2^-53, all terms >= 0): fl(fl(T rate) (1 + 8u)) >=
    # T rate (1 - u)^2 (1 + 8u) >= T rate, likewise for the jump term; the one unrounded
    # addition below (u), the products Lcap e_mag (u), their sum (gamma_{m-1}) and the final
    # product (u) lose at most a relative (m + 2) u + O(u^2) < 2 (m + 4) u, the factor applied.
    # The 1e-12 in _picard is epsilon inflation only: Z counts once the contraction test holds.
    e_mag = iv.round_up(T * rate * (1.0 + 4 * iv.EPS))
    if rate_event is not None:
        accel = model.xi_accel(Z, U, mode).magnitude()
        # Each product and the sum rounded to nearest (<= 3 roundings of u on each term),
        # covered by the factors (1 + 8u) as above; 0.5 T^2 exact up to one rounding.
        first = iv.round_up(T * rate_event * (1.0 + 4 * iv.EPS))
        second = iv.round_up((0.5 * T * T) * accel * (1.0 + 6 * iv.EPS))
        taylor = iv.round_up((first + second) * (1.0 + 4 * iv.EPS))
        # a NaN or inf enclosure (overflow far out) leaves the first-order bound
        e_mag = jnp.where(jnp.isfinite(taylor), jnp.minimum(e_mag, taylor), e_mag)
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
    edges, s_max, low, _ = threshold_cells(problem, s_max, cells)
    suffix = np.minimum.accumulate(low[::-1])[::-1]
    return ThresholdTable(jnp.asarray(edges), jnp.asarray(suffix), jnp.float64(s_max))


def threshold_cells(problem, s_max: float, cells: int):
    """``(edges, s_max, lower, upper)``: natural inclusions of the threshold
    ``sigma alpha3(s) / beta(s)`` (eqn:trig_con's right side) over geometric cells of
    ``[r, s_max]`` (``s_max`` at least ``2 r``); a NaN end becomes the safe infinity."""
    r = float(problem.r)
    s_max = max(float(s_max), 2.0 * r)
    edges = np.geomspace(r, s_max, cells + 1)
    edges[0], edges[-1] = r, s_max
    g_I = natural_inclusion(StaticTrigger(problem).threshold)
    out = jax.jit(lambda a, b: g_I(Interval(a, b)))(jnp.asarray(edges[:-1]),
                                                     jnp.asarray(edges[1:]))
    low, up = np.asarray(out.lower), np.asarray(out.upper)
    return (edges, s_max, np.where(np.isnan(low), -np.inf, low),
            np.where(np.isnan(up), np.inf, up))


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
        # adaptive: L_i <= min(L_0, L(||xt(t_i)||)) (Remark rem:Li); constant: L_i = L_0
        Lcap = next_L(policy, p.L0_cap, model.lipschitz(Interval(s.lower, s.upper)).upper)

        def threshold_low(a, b):
            return threshold_lower(model.threshold, p.table, a, b)

        # |xi'(0)| over B, once per box (the second-order bound; inputs without jumps and a
        # smooth closed loop only: a jump of v or of xi' in the window breaks the expansion)
        rate_event = (model.xi_rate_event(B, mode).magnitude()
                      if jump == 0 and model.smooth else None)

        def ok_at(T):
            return _no_trigger(model, problem, B, mode, Lcap, T, jump, dwell, threshold_low,
                               rate_event)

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
    keep: Callable
    initial_sup: Callable


def _kernels(problem, reference) -> _Kernels:
    """The jitted pieces for a problem and reference, built once (problems and references
    compare by identity; kept in the kernel cache), so repeated certificates compile once."""
    return kernel("certify", problem, reference, build=lambda: _build_kernels(problem, reference))


def _build_kernels(problem, reference) -> _Kernels:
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

    return _Kernels(model, keep, initial_sup)


def _box_T(problem, reference, policy: str) -> Callable:
    """The jitted per-box bound of one L policy, built on first use."""
    return kernel("certify_box_T", problem, reference, policy, build=lambda: _box_T_kernel(
        _kernels(problem, reference).model, problem, reference, policy))
