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
from etverify._config import kept_jit
from etverify._stored_kernels import content_key
from etverify.bounds import Interval, natural_inclusion, reference_state_cells, switches_in
from etverify.bounds import interval as iv
from etverify.certify._model import _Model
from etverify.loop import PeriodicTrigger, StaticTrigger, next_L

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


def _picard(model: _Model, B: Interval, U: Interval, mode: Interval, T, iterations: int = 8,
            dist=None):
    """A box ``Z`` containing the flow from ``B`` over ``[0, T]`` (control ``U`` held), and
    whether the a priori test ``B + [0, T] F(Z) subset Z`` passed (else ``Z`` is not valid).
    ``dist`` (an additive disturbance): half-widths ``|E| w_max`` added to ``xt'``."""
    span = Interval(jnp.zeros_like(T), T)

    def step(Z):
        F = model.zdot(Z, U, mode)
        if dist is not None:
            F = _widened(F, dist)
        return iv.add(B, iv.mul(span, F))

    return picard_fixed_point(step, B, iterations)


def _widened(F: Interval, dist) -> Interval:
    """``F + [-dist, dist]`` on the first ``len(dist)`` components (``xt'``), outward
    rounded: the rate of ``z`` or ``xi`` under an additive disturbance ``E w``."""
    pad = jnp.zeros(F.lower.shape[-1] - dist.shape[-1], jnp.float64)
    half = jnp.concatenate([dist, pad])
    return iv.add(F, Interval(-half, half))


def _held_box(model: _Model, B: Interval, mode: Interval, T, carried=None, dist=None):
    """``(U, Z, ok)``: the held control's box (``gamma`` over ``B``, widened by ``carried``
    in each component when given) and the Picard box of the flow from ``B`` over ``[0, T]``
    with it, ``ok`` its a priori test (:func:`_picard`)."""
    U = model.control(B, mode)
    if carried is not None:
        U = iv.add(U, Interval(-carried, carried))
    if dist is None:
        Z, ok = _picard(model, B, U, mode, T)
    else:
        Z, ok = _picard(model, B, U, mode, T, dist=dist)
    return U, Z, ok


def _no_trigger(model: _Model, problem, B: Interval, mode: Interval, Lcap, T,
                jump_size: float, dwell_time: float, threshold_low: Callable,
                rate_event=None, carried=None, held=None, switches=None, dist=None):
    """True where the trigger provably cannot hold at any ``tau`` in ``(0, T]`` after an event
    with state in ``B`` (coordinates ``z``) and ``L_i <= Lcap``.

    ``|e(tau)| <= tau sup_Z |xi'|`` (first order) and, where ``rate_event >= |xi'(0)|`` over
    ``B`` is given (inputs without jumps), also ``|e(tau)| <= tau |xi'(0)| + tau^2 / 2
    sup_Z |xi''|`` (Taylor with the integral remainder, ``xi'' = (d xi'/dz) z'`` along the
    held-control flow); the smaller of the two, per component.

    ``carried`` (PETC, a sample at which no event fired): an upper bound of ``L_i^T |e(0)|``
    at the start instead of ``e(0) = 0``. Then the held control lies within ``carried`` of
    ``gamma(xi(0))`` in each component (eqn:lip_gamma: ``|gamma(xi_i) - gamma(xi)| <=
    L_i^T |e|``) and ``L_i^T |e(tau)| <= carried + L_i^T tau sup_Z |xi'|``. ``held``: the
    :func:`_held_box` of the same arguments, when the caller has it already. ``switches``:
    an upper bound of the switches of the input in the window's reference times
    (:func:`etverify.bounds._reference.switches_in`); at most ``floor(T / T_v) + 1`` jumps
    are counted either way. ``dist``: an additive disturbance's half-widths ``|E| w_max`` on
    ``xt'``, in the Picard iteration and in ``xi'``; with ``rate_event`` (the nominal rate
    ``F`` at the event state) the second-order bound becomes ``tau |F(0)| + tau^2 / 2
    sup_Z |(dF/dz) (z' + [E w; 0])| + tau |E| w_max``: ``xi' = F(z, u) + [E w; 0]``, and
    ``F(z(s), u)``, not ``w``, is differentiated along the (absolutely continuous) flow, so a
    ``w`` with jumps is covered."""
    n, r = problem.n, float(problem.r)
    if dist is None:
        U, Z, ok = _held_box(model, B, mode, T, carried) if held is None else held
        rate = model.xi_dot(Z, U, mode).magnitude()
    else:
        U, Z, ok = _held_box(model, B, mode, T, carried, dist) if held is None else held
        rate = _widened(model.xi_dot(Z, U, mode), dist).magnitude()
    # Upper bounds in round-to-nearest (u = 2^-53, all terms >= 0): fl(fl(T rate) (1 + 8u)) >=
    # T rate (1 - u)^2 (1 + 8u) >= T rate, likewise for the jump term; the one unrounded
    # addition below (u), the products Lcap e_mag (u), their sum (gamma_{m-1}) and the final
    # product (u) lose at most a relative (m + 2) u + O(u^2) < 2 (m + 4) u, the factor applied.
    # The 1e-12 in _picard is epsilon inflation only: Z counts once the contraction test holds.
    e_mag = iv.round_up(T * rate * (1.0 + 4 * iv.EPS))
    if rate_event is not None and dist is not None:
        accel = model.xi_accel_disturbed(Z, U, mode, Interval(-dist, dist)).magnitude()
        # as below, with the disturbance's own term tau |E| w_max on xt (one more addition)
        first = iv.round_up(T * rate_event * (1.0 + 4 * iv.EPS))
        second = iv.round_up((0.5 * T * T) * accel * (1.0 + 6 * iv.EPS))
        third = iv.round_up(T * jnp.concatenate(
            [dist, jnp.zeros(first.shape[-1] - dist.shape[-1], jnp.float64)])
            * (1.0 + 4 * iv.EPS))
        taylor = iv.round_up((first + second + third) * (1.0 + 6 * iv.EPS))
        e_mag = jnp.where(jnp.isfinite(taylor), jnp.minimum(e_mag, taylor), e_mag)
    elif rate_event is not None:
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
        if switches is not None:  # no switch in the window's reference times: no jump
            k = jnp.minimum(k, switches)
        e_mag = e_mag.at[2 * n:].add(iv.round_up(k * jump_size * (1.0 + 4 * iv.EPS)))
    lhs = iv.round_up(jnp.sum(Lcap * e_mag) * (1.0 + (len(Lcap) + 4) * iv.EPS))
    if carried is not None:
        lhs = iv.round_up((lhs + carried) * (1.0 + 2 * iv.EPS))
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


def _padded(B: Interval, pad) -> Interval:
    """``B`` widened by ``[-pad, pad]`` on its first ``len(pad)`` components (outward)."""
    full = jnp.concatenate([pad, jnp.zeros(B.lower.shape[-1] - pad.shape[-1], jnp.float64)])
    return iv.add(B, Interval(-full, full))


def _no_trigger_measured(model: _Model, problem, B: Interval, mode: Interval, T,
                         jump_size: float, dwell_time: float, threshold_low: Callable,
                         p: BoxParams, policy: str, switches=None):
    """:func:`_no_trigger` for the loop with measurement noise and/or a transmission delay
    (docs/certify.md, "Under measurement noise and a delay"): ``B`` holds the true event states
    ``xi(t_i)``, the trigger and the controller see ``xi_m = xi + [n; 0]``.

    - The sample sent is ``xi_m(t_i)`` in ``B_m = B + [-n_max, n_max]`` (on ``xt``): the
      control is ``gamma(B_m)`` and, adaptive, ``L_i <= L(||xt_m(t_i)||)``.
    - The trigger sees ``e_m = e + (n(t_i) - n(t))`` on ``xt``: at most ``|e| + min(2 n_max,
      rate tau)``, and compares it with the threshold at ``||xt_m|| = ||xt + n||``.
    - A delay: until the update lands the previous control ``u_{i-1}`` acts. The previous
      event ended when ``L_{i-1}^T |xi_m(t_{i-1}) - xi_m(t_i)|`` reached the threshold (plus a
      jump of the noise or of ``v``): ``|u_{i-1} - gamma(xi_m(t_i))| <= C`` per component
      (eqn:lip_gamma), or ``u_{i-1} = 0`` before the first update. The flow is enclosed with
      the control anywhere in ``hull(gamma(B_m) + [-C, C], 0)`` over the whole window (a
      differential inclusion: any switching time), first-order bound of ``e`` only (``xi'``
      jumps where the update lands). That every event is such a crossing (no event at an
      arrival) holds when the bound exceeds ``Delta_max``: certify checks it.
    """
    n, r = problem.n, float(problem.r)
    m = p.meas
    B_m = B if m.noise is None else _padded(B, m.noise)
    s_event = iv.norm2(B_m[:n])
    U = model.control(B_m, mode)
    Lcap = next_L(policy, p.L0_cap, model.lipschitz(Interval(s_event.lower, s_event.upper)).upper)
    delayed = m.ceiling is not None
    if delayed:
        thr_up = threshold_upper(model.threshold, m.ceiling, jnp.maximum(s_event.lower, r),
                                 jnp.maximum(s_event.upper, r))
        C = iv.round_up((thr_up + m.carried_jumps) * (1.0 + 4 * iv.EPS))
        U_w = iv.add(U, Interval(-C, C))
        U = Interval(jnp.minimum(U_w.lower, 0.0), jnp.maximum(U_w.upper, 0.0))
    dist = p.dist
    Z, ok = _picard(model, B, U, mode, T, dist=dist)
    F = model.xi_dot(Z, U, mode)
    rate = (F if dist is None else _widened(F, dist)).magnitude()
    e_mag = iv.round_up(T * rate * (1.0 + 4 * iv.EPS))
    if not delayed and jump_size == 0 and model.smooth:
        # Taylor with the integral remainder, the control held at gamma(B_m): xi'(0) over B
        # with that control, xi'' along the flow (the disturbance's own term as in _no_trigger)
        first = iv.round_up(T * model.xi_dot(B, U, mode).magnitude() * (1.0 + 4 * iv.EPS))
        if dist is None:
            accel = model.xi_accel(Z, U, mode).magnitude()
            third = jnp.zeros_like(first)
        else:
            accel = model.xi_accel_disturbed(Z, U, mode, Interval(-dist, dist)).magnitude()
            third = iv.round_up(T * jnp.concatenate(
                [dist, jnp.zeros(first.shape[-1] - dist.shape[-1], jnp.float64)])
                * (1.0 + 4 * iv.EPS))
        second = iv.round_up((0.5 * T * T) * accel * (1.0 + 6 * iv.EPS))
        taylor = iv.round_up((first + second + third) * (1.0 + 6 * iv.EPS))
        e_mag = jnp.where(jnp.isfinite(taylor), jnp.minimum(e_mag, taylor), e_mag)
    if m.noise is not None:
        # n(t_i) - n(t): at most 2 n_max, and rate tau where the noise is continuous
        drift = jnp.minimum(2.0 * m.noise, m.noise_rate * T)
        e_mag = e_mag.at[:n].add(iv.round_up(drift * (1.0 + 4 * iv.EPS)))
    if jump_size > 0:
        k = jnp.floor(T / dwell_time) + 1.0
        if switches is not None:
            k = jnp.minimum(k, switches)
        e_mag = e_mag.at[2 * n:].add(iv.round_up(k * jump_size * (1.0 + 4 * iv.EPS)))
    lhs = iv.round_up(jnp.sum(Lcap * e_mag) * (1.0 + (len(Lcap) + 4) * iv.EPS))
    s = iv.norm2(Z[:n] if m.noise is None else _padded(Z[:n], m.noise))
    thr = threshold_low(jnp.maximum(s.lower, r), jnp.maximum(s.upper, r))
    return ok & ((lhs < thr) | (s.upper < r))


def _decrease_kept(model: _Model, problem, B: Interval, mode: Interval, T, carried,
                   held=None):
    """True where eqn:Vdot_neg provably holds at every ``tau`` in ``[0, T]`` with ``||xt|| >= r``
    after a PETC sample with state in ``B`` (PETC's period, :func:`_box_T_kernel`).

    ``carried`` bounds ``L_i^T |e|`` at the sample (``e = 0`` after an event); the held control
    ``gamma(xi_i)`` then lies within it of ``gamma(xi)`` in each component (eqn:lip_gamma,
    ``|gamma(xi_i) - gamma(xi)| <= L_i^T |e|``). Over the Picard box ``Z`` of the flow with any
    control in that set, the affine enclosure of ``Vdot + (1 - sigma) alpha3(||xt||)`` must be
    ``<= 0`` (or ``Z`` lie inside the r-ball). Jumps of ``v`` are inside the mode hull.
    ``held``: the :func:`_held_box` of the same arguments, when the caller has it already."""
    n, r = problem.n, float(problem.r)
    U, Z, ok = _held_box(model, B, mode, T, carried) if held is None else held
    margin = model.decrease_held(Z, U, mode)
    return ok & ((margin.upper <= 0.0) | (iv.norm2(Z[:n]).upper < r))


class ThresholdCeiling(NamedTuple):
    """Prefix maxima of upper bounds of PETC's checked threshold over geometric cells of
    ``[r, s_max]`` (:func:`threshold_upper`)."""

    edges: jnp.ndarray
    prefix: jnp.ndarray
    s_max: jnp.ndarray


def threshold_ceiling(problem, sigma_check: float, s_max: float,
                      cells: int = 4096) -> ThresholdCeiling:
    """The table read by :func:`threshold_upper` for ``sigma_check alpha3(s) / beta(s)``."""
    threshold = PeriodicTrigger(problem, 1.0, sigma_check).threshold
    edges, s_max, _, up = threshold_cells(problem, s_max, cells, threshold)
    return ThresholdCeiling(jnp.asarray(edges), jnp.asarray(np.maximum.accumulate(up)),
                            jnp.float64(s_max))


def threshold_upper(g_I: Callable, table: ThresholdCeiling, s_lo, s_hi):
    """An upper bound of the checked threshold over ``[s_lo, s_hi]`` (``s_lo >= r``): the
    prefix maximum at the cell containing ``s_hi``; above ``s_max`` the natural inclusion
    ``g_I`` over ``[s_max, s_hi]`` as well."""
    cells = table.prefix.shape[0]
    k = jnp.clip(jnp.searchsorted(table.edges, jnp.minimum(s_hi, table.s_max), side="right")
                 - 1, 0, cells - 1)
    up = table.prefix[k]
    tail = g_I(Interval(jnp.minimum(table.s_max, s_hi), jnp.maximum(table.s_max, s_hi))).upper
    return jnp.where(s_hi > table.s_max, jnp.maximum(up, tail), up)


def threshold_cells(problem, s_max: float, cells: int, threshold: Callable | None = None):
    """``(edges, s_max, lower, upper)``: natural inclusions of the threshold
    ``sigma alpha3(s) / beta(s)`` (eqn:trig_con's right side; or of ``threshold``) over
    geometric cells of ``[r, s_max]`` (``s_max`` at least ``2 r``); a NaN end becomes the safe
    infinity."""
    r = float(problem.r)
    s_max = max(float(s_max), 2.0 * r)
    edges = np.geomspace(r, s_max, cells + 1)
    edges[0], edges[-1] = r, s_max


    def build():
        g_I = natural_inclusion(threshold or StaticTrigger(problem).threshold)
        return jax.jit(lambda a, b: g_I(Interval(a, b)))

    # the problem's own threshold: one jitted inclusion per problem, not one per call (another
    # threshold is a fresh callable each time: not kept)
    fn = build() if threshold is not None else kernel("threshold_cells", problem, build=build)
    out = fn(jnp.asarray(edges[:-1]), jnp.asarray(edges[1:]))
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
    ceiling: ThresholdCeiling | None = None  # PETC's checked threshold (the period bound)
    L_floor: jnp.ndarray | None = None  # PETC: a lower bound of every L_i (inf L over [r, rho])
    switches: tuple | None = None  # the input's switch brackets (_event_set.switch_brackets)
    dist: jnp.ndarray | None = None  # an additive disturbance: |E| w_max on xt' (rounded up)
    meas: MeasuredParams | None = None  # measurement noise and a transmission delay


class MeasuredParams(NamedTuple):
    """What the per-box bound needs of measurement noise and a transmission delay
    (:func:`_no_trigger_measured`); a field that is None is absent (its code is not built).

    ``noise``: ``(n,)`` bounds ``|n_j| <= noise_j`` on the measured plant state; ``noise_rate``:
    a bound of ``|n_j'|`` where the noise is continuous (inf: it may jump); ``ceiling``: the
    upper bounds of ``sigma alpha3 / beta`` (a delay: the error of the control in flight at
    the event); ``carried_jumps``: what a jump adds to ``L^T |e|`` at an event (a jump of the
    noise, of ``v``, weighted by ``L_0``'s cap, which bounds ``L_{i-1}``), rounded up."""

    noise: jnp.ndarray | None = None
    noise_rate: jnp.ndarray | None = None
    ceiling: ThresholdCeiling | None = None
    carried_jumps: jnp.ndarray | None = None


T_MAX = 10.0  # the longest T the per-box bisection tries (seconds)
# A box's T with a known certified lower end (its parent's) is bisected over [known, this x
# known]: a split box's halves certify a little more than it, rarely twice as much.
KNOWN_SPAN = 2.0


def _box_T_kernel(model: _Model, problem, reference, policy: str, iterations: int = 22,
                  T_min: float = 1e-9, T_max: float = T_MAX, sigma_check: float | None = None):
    """Jitted ``(xt_lo, xt_hi, th_lo, th_hi, known, params) -> T`` for a batch of boxes: the
    largest ``T`` (bisection in ``log T`` over ``[T_min, T_max]``, or over ``[known,
    KNOWN_SPAN known]`` where ``known > T_min``: a ``T`` already certified for the box, e.g.
    its parent's) certified by :func:`_no_trigger`; 0 where even ``T_min`` is not (``known``
    where nothing above it is).

    With ``sigma_check`` (PETC checking eqn:trig_con with ``sigma_check`` at the samples,
    ``params.ceiling`` its table) the boxes hold sample states, and ``T`` is a period for
    which eqn:Vdot_neg (with the problem's ``sigma``) holds over ``[0, T]`` after the sample
    (:func:`_decrease_kept`), whether the sample fired or not: a sample without event has
    ``L_i^T |e| < sigma_check alpha3(s) / beta(s)``; one with an event has ``e = 0``, which
    that covers. Where the margin's enclosure is too wide (far out, where cubic terms grow),
    eqn:trig_con's sufficient condition with ``sigma`` (:func:`_no_trigger` with ``carried``,
    ``L_i`` bounded by :func:`_carried_L`) may prove it instead."""
    n = problem.n
    check_I = (natural_inclusion(PeriodicTrigger(problem, 1.0, sigma_check).threshold)
               if sigma_check is not None else None)
    jump = float(reference.jump_size) if reference.has_jumps else 0.0
    dwell = float(reference.dwell_time) if reference.has_jumps else math.inf

    def one(xlo, xhi, rlo, rhi, tlo, thi, known, p: BoxParams):
        B = Interval(jnp.concatenate([xlo, rlo]), jnp.concatenate([xhi, rhi]))
        mode = Interval(p.mode_lo, p.mode_hi)
        s = iv.norm2(Interval(xlo, xhi))
        # adaptive: L_i <= min(L_0, L(||xt(t_i)||)) (Remark rem:Li); constant: L_i = L_0
        Lcap = next_L(policy, p.L0_cap, model.lipschitz(Interval(s.lower, s.upper)).upper)

        def threshold_low(a, b):
            return threshold_lower(model.threshold, p.table, a, b)

        # |xi'(0)| over B, once per box (the second-order bound; inputs without jumps and a
        # smooth closed loop only: a jump of v or of xi' in the window breaks the expansion)
        # (under an additive disturbance, ``p.dist``, the nominal rate F at the event state:
        # _no_trigger adds the disturbance's term)
        rate_event = (model.xi_rate_event(B, mode).magnitude()
                      if jump == 0 and model.smooth else None)
        if sigma_check is not None:
            # L_i^T |e| < sigma_check alpha3 / beta at the sample (s >= r there), as the
            # engine evaluates it in floating point: 1e-12 relative covers that rounding.
            r = float(problem.r)
            carried = iv.round_up(threshold_upper(check_I, p.ceiling, jnp.maximum(s.lower, r),
                                                  jnp.maximum(s.upper, r)) * (1.0 + 1e-12))

            L_carried = _carried_L(model, policy, p, s, carried, n, r)

            def ok_at(T):
                # either proves eqn:Vdot_neg over [0, T]: the margin itself, or eqn:trig_con's
                # sufficient condition (which rests on the decrease premise as well); both
                # over one held-control enclosure. Jumps of v before the sample are in e(kh),
                # so in ``carried``: only the switches the sample interval's reference times
                # [theta, theta + T] meet add J_v, as in an event's window
                k = None if p.switches is None else switches_in(p.switches, tlo, thi + T)
                held = _held_box(model, B, mode, T, carried)
                return (_decrease_kept(model, problem, B, mode, T, carried, held)
                        | _no_trigger(model, problem, B, mode, L_carried, T, jump, dwell,
                                      threshold_low, None, carried, held, switches=k))
        elif p.meas is not None:
            def ok_at(T):
                k = None if p.switches is None else switches_in(p.switches, tlo, thi + T)
                return _no_trigger_measured(model, problem, B, mode, T, jump, dwell,
                                            threshold_low, p, policy, switches=k)
        else:
            def ok_at(T):
                # an event at reference time theta in [tlo, thi]: its window [theta, theta + T]
                k = None if p.switches is None else switches_in(p.switches, tlo, thi + T)
                if p.dist is not None:
                    return _no_trigger(model, problem, B, mode, Lcap, T, jump, dwell,
                                       threshold_low, rate_event, switches=k, dist=p.dist)
                return _no_trigger(model, problem, B, mode, Lcap, T, jump, dwell,
                                   threshold_low, rate_event, switches=k)

        # A known certified T (a parent box's: it holds for every state of the box) starts
        # the bracket at [known, KNOWN_SPAN known]; the bisection stops at the full range's
        # final width (``iterations`` halvings of [log T_min, log T_max]), so a known start
        # costs fewer steps for the same relative precision.
        lo_l, hi_l = jnp.log(T_min), jnp.log(T_max)
        tol = (hi_l - lo_l) * 0.5 ** iterations * (1.0 + 1e-6)  # rounding of the halvings
        has_known = known > T_min
        a0 = jnp.where(has_known, jnp.log(jnp.where(has_known, known, T_min)), lo_l)
        b0 = jnp.where(has_known, jnp.minimum(a0 + math.log(KNOWN_SPAN), hi_l), hi_l)

        def body(bounds):
            a, b, _ = bounds
            m = 0.5 * (a + b)
            good = ok_at(jnp.exp(m))
            return jnp.where(good, m, a), jnp.where(good, b, m), good | bounds[2]

        # ``a`` only moves up where ``exp(a)`` passed (``moved``); unmoved, ``a`` is the known
        # bound (returned as given: ``exp(log known)`` may round above it) or ``log T_min``.
        a, _, moved = jax.lax.while_loop(lambda c: c[1] - c[0] > tol, body,
                                         (a0, b0, jnp.bool_(False)))
        return jnp.where(moved, jnp.exp(a), jnp.where(has_known, known, 0.0))

    def batch(xlo, xhi, th_lo, th_hi, known, params: BoxParams):
        rlo, rhi = reference_state_cells(reference, n, params.rate, th_lo, th_hi)
        return jax.vmap(one, in_axes=(0, 0, 0, 0, 0, 0, 0, None))(xlo, xhi, rlo, rhi, th_lo,
                                                                 th_hi, known, params)

    return kept_jit(batch, keep=content_key("certify box T", problem, reference, policy,
                                            iterations, T_min, T_max, sigma_check,
                                            whole_problem=True))


def _carried_L(model: _Model, policy: str, p: BoxParams, s: Interval, carried, n: int,
               r: float):
    """An upper bound of ``L_i`` at a PETC sample without event, ``L_i`` chosen at an earlier
    event ``t_i``: ``L_0`` for the constant policy. For the adaptive one also
    ``L_i <= L(||xt(t_i)||)`` with ``r <= ||xt(t_i)|| <= ||xt|| + ||e_xt||``
    (``e_xt = xt(t_i) - xt``), and ``|e_j| <= carried / L_floor_j`` since
    ``L_i^T |e| < carried`` and every ``L_i >= L_floor`` (each ``L_j`` is an ``L(||xt||)`` at
    an event state, ``||xt||`` in ``[r, rho]``). ``L`` over ``[r, reach]`` and its floor over
    ``[r, rho]`` are natural inclusions, so a claimed ``L`` that decreases somewhere is covered
    (``L(reach)`` alone and ``L(r)`` as the floor assumed it non-decreasing).
    """
    if policy != "adaptive":
        return p.L0_cap
    per = iv.round_up(carried / p.L_floor[:n] * (1.0 + 2 * iv.EPS))
    reach = iv.round_up(s.upper + iv.round_up(jnp.sqrt(jnp.sum(per * per)) * (1.0 + 8 * iv.EPS)))
    L_here = model.lipschitz(Interval(jnp.minimum(r, reach), reach)).upper
    return jnp.where(jnp.all(jnp.isfinite(L_here)), next_L(policy, p.L0_cap, L_here), p.L0_cap)


class _Kernels(NamedTuple):
    model: _Model
    keep: Callable
    initial_sup: Callable


def _kernels(problem, reference) -> _Kernels:
    """The jitted pieces for a problem and reference, built once (problems and references
    compare by identity; kept in the kernel cache), so repeated certificates compile once."""
    return kernel("certify", problem, reference, build=lambda: _build_kernels(problem, reference))


def interval_model(problem, reference) -> _Model:
    """The interval model of the closed loop of ``problem`` and ``reference`` that the
    per-box bound uses (built once: the kernel cache)."""
    return _kernels(problem, reference).model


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


def box_bound_kernel(problem, reference, policy: str, sigma_check: float | None = None) -> Callable:
    """The jitted per-box bound of one L policy (with ``sigma_check``: PETC's period bound,
    bisected over ``[1e-6, 1]`` s to a relative 1e-3: each step costs two enclosures), built on
    first use: ``(xt_lo, xt_hi, th_lo, th_hi, params, known=None) -> T``, ``known`` (per box,
    optional) a ``T`` already certified for the box, where its bisection starts."""
    petc = {} if sigma_check is None else {"iterations": 14, "T_min": 1e-6, "T_max": 1.0}
    box_T = kernel("certify_box_T", problem, reference, policy, sigma_check,
                   build=lambda: _box_T_kernel(_kernels(problem, reference).model, problem,
                                               reference, policy, sigma_check=sigma_check,
                                               **petc))

    def call(xt_lo, xt_hi, th_lo, th_hi, params, known=None):
        if known is None:
            known = np.zeros(np.shape(th_lo), np.float64)
        return box_T(xt_lo, xt_hi, th_lo, th_hi, known, params)

    return call
