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

A step where the trigger may hold (with ``||xt|| >= r``) may hold an event. A stretch of such
steps, cut into children of ``window`` steps (the last of ``children`` takes the rest), gives
the event states of a child: ``y(t_a + s) = y(t_a) + s F(y(t_a)) + s^2/2 y''`` for ``s`` in
the stretch, with a fresh noise symbol for ``s``. The segment ends when, at a step's start,
the trigger holds for the whole set (then every trajectory outside the ball has fired, and
one inside the ball is in the ball) or the whole set is inside the ball.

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
from etverify.bounds import (
    AFFINE_RULES,
    Affine,
    Interval,
    eval_closed_jaxpr_interval,
    eval_jaxpr_affine,
)
from etverify.bounds import affine_from_interval as from_interval
from etverify.bounds import interval as iv
from etverify.loop import ClosedLoop


class SegmentConfig(NamedTuple):
    """Step ``h`` (s), the longest segment ``t_max`` (s), ``window`` steps per child (a
    stretch of possible events), at most ``children`` per segment (the last one takes the
    rest of the stretch), ``events`` symbols for event times (the depth of a chain)."""

    h: float = 5e-4
    t_max: float = 1.0
    window: int = 4
    children: int = 8
    events: int = 24

    @property
    def steps(self) -> int:
        return int(np.ceil(self.t_max / self.h))


class SegmentOut(NamedTuple):
    """Per segment: ``sup_norm`` (upper bound of ``||xt||`` over it), ``done`` (ended before
    ``t_max`` with every a-priori enclosure holding), ``duration``; per child (a stretch of
    possible events, ``valid``): the affine state ``(c, h, err)`` of the event states, their
    reference times ``[ph_lo, ph_hi]`` and ``s_hi >= ||xt||`` there."""

    sup_norm: jnp.ndarray
    done: jnp.ndarray
    duration: jnp.ndarray
    valid: jnp.ndarray
    c: jnp.ndarray
    h: jnp.ndarray
    err: jnp.ndarray
    ph_lo: jnp.ndarray
    ph_hi: jnp.ndarray
    s_hi: jnp.ndarray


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
    # each switch lies strictly inside its bracket
    j_lo = jnp.searchsorted(bh, a, side="right")     # brackets ending at or before a
    j_hi = jnp.searchsorted(bl, b, side="left")      # brackets starting before b
    last = modes.shape[0] - 1
    picks = jnp.stack([modes[jnp.clip(j_lo + k, 0, last)] for k in range(3)])
    take = (j_lo + jnp.arange(3)) <= j_hi
    lo = jnp.min(jnp.where(take, picks, jnp.inf))
    hi = jnp.max(jnp.where(take, picks, -jnp.inf))
    many = (j_hi - j_lo) > 2
    return jnp.where(many, jnp.min(modes), lo), jnp.where(many, jnp.max(modes), hi)


def segment_kernel(problem, reference, cfg: SegmentConfig):
    """A jitted function of a batch of segments -> :class:`SegmentOut` (module docstring).
    Inputs per segment: the starting affine state ``(c, h, err)`` over ``K = N + m +
    cfg.events`` symbols (``z = [xt; xd; w]``, ``N`` entries), the held control's offset
    ``(a_c, a_h, a_err)`` (``u = gamma(xi(z)) + a``), ``depth`` (event symbols used),
    ``slack``, ``L_lo``, ``L_hi``, ``ph_lo``, ``ph_hi`` (the reference times of the starting
    states), and the mode table (shared)."""

    def build():
        fns = functions(problem, reference)
        n = problem.n
        r = float(problem.r)
        h = float(cfg.h)
        steps, W, C = cfg.steps, cfg.window, cfg.children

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

        def child_of(Ya: Affine, Fa: Affine, Gh: Interval, Fh: Interval, second, length,
                     symbol):
            """The states ``y(t_a + s)``, ``s`` in ``[0, length]``: ``Ya + s Fa + s^2/2 Gh``
            (Taylor, the mode known) or ``Ya + s Fh``, with ``s = length/2 (1 + eps)``,
            ``eps`` the fresh symbol ``symbol``."""
            half = 0.5 * length
            onehot = jax.nn.one_hot(symbol, Ya.K, dtype=jnp.float64)
            rad_F = Fa.radius()
            # s Fa = half Fa + half eps Fa.c + half eps (Fa - Fa.c); the last within half rad
            c2 = Ya.c + half * Fa.c
            h2 = Ya.h + half * Fa.h + (half * Fa.c)[:, None] * onehot[None, :]
            e2 = Ya.err + half * Fa.err + half * rad_F
            quad = Interval._raw(jnp.minimum(0.0, Gh.lower), jnp.maximum(0.0, Gh.upper)) \
                * jnp.float64(0.5) * (length * length)
            Y2 = _aff_plus_interval(_aff_add(Affine(c2, h2, jnp.zeros_like(e2)),
                                             Affine(jnp.zeros_like(c2),
                                                    jnp.zeros_like(h2), e2)), quad)
            mid = Fh.midpoint()
            radh = iv.round_up_nonneg(jnp.maximum(Fh.upper - mid, mid - Fh.lower))
            c1 = Ya.c + half * mid
            h1 = Ya.h + (half * mid)[:, None] * onehot[None, :]
            e1 = Ya.err + length * radh
            Y1 = _aff_add(Affine(c1, h1, jnp.zeros_like(e1)),
                          Affine(jnp.zeros_like(c1), jnp.zeros_like(h1), e1))
            return jax.tree_util.tree_map(lambda a, b: jnp.where(second, a, b), Y2, Y1)

        def one(Yc, Yh, Ye, Ac, Ah, Ae, depth, slack, L_lo, L_hi, ph_lo, ph_hi, table):
            N = Yc.shape[0]
            Y0 = Affine(Yc, Yh, Ye)
            m0_lo, m0_hi = _mode_window(table, ph_lo, ph_hi)
            M0 = Interval(m0_lo, m0_hi)
            # the mode as an affine form over the same symbols (a shared symbol count K)
            M0a = from_interval(M0, Yh.shape[-1])
            U = _aff_add(_aff(fns.control, Y0, M0a), Affine(Ac, Ah, Ae))
            XJ = _aff(fns.xi, Y0, M0a)
            symbol = N + U.shape[0] + depth

            def body(carry):
                (Y, k, done, ok, sup_s, dur, j, open_, cnt, Ya, Fa_a, Gh, Fh, second,
                 s_w, t_a, out, U, XJ) = carry
                Ub = U.to_interval()
                t = k.astype(jnp.float64) * h
                md_lo, md_hi = _mode_window(table, ph_lo + t, ph_hi + t + h)
                M = Interval(md_lo, md_hi)
                certain = md_lo == md_hi
                Yb = Y.to_interval()
                # 1. a-priori box over the step
                F0 = _int(fns.F, Yb, Ub, M)
                Zg = _widen(Yb + _hull0(F0 * jnp.float64(h)), 1.0, 1e-12)
                FZ = _int(fns.F, Zg, Ub, M)
                Z = Yb + _hull0(FZ * jnp.float64(h))
                step_ok = _subset(Z, Zg)
                # 2. the state at the step's end: order 2 where the mode is known
                Ma = from_interval(M, Y.K)
                Fa = _aff(fns.F, Y, U, Ma)
                GZ = _int(fns.G, Z, Ub, M)
                Y2 = _aff_plus_interval(_aff_add(Y, _aff_scale(Fa, h)),
                                        GZ * jnp.float64(0.5 * h * h))
                Y1 = _aff_plus_interval(Y, FZ * jnp.float64(h))
                Yn = jax.tree_util.tree_map(lambda a, b: jnp.where(certain, a, b), Y2, Y1)
                # 3. the trigger: over the step (events) and at its start (the end test)
                Ea = _aff_add(XJ, _aff_scale(_aff(fns.xi, Y, Ma), -1.0)).to_interval()
                E_step = Ea - _hull0(_int(fns.xi_rate, Z, Ub, M) * jnp.float64(h))
                sZ = _norm_interval(Interval(Z.lower[:n], Z.upper[:n]))
                _, h1_hi = trigger_lo_hi(E_step, sZ, L_lo, L_hi, slack)
                sY = _norm_interval(Interval(Yb.lower[:n], Yb.upper[:n]))
                h1y_lo, _ = trigger_lo_hi(Ea, sY, L_lo, L_hi, slack)
                # every trajectory fired or is in the ball at the step's start
                ended = (k > 0) & ((h1y_lo >= 0) | (sY.upper < r))
                done = done | ended
                live = ~done
                may = live & (h1_hi >= 0) & (sZ.upper >= r)
                # 4. stretches of possible events -> children
                start_w = may & ~open_
                Ya = jax.tree_util.tree_map(lambda a, b: jnp.where(start_w, a, b), Y, Ya)
                Fa_a = jax.tree_util.tree_map(lambda a, b: jnp.where(start_w, a, b), Fa, Fa_a)
                Gh = jax.tree_util.tree_map(
                    lambda a, b, c: jnp.where(start_w, a, jnp.where(open_ & live, c, b)),
                    GZ, Gh, iv.hull(Gh, GZ))
                Fh = jax.tree_util.tree_map(
                    lambda a, b, c: jnp.where(start_w, a, jnp.where(open_ & live, c, b)),
                    FZ, Fh, iv.hull(Fh, FZ))
                second = jnp.where(start_w, certain, second & (certain | ~live))
                s_w = jnp.where(start_w, sZ.upper, jnp.where(open_ & live,
                                                              jnp.maximum(s_w, sZ.upper), s_w))
                t_a = jnp.where(start_w, t, t_a)
                open_ = open_ | start_w
                cnt = jnp.where(start_w, 1, jnp.where(open_ & live, cnt + 1, cnt))
                last_step = (k + 1) >= steps
                close = open_ & ((done & ~live) | ~live | last_step | ~step_ok
                                 | ((cnt >= W) & (j < C - 1)))
                length = cnt.astype(jnp.float64) * h
                child = child_of(Ya, Fa_a, Gh, Fh, second, length, symbol)
                o_valid, o_c, o_h, o_e, o_pl, o_ph, o_s = out
                jj = jnp.minimum(j, C - 1)
                o_valid = o_valid.at[jj].set(jnp.where(close, True, o_valid[jj]))
                o_c = o_c.at[jj].set(jnp.where(close, child.c, o_c[jj]))
                o_h = o_h.at[jj].set(jnp.where(close, child.h, o_h[jj]))
                o_e = o_e.at[jj].set(jnp.where(close, child.err, o_e[jj]))
                o_pl = o_pl.at[jj].set(jnp.where(close, ph_lo + t_a, o_pl[jj]))
                o_ph = o_ph.at[jj].set(jnp.where(close, ph_hi + t_a + length, o_ph[jj]))
                o_s = o_s.at[jj].set(jnp.where(close, s_w, o_s[jj]))
                out = (o_valid, o_c, o_h, o_e, o_pl, o_ph, o_s)
                j = jnp.where(close, j + 1, j)
                open_ = open_ & ~close
                cnt = jnp.where(close, 0, cnt)
                sup_s = jnp.where(live, jnp.maximum(sup_s, sZ.upper), sup_s)
                ok = ok & (step_ok | ~live)
                dur = jnp.where(live, t + h, dur)
                Y = jax.tree_util.tree_map(lambda a, b: jnp.where(live, a, b), Yn, Y)
                done = done | ~step_ok
                return (Y, k + 1, done, ok, sup_s, dur, j, open_, cnt, Ya, Fa_a, Gh, Fh,
                        second, s_w, t_a, out, U, XJ)

            zI = Interval(jnp.zeros(N), jnp.zeros(N))
            out0 = (jnp.zeros(C, bool), jnp.zeros((C, N)), jnp.zeros((C,) + Yh.shape),
                    jnp.zeros((C, N)), jnp.zeros(C), jnp.zeros(C), jnp.zeros(C))
            init = (Y0, jnp.int32(0), jnp.bool_(False), jnp.bool_(True), jnp.float64(0.0),
                    jnp.float64(0.0), jnp.int32(0), jnp.bool_(False), jnp.int32(0), Y0, Y0,
                    zI, zI, jnp.bool_(True), jnp.float64(0.0), jnp.float64(0.0), out0, U, XJ)
            return init, body

        def run(Yc, Yh, Ye, Ac, Ah, Ae, depth, slack, L_lo, L_hi, ph_lo, ph_hi, table):
            axes = (0,) * 12 + (None,)
            args = (Yc, Yh, Ye, Ac, Ah, Ae, depth, slack, L_lo, L_hi, ph_lo, ph_hi, table)
            init = jax.vmap(lambda *a: one(*a)[0], in_axes=axes)(*args)

            def body(carry):
                return jax.vmap(lambda *a: one(*a[:13])[1](a[13]),
                                in_axes=axes + (0,))(*args, carry)

            def cond(carry):
                return (~jnp.all(carry[2])) & (carry[1][0] < steps)

            fin = jax.lax.while_loop(cond, body, init)
            Y, k, done, ok, sup_s, dur = fin[:6]
            o_valid, o_c, o_h, o_e, o_pl, o_ph, o_s = fin[16]
            return SegmentOut(sup_s, done & ok, dur, o_valid, o_c, o_h, o_e, o_pl, o_ph, o_s)

        return jax.jit(run)

    return kernel("reach_segment", problem, reference, cfg, build=build)
