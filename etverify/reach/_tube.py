"""A certified enclosure of what the event-triggered loop reaches from a region: the tube of
``xt(t)`` by time window, the event states by window and a settling time ``T_entry``.

The enclosure rests on Lyapunov's decrease along the event-triggered loop (eqn:Vdot_neg):
while ``||xt|| >= r`` after ``t_0``, the trigger keeps ``beta L_i^T |e| <= sigma alpha3``, so
with (A1) ``Vdot <= -(1 - sigma) alpha3(||xt||) <= -g(V)``, ``g(V) = (1 - sigma)
alpha3(alpha2^{-1}(V))``; inside the r-ball (and before ``t_0``) ``V <= alpha2(r)``. So every
trajectory has ``V(xt(t)) <= max(Vb(t), alpha2(r))`` where ``Vb`` is the comparison solution
``Vb' = -g(Vb)`` from ``Vb(0) = sup V(xt(0))`` over the region, enclosed from above on a time
grid (:func:`_comparison_bound`). A trajectory that has not entered the r-ball by ``t`` was
outside it on all of ``[0, t]`` (``t_0 = 0``), so ``alpha1(r) <= V(xt(t)) <= Vb(t)``: every
trajectory has entered once ``Vb(t) < alpha1(r)``, which gives ``T_entry``. The event
boxes are the tube's box times the reference's cone boxes over the window's reference times.

The bound is sound and region-wide but loose: the decay rate is ``(1 - sigma) a /
lambda_max(P) = 0.049 / s`` for the spring, so ``T_entry`` is about 330 s on the built-in
region (observed: 6.76 s). ``decay=`` intersects it with a certified decay rate of another
quadratic ``W`` (etverify/reach/_decay.py; ``etverify reach`` computes one). ``cells=``
adds the set-valued simulation of etverify/reach/_tube_sim.py (intersected with this
bound), which is not yet tight (see its doc).

It needs (A1) as stated (``Vdot <= -alpha3`` with the control continuous), which gives
eqn:Vdot_neg's margin ``(1 - sigma) alpha3`` under the trigger; certify's decrease premise
(``D_sigma <= 0``) is weaker and does not give a rate. See docs/reach.md.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from etverify._config import require_x64
from etverify.bounds import Interval, natural_inclusion
from etverify.bounds import interval as iv
from etverify.bounds import reference_rates as _reference_rate_bound
from etverify.bounds import reference_state_cells as _reference_cells
from etverify.certify import Region
from etverify.errors import InputError
from etverify.loop import L_POLICIES

WINDOW = 0.01  # s, the tube's time windows
_REF_CELLS = 64  # reference-time cells per window (their boxes' hull is the window's)
_ENTRY_STEP = 0.05  # s, the comparison solution's grid past the horizon (for T_entry)
_ENTRY_MAX = 1.0e4  # s, T_entry past this is reported as inf


class Tube(NamedTuple):
    """The certified enclosure of the loop's transient (docs/reach.md).

    - ``t_lo``, ``t_hi``: ``(W,)`` window ends, covering ``[0, horizon]``;
    - ``xt_lo``, ``xt_hi``: ``(W, n)`` a box holding every trajectory's ``xt(t)`` for ``t`` in
      the window; ``xt_norm_hi``: ``(W,)`` an upper bound on ``||xt(t)||`` there;
    - ``event_lo``, ``event_hi``: ``(W, n + p)`` a box of the event states
      ``z = [xt; xd; w]`` (tracking error, reference state, exosystem state: certify's
      coordinates, ``p = n + len(w)``) at events in the window; rows of NaN where no event
      can occur in the window;
    - ``t_entry``: every trajectory has entered the r-ball (``||xt|| < r``) by ``t_entry``
      (``inf`` if not proven);
    - ``cells``: cells of the region used; ``complete``: False when the budget stopped the
      computation (then the enclosure is not a proof).
    """

    t_lo: np.ndarray
    t_hi: np.ndarray
    xt_lo: np.ndarray
    xt_hi: np.ndarray
    xt_norm_hi: np.ndarray
    event_lo: np.ndarray
    event_hi: np.ndarray
    t_entry: float
    cells: int
    complete: bool


def trigger_rule(trigger) -> str:
    """The rule's name from a name or a :class:`~etverify.loop.TriggerSpec`."""
    return str(getattr(trigger, "rule", trigger))


def reach_tube(problem, reference, region: Region, *, trigger="static",
               L_policy: str = "adaptive", horizon: float | None = None,
               budget_s: float = 600.0,
               progress: Callable[[str], None] | None = None,
               cells: tuple[int, int] | None = None, decay=None) -> Tube:
    """The certified tube, event states and settling time of the event-triggered loop from
    every ``x(0)`` in ``region``'s box and every reference phase in its range.

    **Arguments:** ``problem``, ``reference`` (a :class:`~etverify.Reference` or a name),
    ``region`` (:class:`~etverify.certify.Region`; its horizon is used when
    ``horizon`` is None), ``trigger`` (``"static"`` or a trigger spec of that rule: the
    argument rests on eqn:trig_con), ``L_policy`` (``"adaptive"`` or ``"constant"``: both
    keep eqn:trig_con, so the enclosure holds for both), ``budget_s`` (wall seconds),
    ``progress(msg)`` (called with a one-line status), ``cells``: ``(per_axis, phase_cells)``
    of the set-valued simulation's grid (etverify/reach/_tube_sim.py), intersected with
    the Lyapunov bound; default ``(0, 0)``: the Lyapunov bound alone (the set-valued
    simulation loses its cells within tens of milliseconds of the spring's transient and
    compiles for minutes: see that module's doc); ``decay``: a proved
    :class:`~etverify.reach.DecayRate` of this region, whose bound is intersected with the
    Lyapunov one (etverify/reach/_decay.py).

    **Returns:** a :class:`Tube`. It rests on (A1) and the claimed ``L(R)`` (through
    eqn:Vdot_neg) and on ``beta`` (eqn:beta), the premises certify checks.
    """
    require_x64()
    say = progress or (lambda _msg: None)
    t_start = time.perf_counter()
    if trigger_rule(trigger) != "static":
        raise InputError("trigger", "static (the enclosure rests on eqn:trig_con)",
                         trigger_rule(trigger))
    if L_policy not in L_POLICIES:
        raise InputError("L", f"one of {list(L_POLICIES)}", L_policy)
    if isinstance(reference, str):
        reference = problem.reference(reference)
    horizon = float(region.horizon if horizon is None else horizon)
    region = Region(region.x0_lo, region.x0_hi, region.phase_lo, region.phase_hi,
                    horizon).validated(problem.n)
    if not (isinstance(budget_s, (int, float)) and budget_s > 0):
        raise InputError("budget", "a number of seconds > 0", budget_s)

    say("reach tube: initial set")
    from etverify.certify import initial_set_bounds  # certify's step 1, shared

    rate = _reference_rate_bound(problem, reference)
    V0, _ = initial_set_bounds(problem, reference, region, rate)
    t_lo, t_hi = window_edges(horizon, WINDOW)
    say(f"reach tube: Lyapunov bound over {len(t_lo)} windows")
    V_win, t_entry = _comparison_bound(problem, V0, t_lo)
    norm_hi, xt_half = _sublevel_box(problem, V_win)
    if decay is not None and decay.proved:
        norm_hi, xt_half, t_entry = _with_decay(problem, decay, t_lo, norm_hi, xt_half, t_entry)
    ref_lo, ref_hi = reference_windows(problem, reference, rate, region, t_lo, t_hi)
    r = float(problem.r)
    xt_lo, xt_hi = -xt_half, xt_half
    events = norm_hi >= r  # events need ||xt|| >= r
    ev_lo = np.where(events[:, None], np.concatenate([xt_lo, ref_lo], 1), np.nan)
    ev_hi = np.where(events[:, None], np.concatenate([xt_hi, ref_hi], 1), np.nan)
    lyap = Tube(t_lo, t_hi, xt_lo, xt_hi, norm_hi, ev_lo, ev_hi, float(t_entry), cells=1,
                complete=True)
    per_axis, phase_cells = (0, 0) if cells is None else cells
    if per_axis <= 0:
        return lyap
    left = budget_s - (time.perf_counter() - t_start)
    tube = _with_cells(problem, reference, region, L_policy, lyap, rate, per_axis,
                       phase_cells, left, say)
    say(f"reach tube: done in {time.perf_counter() - t_start:.1f} s, "
        f"T_entry {tube.t_entry:.4g} s")
    return tube


def _with_cells(problem, reference, region: Region, policy: str, lyap: Tube, rate,
                per_axis: int, phase_cells: int, budget_s: float, say) -> Tube:
    """The set-valued simulation over a grid of cells (etverify/reach/_tube_sim.py), each
    window's enclosure the hull over the cells, intersected with the Lyapunov tube (both
    hold); a window where some cell was lost keeps the Lyapunov tube's."""
    from etverify.reach import _tube_sim as sim

    t_start = time.perf_counter()
    cfg = sim.SimConfig(policy=policy)
    per_window = int(round(WINDOW / cfg.step))
    W = len(lyap.t_lo)
    X_lo, X_hi, p_idx, edges = sim.cell_grid(region.x0_lo, region.x0_hi, per_axis,
                                             region.phase_lo, region.phase_hi, phase_cells)
    ref0_lo, ref0_hi = _reference_cells(reference, problem.n, rate, jnp.asarray(edges[:-1]),
                                        jnp.asarray(edges[1:]))
    ref0_lo, ref0_hi = np.asarray(ref0_lo)[p_idx], np.asarray(ref0_hi)[p_idx]
    say(f"reach tube: reference tables ({len(edges) - 1} phase cells, {W * per_window} steps)")
    tables = sim.reference_tables(problem, reference, rate, edges, W * per_window, cfg.step,
                                  per_window, W)
    run = sim.build_runner(problem, reference, cfg)
    total = len(X_lo)
    chunk = 256
    n = problem.n
    box_lo = np.full((W, n), np.inf)
    box_hi = np.full((W, n), -np.inf)
    norm = np.zeros(W)
    ev_any = np.zeros(W, bool)
    ev_lo = np.full((W, lyap.event_lo.shape[1]), np.inf)
    ev_hi = np.full((W, lyap.event_lo.shape[1]), -np.inf)
    lost = np.zeros(W, bool)
    entry = 0.0
    done = 0
    for a in range(0, total, chunk):
        if done and time.perf_counter() - t_start > budget_s:
            break
        sl = slice(a, min(a + chunk, total))
        out = jax.device_get(run(jnp.asarray(X_lo[sl]), jnp.asarray(X_hi[sl]),
                                 jnp.asarray(p_idx[sl]), jnp.asarray(ref0_lo[sl]),
                                 jnp.asarray(ref0_hi[sl]), tables))
        # outputs are (cells, windows, ...)
        lost_c = np.asarray(out.lost)
        lost |= lost_c.any(0)
        ok = ~lost_c
        box_lo = np.minimum(box_lo, np.where(ok[..., None], out.xt_lo, np.inf).min(0))
        box_hi = np.maximum(box_hi, np.where(ok[..., None], out.xt_hi, -np.inf).max(0))
        norm = np.maximum(norm, np.where(ok, out.norm_hi, 0.0).max(0))
        evc = ok & np.asarray(out.event)
        ev_any |= evc.any(0)
        ev_lo = np.minimum(ev_lo, np.where(evc[..., None], out.ev_lo, np.inf).min(0))
        ev_hi = np.maximum(ev_hi, np.where(evc[..., None], out.ev_hi, -np.inf).max(0))
        inside = (np.asarray(out.norm_hi) < float(problem.r)) & ok
        first = np.where(inside.any(1), np.argmax(inside, 1), -1)
        entry = max(entry, math.inf if np.any(first < 0) else float(lyap.t_lo[first].max()))
        done = sl.stop
        say(f"reach tube: {done}/{total} cells, {time.perf_counter() - t_start:.0f} s")
    complete = done == total
    cells_ok = ~lost & complete
    xt_lo = np.where(cells_ok[:, None], np.maximum(box_lo, lyap.xt_lo), lyap.xt_lo)
    xt_hi = np.where(cells_ok[:, None], np.minimum(box_hi, lyap.xt_hi), lyap.xt_hi)
    norm_hi = np.where(cells_ok, np.minimum(norm, lyap.xt_norm_hi), lyap.xt_norm_hi)
    e_lo = np.where(cells_ok[:, None], np.maximum(ev_lo, lyap.event_lo), lyap.event_lo)
    e_hi = np.where(cells_ok[:, None], np.minimum(ev_hi, lyap.event_hi), lyap.event_hi)
    none = cells_ok & ~ev_any
    e_lo[none] = np.nan
    e_hi[none] = np.nan
    t_entry = min(lyap.t_entry, entry) if complete else lyap.t_entry
    if not complete:  # the cells done are not the region: no proof from them
        return lyap._replace(cells=done, complete=False)
    return Tube(lyap.t_lo, lyap.t_hi, xt_lo, xt_hi, norm_hi, e_lo, e_hi, float(t_entry),
                cells=total, complete=True)


def _with_decay(problem, decay, t_lo, norm_hi, xt_half, t_entry):
    """The tube's norm bound, box and ``T_entry`` intersected with a proved decay rate's:
    ``W <= decay.bound_at(t)`` (decreasing in ``t``: its value at a window's start holds over
    the window) gives ``||xt|| <= sqrt(W / lambda_min(S))`` and ``|xt_j| <= sqrt(W
    (S^{-1})_jj)``."""
    r = float(problem.r)
    W = decay.bound_at(t_lo, r)
    norm_d = np.sqrt(W / decay.eig_lo) * (1 + 1e-12)
    half_d = np.sqrt(W[:, None] * np.asarray(decay.inv_diag)[None, :]) * (1 + 1e-12)
    return (np.minimum(norm_hi, norm_d), np.minimum(xt_half, half_d),
            min(float(t_entry), decay.entry_time(r)))


def window_edges(horizon: float, width: float) -> tuple[np.ndarray, np.ndarray]:
    """Windows ``[k w, (k + 1) w]`` covering ``[0, horizon]`` (the last one ends there)."""
    count = max(1, math.ceil(horizon / width - 1e-9))
    edges = np.minimum(np.arange(count + 1) * width, horizon)
    edges[-1] = horizon
    return edges[:-1].copy(), edges[1:].copy()


def reference_windows(problem, reference, rate, region: Region, t_lo, t_hi,
                      cells: int = _REF_CELLS):
    """Boxes of the reference state ``[xd; w]`` at times ``phi + t``, ``phi`` in the region's
    phases and ``t`` in each window: the hull of ``cells`` cone enclosures
    (:func:`etverify.bounds.reference_state_cells`) over ``[t_lo + phi_lo,
    t_hi + phi_hi]``."""
    a = np.asarray(t_lo) + region.phase_lo
    b = np.asarray(t_hi) + region.phase_hi
    frac = np.linspace(0.0, 1.0, cells + 1)
    edges = a[:, None] + (b - a)[:, None] * frac[None, :]
    edges[:, -1] = b
    lo, hi = _reference_cells(reference, problem.n, rate, jnp.asarray(edges[:, :-1].ravel()),
                              jnp.asarray(edges[:, 1:].ravel()))
    lo = np.asarray(lo).reshape(len(a), cells, -1).min(1)
    hi = np.asarray(hi).reshape(len(a), cells, -1).max(1)
    return lo, hi


def _comparison_bound(problem, V0: float, t_lo: np.ndarray) -> tuple[np.ndarray, float]:
    """Upper bounds of ``Vb(t_lo[k])`` (the comparison solution of the module doc, from
    ``V0``) and the first time ``Vb < alpha1(r)`` (``T_entry``; inf past ``_ENTRY_MAX``).

    One step of length ``h`` from an upper bound ``b``: the solution stays above
    ``a = b - h g(b)`` on the step (its rate is at most ``g(b)``, ``g`` increasing), so its
    rate is at least ``g(a)`` and it ends below ``b - h g(a)``; in interval arithmetic with
    outward rounding, floored at 0."""
    lyap = problem.lyapunov
    one_minus_sigma = 1.0 - float(problem.sigma)
    g_I = natural_inclusion(lambda V: one_minus_sigma * lyap.alpha3(lyap.alpha2_inv(V)))
    r = float(problem.r)
    a1r = float(natural_inclusion(lyap.alpha1)(Interval(r, r)).lower)

    @jax.jit
    def run(b0, steps):
        def step(b, h):
            g_b = g_I(Interval(b, b)).upper
            a = jnp.maximum(iv.round_down(b - iv.round_up(h * g_b)), 0.0)
            g_a = g_I(Interval(a, a)).lower
            new = jnp.maximum(iv.round_up(b - iv.round_down(h * jnp.maximum(g_a, 0.0))), 0.0)
            return new, b

        return jax.lax.scan(step, b0, steps)

    t_lo = np.asarray(t_lo, np.float64)
    steps = np.diff(np.append(t_lo, t_lo[-1] + WINDOW))
    last, at_starts = run(jnp.float64(V0), jnp.asarray(steps))
    at_starts = np.asarray(at_starts)
    below = np.nonzero(at_starts < a1r)[0]
    if len(below):
        return at_starts, float(t_lo[below[0]])
    count = int(math.ceil((_ENTRY_MAX - t_lo[-1]) / _ENTRY_STEP))
    _, later = run(last, jnp.full(count, _ENTRY_STEP))
    later = np.asarray(later)
    below = np.nonzero(later < a1r)[0]
    t_after = t_lo[-1] + steps[-1]
    return at_starts, (float(t_after + _ENTRY_STEP * below[0]) if len(below) else math.inf)


def _sublevel_box(problem, V_win: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(norm_hi, half)``: the ball radius ``alpha1^{-1}(V)`` and the half-widths of a box
    holding ``{V(xt) <= V}``, ``V = max(V_win, alpha2(r))`` per window. For a quadratic
    ``V = xt^T P xt`` the box of the ellipsoid, ``|xt_j| <= sqrt(V (P^{-1})_jj)`` (with a
    relative pad of 1e-9 for the float inverse), else the ball's."""
    lyap = problem.lyapunov
    r = float(problem.r)
    a2r = float(natural_inclusion(lyap.alpha2)(Interval(r, r)).upper)
    V = np.maximum(np.asarray(V_win, np.float64), a2r)
    norm_hi = np.asarray(jax.jit(natural_inclusion(lyap.alpha1_inv))(
        Interval(jnp.asarray(V), jnp.asarray(V))).upper, np.float64)
    half = np.repeat(norm_hi[:, None], problem.n, 1)
    P = getattr(lyap, "P", None)
    if P is not None:
        P_inv_diag = np.diag(np.linalg.inv(np.asarray(P, np.float64)))
        ellipse = np.sqrt(V[:, None] * P_inv_diag[None, :]) * (1 + 1e-9)
        half = np.minimum(half, ellipse)
    return norm_hi, half
