"""One held-control segment of the event-triggered loop, enclosed set-valued.

A *segment* starts at a set of states with the control ``u = gamma(xi_j)`` held (eqn:xt_trig)
and runs until every trajectory of the set has fired the trigger (eqn:trig_con) or is inside
the r-ball. The set is an affine form (a zonotope) over the starting box's noise symbols, in
certify's coordinates ``z = [xt; xd; w]``; each step of length ``h``:

1. an a-priori box ``Z`` of every state over the step (interval Picard: ``Y + [0, h] F(Z0, U)
   subset Z0`` proves that the solutions stay in ``Z0``);
2. the state at the step's end by Taylor's formula of order 2 in affine arithmetic,
   ``Y + h F(Y) + h^2/2 F'F(Y)``, with the Lagrange remainder ``h^3/6 (F'F)'F(Z)`` as an interval
   (componentwise, the integral form of the remainder); where the exosystem's mode may switch
   inside the step, order 1 over ``Z`` with the mode as an interval (``Y + h F(Z, U, M)``:
   every trajectory's increment is an integral of ``F`` over states in ``Z``);
3. the trigger's enclosure over the step: ``e = xi_j - xi`` from the affine forms (so that the
   large, correlated parts of ``xi_j`` and ``xi`` cancel) plus ``[0, h] xi'(Z)``, ``L^T |e|``
   with ``L`` in ``[L_lo, L_hi]``, against ``sigma alpha3(s) / beta(s)`` over the norm range.

A step where the trigger may hold (with ``||xt|| >= r``) may hold an event: its box ``Z`` is
recorded as event states (grouped by ``group`` steps). The segment ends when, at a step's
end, the trigger holds for the whole set (then every trajectory outside the ball has fired,
and one inside the ball is in the ball) or the whole set is inside the ball.

``slack``: a segment that starts where the last event was earlier (an exit from the r-ball
without an event, :mod:`etverify.reach._ultimate`) has ``e = e_x + (xi_x - xi)`` with
``L_j^T |e_x| <= slack``; its trigger enclosure is widened by ``slack`` on both sides.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from etverify._cache import kernel
from etverify.bounds import interval as iv
from etverify.bounds._affine import Affine, from_box
from etverify.bounds._affine_rules import AFFINE_RULES, eval_jaxpr_affine
from etverify.bounds._interpreter import eval_closed_jaxpr_interval
from etverify.bounds._interval_ops import Interval
from etverify.loop import ClosedLoop


class SegmentConfig(NamedTuple):
    """Step ``h`` (s), the longest segment ``t_max`` (s), records every ``group`` steps."""

    h: float = 2e-4
    t_max: float = 1.0
    group: int = 5

    @property
    def steps(self) -> int:
        return int(np.ceil(self.t_max / self.h))

    @property
    def records(self) -> int:
        return -(-self.steps // self.group)


class SegmentOut(NamedTuple):
    """Per cell: ``sup_norm`` (upper bound of ``||xt||`` over the segment), ``done`` (ended
    before ``t_max``), ``ok`` (every a-priori enclosure held), ``duration``; per record: the
    box of ``xt`` at possible events and the reference times ``[ph_lo, ph_hi]`` (``fire``
    false: no event possible in the record)."""

    sup_norm: jnp.ndarray
    done: jnp.ndarray
    ok: jnp.ndarray
    duration: jnp.ndarray
    fire: jnp.ndarray
    xt_lo: jnp.ndarray
    xt_hi: jnp.ndarray
    ph_lo: jnp.ndarray
    ph_hi: jnp.ndarray


# ------------------------------------------------------------------ affine helpers (sound)


def _aff_add(x: Affine, y: Affine) -> Affine:
    return AFFINE_RULES["add"](x, y)


def _aff_scale(x: Affine, s: float) -> Affine:
    return AFFINE_RULES["mul"](x, jnp.float64(s))


def _aff_plus_interval(x: Affine, b: Interval) -> Affine:
    """``x + b`` with ``b`` an interval independent of ``x``'s symbols."""
    mid = b.midpoint()
    rad = iv.round_up_nonneg(jnp.maximum(b.upper - mid, mid - b.lower))
    c = x.c + mid
    err = iv.round_up_nonneg(x.err + rad + 4.0 * 2.2e-16 * (jnp.abs(c) + jnp.abs(mid))
                             + 1e-300)
    return Affine(c, x.h, err)


def _widen(b: Interval, frac: float, absolute: float) -> Interval:
    w = iv.round_up_nonneg(frac * (b.upper - b.lower) + absolute)
    return Interval._raw(iv.round_down(b.lower - w), iv.round_up(b.upper + w))


def _hull0(b: Interval) -> Interval:
    """The hull of ``0`` and ``b``."""
    return Interval._raw(jnp.minimum(b.lower, 0.0), jnp.maximum(b.upper, 0.0))


def _subset(a: Interval, b: Interval):
    return jnp.all((a.lower >= b.lower) & (a.upper <= b.upper))


def _norm_interval(x: Interval) -> Interval:
    return iv.sqrt(iv.reduce_sum(iv.square(x), axes=(0,)))


# ------------------------------------------------------------------------- the functions


class _Functions(NamedTuple):
    """Closed jaxprs of the loop's functions for one problem and reference."""

    F: object        # (z, u, mode) -> z'
    G: object        # (z, u, mode) -> z'' = F' F
    R3: object       # (z, u, mode) -> z''' = (F' F)' F
    xi: object       # (z, mode) -> xi
    xi_rate: object  # (z, u, mode) -> xi'
    control: object  # (z, mode) -> gamma(xi)
    thr: object      # s -> sigma alpha3(s) / beta(s)


def functions(problem, reference) -> _Functions:
    def build():
        loop = ClosedLoop(problem, reference)
        F = loop.flow_z

        def G(z, u, mode):
            return jax.jvp(lambda a: F(a, u, mode), (z,), (F(z, u, mode),))[1]

        def R3(z, u, mode):
            return jax.jvp(lambda a: G(a, u, mode), (z,), (F(z, u, mode),))[1]

        N = 2 * problem.n + len(np.asarray(reference.exo_bounds[0]))
        z = jax.ShapeDtypeStruct((N,), jnp.float64)
        u = jax.ShapeDtypeStruct((problem.m,), jnp.float64)
        m = jax.ShapeDtypeStruct((), jnp.float64)
        s = jax.ShapeDtypeStruct((), jnp.float64)
        mk = jax.make_jaxpr
        return _Functions(mk(F)(z, u, m), mk(G)(z, u, m), mk(R3)(z, u, m),
                          mk(loop.xi_z)(z, m), mk(loop.xi_rate_z)(z, u, m),
                          mk(loop.control_z)(z, m),
                          mk(lambda s: problem.trigger_threshold(s))(s))

    return kernel("reach_segment_functions", problem, reference, build=build)


def _aff(closed, *args):
    return eval_jaxpr_affine(closed.jaxpr, closed.consts, *args)[0]


def _int(closed, *args) -> Interval:
    return iv.as_interval(eval_closed_jaxpr_interval(closed, *args)[0])


# ------------------------------------------------------------------------------ one segment


def _mode_window(table, a, b):
    """The exosystem's modes at reference times in ``[a, b]``: ``(lo, hi)``. ``table``:
    ``(bl, bh, modes)``: sorted brackets ``[bl_k, bh_k]`` each holding one switch (none
    elsewhere), ``modes[j]`` the mode between bracket ``j - 1`` and bracket ``j``."""
    bl, bh, modes = table
    j_lo = jnp.searchsorted(bh, a, side="left")      # brackets wholly before a
    j_hi = jnp.searchsorted(bl, b, side="right")     # brackets starting at or before b
    last = modes.shape[0] - 1
    picks = jnp.stack([modes[jnp.clip(j_lo + k, 0, last)] for k in range(3)])
    take = (j_lo + jnp.arange(3)) <= j_hi
    lo = jnp.min(jnp.where(take, picks, jnp.inf))
    hi = jnp.max(jnp.where(take, picks, -jnp.inf))
    many = (j_hi - j_lo) > 2
    return jnp.where(many, jnp.min(modes), lo), jnp.where(many, jnp.max(modes), hi)


def segment_kernel(problem, reference, cfg: SegmentConfig):
    """A jitted function of a batch of cells -> :class:`SegmentOut` (see the module
    docstring). Inputs per cell: ``z_lo, z_hi`` (the starting box, ``z = [xt; xd; w]``),
    ``a_lo, a_hi`` (an offset of the held control: ``u = gamma(xi(z)) + a``), ``slack``,
    ``L_lo, L_hi``, ``ph_lo, ph_hi`` (the reference times of the starting states), and the
    mode table (shared)."""

    def build():
        fns = functions(problem, reference)
        n, m = problem.n, problem.m
        r = float(problem.r)
        h = float(cfg.h)
        steps, group, R = cfg.steps, cfg.group, cfg.records

        def start(z_lo, z_hi, a_lo, a_hi, ph_lo, ph_hi, table):
            """One cell's starting affine state, held control and ``xi_j``."""
            N = z_lo.shape[0]
            box = Interval(jnp.concatenate([z_lo, a_lo]), jnp.concatenate([z_hi, a_hi]))
            full = from_box(box)  # the state's and the control offset's symbols
            Y0 = Affine(full.c[:N], full.h[:N], full.err[:N])
            A0 = Affine(full.c[N:], full.h[N:], full.err[N:])
            m0_lo, m0_hi = _mode_window(table, ph_lo, ph_hi)
            M0 = Interval(m0_lo, m0_hi)
            U = _aff_add(_aff(fns.control, Y0, M0), A0)
            XJ = _aff(fns.xi, Y0, M0)
            return Y0, U, XJ

        def trigger_lo_hi(E: Interval, s: Interval, L_lo, L_hi, slack):
            """Enclosure of ``h1 = L^T |e| - thr(s)`` (``s >= r``), widened by ``slack``."""
            absE_lo = jnp.where((E.lower <= 0) & (E.upper >= 0), 0.0,
                                jnp.minimum(jnp.abs(E.lower), jnp.abs(E.upper)))
            absE_hi = jnp.maximum(jnp.abs(E.lower), jnp.abs(E.upper))
            le_lo = iv.round_down(jnp.sum(iv.round_down(L_lo * absE_lo)) * (1 - 1e-14))
            prod_hi = jnp.where(absE_hi > 0, L_hi * absE_hi, 0.0)
            le_hi = iv.round_up(jnp.sum(iv.round_up(prod_hi)) * (1 + 1e-14))
            s_cl = Interval._raw(jnp.maximum(s.lower, r), jnp.maximum(s.upper, r))
            th = _int(fns.thr, s_cl)
            return (iv.round_down(le_lo - slack - th.upper),
                    iv.round_up(le_hi + slack - th.lower))

        def step(slack, L_lo, L_hi, ph_lo, ph_hi, table, U, XJ, Y, t, done, sup_s):
            """One step of one cell: the new state, whether it ended, the step's box and
            whether an event may happen in it."""
            md_lo, md_hi = _mode_window(table, ph_lo + t, ph_hi + t + h)
            M = Interval(md_lo, md_hi)
            Ub = U.to_interval()
            Yb = Y.to_interval()
            # 1. a-priori box over the step
            F0 = _int(fns.F, Yb, Ub, M)
            Zg = _widen(Yb + _hull0(F0 * jnp.float64(h)), 1.0, 1e-12)
            FZ = _int(fns.F, Zg, Ub, M)
            Z = Yb + _hull0(FZ * jnp.float64(h))
            step_ok = _subset(Z, Zg)
            # 2. the state at the step's end: order 2 where the mode is known
            Fa = _aff(fns.F, Y, U, M)
            GZ = _int(fns.G, Z, Ub, M)
            Y2 = _aff_plus_interval(_aff_add(Y, _aff_scale(Fa, h)),
                                    GZ * jnp.float64(0.5 * h * h))
            Y1 = _aff_plus_interval(Y, FZ * jnp.float64(h))
            certain = md_lo == md_hi
            Yn = jax.tree_util.tree_map(lambda a, b: jnp.where(certain, a, b), Y2, Y1)
            # 3. the trigger over the step and at its end
            Ea = _aff_add(XJ, _aff_scale(_aff(fns.xi, Y, M), -1.0))
            E_step = Ea.to_interval() - _hull0(_int(fns.xi_rate, Z, Ub, M) * jnp.float64(h))
            sZ = _norm_interval(Interval(Z.lower[:n], Z.upper[:n]))
            _, h1_hi = trigger_lo_hi(E_step, sZ, L_lo, L_hi, slack)
            may_fire = (h1_hi >= 0) & (sZ.upper >= r) & ~done
            Yn_b = Yn.to_interval()
            En = _aff_add(XJ, _aff_scale(_aff(fns.xi, Yn, M), -1.0)).to_interval()
            sN = _norm_interval(Interval(Yn_b.lower[:n], Yn_b.upper[:n]))
            h1n_lo, _ = trigger_lo_hi(En, sN, L_lo, L_hi, slack)
            end_now = (h1n_lo >= 0) | (sN.upper < r)
            sup_s = jnp.where(done, sup_s, jnp.maximum(sup_s, sZ.upper))
            Y = jax.tree_util.tree_map(lambda a, b: jnp.where(done, b, a), Yn, Y)
            return (Y, done | end_now | ~step_ok, step_ok | done, sup_s, may_fire,
                    Z.lower[:n], Z.upper[:n])


        def run(z_lo, z_hi, a_lo, a_hi, slack, L_lo, L_hi, ph_lo, ph_hi, table):
            B = z_lo.shape[0]
            Y0, U, XJ = jax.vmap(start, in_axes=(0,) * 6 + (None,))(
                z_lo, z_hi, a_lo, a_hi, ph_lo, ph_hi, table)
            step_all = jax.vmap(step, in_axes=(0,) * 5 + (None, 0, 0, 0, None, 0, 0))

            def body(carry):
                Y, k, done, ok, sup_s, dur, fire, rlo, rhi, plo, phi = carry
                g = k // group
                t = k.astype(jnp.float64) * h
                Yn, done_n, ok_n, sup_n, may, zlo, zhi = step_all(
                    slack, L_lo, L_hi, ph_lo, ph_hi, table, U, XJ, Y, t, done, sup_s)
                dur = jnp.where(done, dur, t + h)
                fire_g = fire[:, g] | may
                rlo = rlo.at[:, g].set(jnp.where(may[:, None], jnp.minimum(rlo[:, g], zlo),
                                                 rlo[:, g]))
                rhi = rhi.at[:, g].set(jnp.where(may[:, None], jnp.maximum(rhi[:, g], zhi),
                                                 rhi[:, g]))
                plo = plo.at[:, g].set(jnp.where(may, jnp.minimum(plo[:, g], ph_lo + t),
                                                 plo[:, g]))
                phi = phi.at[:, g].set(jnp.where(may, jnp.maximum(phi[:, g], ph_hi + t + h),
                                                 phi[:, g]))
                fire = fire.at[:, g].set(fire_g)
                return (Yn, k + 1, done_n, ok & ok_n, sup_n, dur, fire, rlo, rhi, plo, phi)

            def cond(carry):
                return (~jnp.all(carry[2])) & (carry[1] < steps)

            init = (Y0, jnp.int32(0), jnp.zeros(B, bool), jnp.ones(B, bool),
                    jnp.zeros(B), jnp.zeros(B), jnp.zeros((B, R), bool),
                    jnp.full((B, R, n), jnp.inf), jnp.full((B, R, n), -jnp.inf),
                    jnp.full((B, R), jnp.inf), jnp.full((B, R), -jnp.inf))
            Y, k, done, ok, sup_s, dur, fire, rlo, rhi, plo, phi = jax.lax.while_loop(
                cond, body, init)
            return SegmentOut(sup_s, done & ok, ok, dur, fire, rlo, rhi, plo, phi)

        return jax.jit(run)

    return kernel("reach_segment", problem, reference, cfg, build=build)
