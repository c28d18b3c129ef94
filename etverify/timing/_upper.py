"""A certified upper bound on the time to the next event from a cell of event states, and an
enclosure of where that next event can happen (docs/timing_map.md).

After an event at ``t_i`` with ``xi(t_i)`` in a cell ``B`` the control is held at
``u = gamma(xi(t_i))`` (eqn:xt_trig) and ``e(tau) = xi(t_i) - xi(t_i + tau)`` (eqn:edef). On a
time grid ``0 = t_0 < t_1 < ... < t_K`` (geometric) the flow is enclosed step by step:

- ``Z_k`` (interval Picard, :func:`etverify.certify._box._picard`): every solution from
  ``B_k`` stays in ``Z_k`` over ``[t_k, t_(k+1)]``;
- ``B_(k+1) = (B_k + h_k F(Z_k)) & Z_k`` encloses the state at ``t_(k+1)`` (mean value
  theorem; ``F`` the held-control flow);
- ``E_(k+1) = E_k - h_k xi'(Z_k)``, ``E_0 = 0``, encloses ``e(t_(k+1))``
  (``e(t) = -int_0^t xi'``). Starting from the point 0, not from ``B - B``: the width of the
  cell does not enter ``E``, only the spread of the rates.

The trigger (eqn:trig_con) **certainly holds** at ``t_(k+1)`` when
``||xt(t_(k+1))|| >= r`` for all of ``B_(k+1)`` and
``sum_j L_lo_j mig(E_j) > sup sigma alpha3(s) / beta(s)`` over the norm range ``s`` of
``B_(k+1)``, with ``L_lo <= L_i`` (below): ``L_i^T |e| >= L_lo^T mig(E)``. Then the next
event is at ``t_(k+1)`` or earlier (it is the first time the trigger holds with
``||xt|| >= r``): ``T_event = t_(k+1)``. The r-ball is **certainly entered** by ``t_(k+1)``
when ``sup ||xt||`` over ``B_(k+1)`` is below ``r``: ``T_ball = t_(k+1)``. Both are the first
grid times where the test passes, ``inf`` if none does before ``t_K`` (or an a priori test of
``Z_k`` fails).

``L_lo`` (a lower bound of ``L_i``, both policies): ``L_i`` is ``L(||xt(t_k)||)`` of an earlier
or the present event (constant: ``k = 0``; adaptive, Remark rem:Li: the componentwise minimum
over ``k <= i``), so ``L_i >= inf L`` over the norms ``s_k`` events can have. ``s_k >= r``
always; and if ``V(xt(t_i)) > alpha2(r)`` the trajectory was never in the r-ball before ``t_i``
(once in, ``V <= alpha2(r)`` for ever, Lemma lem:bounded), so ``V`` did not increase over
``[t_0, t_i]`` (eqn:Vdot_neg) and ``s_k >= alpha2^{-1}(V(xt(t_k))) >= alpha2^{-1}(V(xt(t_i)))``.

The next event state lies in ``Z_k`` for a step ``k`` with ``t_(k+1) >= T_lower`` and
``t_k <= T_event``; the steps are grouped into windows and the hulls of their ``Z_k`` (tracking
error) returned with the windows' time ranges, for the map's ``next``.

Exogenous inputs with jumps (Case II) are not handled: a jump can make ``|e_v|`` smaller, so
``E`` would not enclose ``e``; the caller reports no upper bound there.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from etverify._cache import kernel
from etverify.bounds import interval as iv
from etverify.bounds._interval_ops import Interval
from etverify.certify._box import _kernels, _picard
from etverify.certify._event_set import _reference_cells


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


def _upper_kernel(problem, reference, grid_len: int, group: int):
    """Jitted ``(xt_lo, xt_hi, th_lo, th_hi, L_lo, T_low, t, rate, mode_lo, mode_hi) ->
    (T_event, T_ball, win_lo, win_hi, win_t0, win_t1, win_any)`` for a batch of cells."""
    model = _kernels(problem, reference).model
    n, r = problem.n, float(problem.r)
    K = grid_len - 1
    W = K // group

    def one(xlo, xhi, rlo, rhi, L_lo, T_low, t, mode):
        B0 = Interval(jnp.concatenate([xlo, rlo]), jnp.concatenate([xhi, rhi]))
        U = model.control(B0, mode)
        dim = L_lo.shape[0]
        zero = jnp.zeros(dim)

        def step(carry, k):
            bl, bu, el, eu, valid, T_ev, T_ball = carry
            t0, t1 = t[k], t[k + 1]
            h = Interval(iv.round_down(t1 - t0), iv.round_up(t1 - t0))
            B = Interval(bl, bu)
            Z, ok = _picard(model, B, U, mode, h.upper)
            valid = valid & ok
            Bn = iv.intersect(iv.add(B, iv.mul(h, model.zdot(Z, U, mode))), Z)
            En = iv.sub(Interval(el, eu), iv.mul(h, model.xi_dot(Z, U, mode)))
            s = iv.norm2(Bn[:n])
            # Lower bound of L_lo^T |e| in round-to-nearest: all terms >= 0, the products and
            # the sum lose at most a relative (dim + 2) u + O(u^2) < 2 (dim + 4) u (u = 2^-53).
            lhs = iv.round_down(jnp.sum(L_lo * En.mignitude()) * (1.0 - (dim + 4) * iv.EPS))
            thr = model.threshold(Interval(jnp.maximum(s.lower, r), jnp.maximum(s.upper, r)))
            fires = valid & (s.lower >= r) & (lhs > thr.upper)
            inside = valid & (s.upper < r)
            counts = valid & (t1 >= T_low) & jnp.isinf(T_ev)  # before this step's success
            T_ev = jnp.where(jnp.isinf(T_ev) & fires, t1, T_ev)
            T_ball = jnp.where(jnp.isinf(T_ball) & inside, t1, T_ball)
            carry = (Bn.lower, Bn.upper, En.lower, En.upper, valid, T_ev, T_ball)
            return carry, (Z.lower[:n], Z.upper[:n], counts)

        init = (B0.lower, B0.upper, zero, zero, jnp.array(True), jnp.inf, jnp.inf)
        (_, _, _, _, _, T_ev, T_ball), (zl, zu, counts) = jax.lax.scan(
            step, init, jnp.arange(K))
        c = counts[:, None]
        zl = jnp.where(c, zl, jnp.inf).reshape(W, group, n).min(1)
        zu = jnp.where(c, zu, -jnp.inf).reshape(W, group, n).max(1)
        cw = counts.reshape(W, group)
        t0 = jnp.where(cw, t[:-1].reshape(W, group), jnp.inf).min(1)
        t1 = jnp.where(cw, t[1:].reshape(W, group), -jnp.inf).max(1)
        return T_ev, T_ball, zl, zu, t0, t1, cw.any(1)

    @jax.jit
    def batch(xlo, xhi, th_lo, th_hi, L_lo, T_low, t, rate, mode_lo, mode_hi):
        rlo, rhi = _reference_cells(reference, n, rate, th_lo, th_hi)
        mode = Interval(mode_lo, mode_hi)
        return jax.vmap(one, in_axes=(0, 0, 0, 0, 0, 0, None, None))(
            xlo, xhi, rlo, rhi, L_lo, T_low, t, mode)

    return batch


def upper_kernel(problem, reference, grid: UpperGrid):
    """The jitted kernel of :func:`_upper_kernel`, built once per problem, reference and grid
    shape (the kernel cache)."""
    return kernel("timing_upper", problem, reference, len(grid.t), grid.group,
                  build=lambda: _upper_kernel(problem, reference, len(grid.t), grid.group))
