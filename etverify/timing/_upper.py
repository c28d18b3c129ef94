"""A certified upper bound on the time to the next event from a cell of event states, and an
enclosure of where that next event can happen (docs/timing_map.md).

After an event at ``t_i`` with ``z0 = (xt, xd, w)(t_i)`` in a cell ``B0`` the control is held
at ``u = gamma(xi(t_i))`` (eqn:xt_trig) and ``e(tau) = xi(t_i) - xi(t_i + tau)`` (eqn:edef).
On a time grid ``0 = t_0 < t_1 < ... < t_K`` (geometric) the displacement
``d(tau) = z(t_i + tau) - z0`` is enclosed step by step, with ``d' = G(z0, d) =
F(z0 + d, gamma(xi(z0)))`` evaluated in affine arithmetic over ``[B0; D; mode]``
(:func:`_displacement_maps`: the state and the held control share ``z0``'s noise symbols):

- ``D_k`` with ``D(t_k) + [0, h_k] G(B0, D_k) subset D_k`` (:func:`_picard_d`) contains ``d``
  over ``[t_k, t_(k+1)]`` for every ``z0`` in ``B0``;
- ``D(t_(k+1)) = (D(t_k) + h_k G(B0, D_k)) & D_k`` (mean value theorem), ``D(0) = {0}``;
- ``e(t_(k+1))`` lies in ``e(B0, D(t_(k+1)))``, ``e(z0, d) = xi(z0) - xi(z0 + d)`` (affine),
  and ``xt(t_(k+1))`` in ``B0_xt + D_xt(t_(k+1))``.

The trigger (eqn:trig_con) **certainly holds** at ``t_(k+1)`` when
``||xt(t_(k+1))|| >= r`` for all of that enclosure and
``sum_j L_lo_j mig(e_j) > sup sigma alpha3(s) / beta(s)`` over its norm range ``s``
(:func:`threshold_upper`), with ``L_lo <= L_i`` (below): ``L_i^T |e| >= L_lo^T mig(e)``.
Then the next event is at ``t_(k+1)`` or earlier (it is the first time the trigger holds with
``||xt|| >= r``): ``T_event = t_(k+1)``. The r-ball is **certainly entered** by ``t_(k+1)``
when ``sup ||xt||`` over the enclosure is below ``r``: ``T_ball = t_(k+1)``. Both are the first
grid times where the test passes, ``inf`` if none does before ``t_K`` (or an a priori test
fails).

``L_lo`` (a lower bound of ``L_i``, both policies): ``L_i`` is ``L(||xt(t_k)||)`` of an earlier
or the present event (constant: ``k = 0``; adaptive, Remark rem:Li: the componentwise minimum
over ``k <= i``), so ``L_i >= inf L`` over the norms ``s_k`` events can have. ``s_k >= r``
always; and if ``V(xt(t_i)) > alpha2(r)`` the trajectory was never in the r-ball before ``t_i``
(once in, ``V <= alpha2(r)`` for ever, Lemma lem:bounded), so ``V`` did not increase over
``[t_0, t_i]`` (eqn:Vdot_neg) and ``s_k >= alpha2^{-1}(V(xt(t_k))) >= alpha2^{-1}(V(xt(t_i)))``.

The next event state lies in ``B0 + D_k`` for a step ``k`` with ``t_(k+1) >= T_lower`` and
``t_k <= T_event``; the steps are grouped into windows and the hulls of their ``B0 + D_k`` (tracking
error) returned with the windows' time ranges, for the map's ``next``.

Exogenous inputs with jumps (Case II) are not handled: a jump can make ``|e_v|`` smaller, so
the enclosure of ``e`` would not hold across a jump; the caller reports no upper bound there.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from etverify._cache import kernel
from etverify._config import kept_jit
from etverify._stored_kernels import content_key
from etverify.bounds import Interval, affine_inclusion, reference_state_cells
from etverify.bounds import interval as iv
from etverify.certify import interval_model, picard_fixed_point, threshold_cells


class UpperGrid(NamedTuple):
    """The time grid ``t`` (``K + 1`` points from 0, geometric from ``t[1]``) and the number
    of consecutive steps per window of the ``next`` enclosure."""

    t: np.ndarray
    group: int


def upper_grid(t_first: float = 1e-5, cap: float = 2.0, ratio: float = 1.04,
               group: int = 8) -> UpperGrid:
    """``0, t_first, t_first ratio, ...`` up to at least ``cap``, ``K`` a multiple of ``group``.
    Successive points have a ratio <= 2, so each step ``t_(k+1) - t_k`` is exact (Sterbenz)."""
    needed = int(np.ceil(np.log(cap / t_first) / np.log(ratio))) + 1
    K = int(np.ceil(needed / group) * group)
    return UpperGrid(np.concatenate([[0.0], t_first * ratio ** np.arange(K)]), group)


class UpperOut(NamedTuple):
    """Per cell: ``T_event``, ``T_ball`` (inf: not bounded) and the windows (``(N, W, n)``
    hulls ``win_lo``, ``win_hi`` of the tracking error, ``(N, W)`` time ranges ``win_t0``,
    ``win_t1`` of the steps in each, ``win_any``: whether a step of the window counts)."""

    T_event: np.ndarray
    T_ball: np.ndarray
    win_lo: np.ndarray
    win_hi: np.ndarray
    win_t0: np.ndarray
    win_t1: np.ndarray
    win_any: np.ndarray


class UpperTable(NamedTuple):
    """Prefix maxima of upper bounds of the threshold over geometric cells of ``[r, s_max]``."""

    edges: jnp.ndarray
    prefix: jnp.ndarray
    s_max: jnp.ndarray


def threshold_upper_table(problem, s_max: float, cells: int = 4096) -> UpperTable:
    """The table read by :func:`threshold_upper`: the natural inclusion of
    ``sigma alpha3(s) / beta(s)`` over a wide interval loses the correlation of ``alpha3`` and
    ``beta`` (for a quadratic ``V``, ``s_hi^2 / s_lo``), so the upper bound is read from
    natural inclusions over cells of ratio ``~1.002`` and their prefix maxima (the mirror of
    :func:`etverify.certify._box.threshold_table`)."""
    edges, s_max, _, up = threshold_cells(problem, s_max, cells)
    return UpperTable(jnp.asarray(edges), jnp.asarray(np.maximum.accumulate(up)),
                      jnp.float64(s_max))


def threshold_upper(g_I, table: UpperTable, s_lo, s_hi):
    """An upper bound of the threshold over ``[s_lo, s_hi]`` (``r <= s_lo``): the prefix
    maximum at the cell containing ``s_hi`` (a bound over ``[r, s_hi]``); beyond ``s_max`` the
    natural inclusion ``g_I`` over ``[max(s_lo, s_max), s_hi]`` as well."""
    cells = table.prefix.shape[0]
    k = jnp.clip(jnp.searchsorted(table.edges, s_hi, side="left") - 1, 0, cells - 1)
    up = table.prefix[k]
    tail = g_I(Interval(jnp.maximum(table.s_max, s_lo), jnp.maximum(table.s_max, s_hi))).upper
    return jnp.where(s_hi > table.s_max, jnp.maximum(up, tail), up)


def _displacement_maps(problem, reference):
    """Affine inclusions (:func:`etverify.bounds._affine_rules.affine_inclusion`) of
    ``G(z0, d) = F(z0 + d, gamma(xi(z0)))`` (the held-control flow at ``z = z0 + d``) and
    ``e(z0, d) = xi(z0) - xi(z0 + d)`` (eqn:edef), each of one box ``[z0; d; mode]``: the
    control and the state share ``z0``'s noise symbols, so the cancellation in ``gamma``
    (for the spring, ``x1^3``) is kept to first order instead of doubling the width."""
    loop = interval_model(problem, reference).loop
    nz = 2 * problem.n + len(reference.exo_bounds[0])

    def split(v):
        return v[:nz], v[nz:2 * nz], v[2 * nz]

    def G(v):
        z0, d, mode = split(v)
        return loop.flow_z(z0 + d, loop.control_z(z0, mode), mode)

    def e(v):
        z0, d, mode = split(v)
        return loop.xi_z(z0, mode) - loop.xi_z(z0 + d, mode)

    return nz, affine_inclusion(G, intersect=False), affine_inclusion(e, intersect=False)


def _picard_d(G_I, B0: Interval, mode: Interval, Ds: Interval, h, iterations: int):
    """A box ``D`` containing ``z(t) - z0`` over one step of length ``<= h`` from ``Ds`` (every
    ``z0`` in ``B0``): ``Ds + [0, h] G(B0, D) subset D`` (a priori test), and whether it
    passed."""
    span = Interval(jnp.zeros_like(h), h)

    def step(D):
        box = Interval(jnp.concatenate([B0.lower, D.lower, mode.lower[None]]),
                       jnp.concatenate([B0.upper, D.upper, mode.upper[None]]))
        return iv.add(Ds, iv.mul(span, G_I(box)))

    return picard_fixed_point(step, Ds, iterations)


def _upper_kernel(problem, reference, grid_len: int, group: int, iterations: int = 4):
    """Jitted ``(xt_lo, xt_hi, th_lo, th_hi, L_lo, T_low, t, rate, mode_lo, mode_hi, table) ->
    (T_event, T_ball, win_lo, win_hi, win_t0, win_t1, win_any)`` for a batch of cells."""
    model = interval_model(problem, reference)
    n, r = problem.n, float(problem.r)
    nz, G_I, e_I = _displacement_maps(problem, reference)
    K = grid_len - 1
    W = K // group

    def one(xlo, xhi, rlo, rhi, L_lo, T_low, t, mode, table):
        B0 = Interval(jnp.concatenate([xlo, rlo]), jnp.concatenate([xhi, rhi]))
        dim = L_lo.shape[0]
        zero = jnp.zeros(nz)

        def box(D):
            return Interval(jnp.concatenate([B0.lower, D.lower, mode.lower[None]]),
                            jnp.concatenate([B0.upper, D.upper, mode.upper[None]]))

        def step(carry, k):
            dl, du, valid, T_ev, T_ball = carry
            t0, t1 = t[k], t[k + 1]
            h = Interval(iv.round_down(t1 - t0), iv.round_up(t1 - t0))
            Ds = Interval(dl, du)
            D, ok = _picard_d(G_I, B0, mode, Ds, h.upper, iterations)
            valid = valid & ok
            Dn = iv.intersect(iv.add(Ds, iv.mul(h, G_I(box(D)))), D)
            e = e_I(box(Dn))
            s = iv.norm2(iv.add(B0[:n], Dn[:n]))
            # Lower bound of L_lo^T |e| in round-to-nearest: all terms >= 0, the products and
            # the sum lose at most a relative (dim + 2) u + O(u^2) < 2 (dim + 4) u (u = 2^-53).
            lhs = iv.round_down(jnp.sum(L_lo * e.mignitude()) * (1.0 - (dim + 4) * iv.EPS))
            thr = threshold_upper(model.threshold, table, jnp.maximum(s.lower, r),
                                  jnp.maximum(s.upper, r))
            fires = valid & (s.lower >= r) & (lhs > thr)
            inside = valid & (s.upper < r)
            counts = valid & (t1 >= T_low) & jnp.isinf(T_ev)  # before this step's success
            T_ev = jnp.where(jnp.isinf(T_ev) & fires, t1, T_ev)
            T_ball = jnp.where(jnp.isinf(T_ball) & inside, t1, T_ball)
            Zx = iv.add(B0[:n], D[:n])
            return (Dn.lower, Dn.upper, valid, T_ev, T_ball), (Zx.lower, Zx.upper, counts)

        init = (zero, zero, jnp.array(True), jnp.inf, jnp.inf)
        (_, _, _, T_ev, T_ball), (zl, zu, counts) = jax.lax.scan(step, init, jnp.arange(K))
        c = counts[:, None]
        zl = jnp.where(c, zl, jnp.inf).reshape(W, group, n).min(1)
        zu = jnp.where(c, zu, -jnp.inf).reshape(W, group, n).max(1)
        cw = counts.reshape(W, group)
        t0 = jnp.where(cw, t[:-1].reshape(W, group), jnp.inf).min(1)
        t1 = jnp.where(cw, t[1:].reshape(W, group), -jnp.inf).max(1)
        return T_ev, T_ball, zl, zu, t0, t1, cw.any(1)

    def batch(xlo, xhi, th_lo, th_hi, L_lo, T_low, t, rate, mode_lo, mode_hi,
              table: UpperTable):
        rlo, rhi = reference_state_cells(reference, n, rate, th_lo, th_hi)
        mode = Interval(mode_lo, mode_hi)
        return jax.vmap(one, in_axes=(0, 0, 0, 0, 0, 0, None, None, None))(
            xlo, xhi, rlo, rhi, L_lo, T_low, t, mode, table)

    return kept_jit(batch, keep=content_key("timing upper", problem, reference, grid_len,
                                            group, iterations, whole_problem=True))


def upper_kernel(problem, reference, grid: UpperGrid):
    """The jitted kernel of :func:`_upper_kernel`, built once per problem, reference and grid
    shape (the kernel cache)."""
    return kernel("timing_upper", problem, reference, len(grid.t), grid.group,
                  build=lambda: _upper_kernel(problem, reference, len(grid.t), grid.group))
