"""Set-valued simulation of the hybrid event-triggered loop over cells of a region (the tube's
tight part; etverify/reach/_tube.py combines it with the Lyapunov bound).

A cell is a box of ``x(0)`` times an interval of phases. Its tracking errors at the step
times ``t_k = k h`` are a zonotope ``xt(t_k) in c + H eps`` whose first ``n`` generators are
the cell's own symbols (``x(0)``'s coordinates: they survive the whole run, so that the
dependence on the initial state is kept through the nearly linear loop) and the rest are
free generators that collect the enclosure errors (kept few by merging the smallest into a
box, Girard's reduction). The reference (``xd``, ``w``, ``v``) is known in closed form: per
step and phase interval it is a box from cone enclosures (certify's, ``reference.initial`` at
the ends and the rate bound between them).

**The held control** is carried as ``u = gamma(xi(t_k)) + d``, ``d`` in an interval ``D_k``
(at the step's start). ``d = gamma(xi(t_i)) - gamma(xi(t_k))`` for the last event ``t_i``,
so ``D_k`` comes from the possible values of ``e = xi(t_i) - xi(t_k)``: a ring buffer of
candidates ``E_l``, one per possible event step ``k - l`` (``l = 1 .. M``), each an affine
form in the cell's symbols plus an interval, updated by the step's increment
(``E_{l+1}(k+1) = E_l(k) - (xi(t_{k+1}) - xi(t_k))``), so that ``e`` grows from 0 after each
event as it does along a trajectory. ``d`` for a candidate is ``grad gamma . e`` (mean value
theorem, the gradient enclosed over the box that holds ``xi + theta e``).

**Event windows**: an event is possible in step ``k`` when ``||xt|| >= r`` may hold there and
the trigger (eqn:trig_con) may hold for some candidate (upper bound of ``L_i^T |e|`` against
a lower bound of the threshold), or the cell may still be before ``t_0``. A candidate is
dropped at ``t_k`` when the trigger surely holds there for every trajectory that kept it
(lower bound of ``L_i^T |e|``, ``L_i`` bounded below, above the threshold's upper bound,
``||xt|| >= r`` sure): such a trajectory had an event by ``t_k``. ``L_i`` is an interval:
``L_i <= L_0 <= L(sup ||xt(t_0)||)``, and ``L_i >= L(inf ||xt||)`` over the steps where it
may have been taken (adaptive: every possible event step; constant: ``t_0``).

**The flow over a step** (``u`` held): Taylor's formula in time with ``u`` frozen,
``x(t + h) = x + h F + int_0^h (h - s) F'(s) ds`` (``F = f(xt + xd, u) - f_r(xd, v)``,
``F' = F_x F + F_rho rho'``), the integral in ``h^2/2`` times ``F'`` over the step (the state
``x + [0, h] F(B)`` from the a-priori box ``B`` of the step, a checked Picard enclosure),
evaluated in affine arithmetic on the zonotope itself (its generators and ``rho``'s own
symbols as the noise symbols, so that the controller's cancellation of the plant's terms
survives and the dependence on the cell stays linear), plus, where an event may happen
inside the step, the effect of the new control on the rest of the step
(``h e^{h J} |F_u| (|D| + h |gamma'|)``), plus, where ``v`` may jump inside the step,
``h |F_v| |jump|``.

A cell whose candidate buffer overflows (a possible hold longer than ``M`` steps), or whose
a-priori enclosure fails, is *lost*: from then on it reports nothing and the tube falls back
on the Lyapunov bound there. Float rounding of the zonotope's centre and generators is
covered by a relative pad (``PAD``) on every new box.

**What it reaches (measured, spring Case I, one cell ``x(0)`` in ``[4.5, 5]^2``, phases
``[0, 0.1]``)**: sound against 64 simulated trajectories over 1 s, and the first window's
bound is within 1.04 of the largest simulated ``||xt||``; but ``D_k`` enters every step as a
fresh interval (radius ~17 on ``xt2'`` early in the transient: the hold's ``d`` ranges over
``[0, tau_max gamma']`` for all the admissible candidates at once), so the free part of the
zonotope grows (``xt2``'s radius 0.28 -> 4.4 in 40 ms), the candidates widen, their lower
bounds fall to 0, none is dropped any more, ``D`` grows with them and the cell is lost
within tens of milliseconds (the tube is then the Lyapunov one: ratio 5.4 at 0.1 s). A
trajectory's ``d`` is a sawtooth consistent over time; keeping that consistency needs one
zonotope of ``(xt, xi(t_i))`` per lag class (the trajectories whose last event was ``l``
steps ago), ``M`` flows per cell and step instead of one: not done. The step's compilation
takes minutes (the affine interpreter unrolled in a scanned, vmapped body), so the route is
opt-in (``reach_tube(..., cells=(per_axis, phase_cells))``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from etverify._cache import kernel
from etverify.bounds import Affine, Interval, affine_inclusion, eval_jaxpr_affine, natural_inclusion
from etverify.bounds import affine_from_interval as from_interval

PAD = 1e-9  # relative pad on every box built from float arithmetic (rounding of c, H, products)
TINY_PAD = 1e-12  # absolute part of the same pad
THRESHOLD_PIECES = 8  # sub-intervals of an ||xt|| range for the threshold's bounds


class SimConfig(NamedTuple):
    """Static settings: step ``h`` (s), steps per output window, buffer length ``M`` (steps
    of hold a candidate may reach), free generators per state coordinate."""

    step: float = 1e-3
    per_window: int = 10
    buffer: int = 160
    free_per_dim: int = 2
    policy: str = "adaptive"


class RefTables(NamedTuple):
    """Per step (leading axis) and phase cell: boxes of ``rho = [xd; v]``, of its smooth
    rate, of ``w``, and whether ``v`` may jump in the step (``jump``: the width of ``v``'s
    box there, 0 where it cannot)."""

    rho_lo: jnp.ndarray
    rho_hi: jnp.ndarray
    drho_lo: jnp.ndarray
    drho_hi: jnp.ndarray
    w_lo: jnp.ndarray
    w_hi: jnp.ndarray
    jump: jnp.ndarray


class CellOut(NamedTuple):
    """Per window (leading axis) and cell: the box and norm bound of ``xt``, whether an event
    may occur, the event states' box (``[xt; xd; w]``), and ``lost``."""

    xt_lo: jnp.ndarray
    xt_hi: jnp.ndarray
    norm_hi: jnp.ndarray
    norm_lo_min: jnp.ndarray
    event: jnp.ndarray
    ev_lo: jnp.ndarray
    ev_hi: jnp.ndarray
    lost: jnp.ndarray


def _pad(x):
    return jnp.abs(x) * PAD + TINY_PAD


def _mid_rad(lo, hi):
    c = 0.5 * (lo + hi)
    return c, 0.5 * (hi - lo) + _pad(c) + _pad(hi - lo)


# ----------------------------------------------------------------------- the model's pieces


class _Pieces:
    """The problem's functions in the split ``xt``, ``rho = [xd; v]`` used here, and their
    enclosures (built once per problem and reference: the kernel cache)."""

    def __init__(self, problem, reference, h: float):
        n, q = problem.n, problem.q
        self.n, self.q, self.m = n, q, problem.m
        self.d = 2 * n + q
        self.r = float(problem.r)

        def gamma(xt, rho):
            return problem.controller(jnp.concatenate([xt, rho]))

        def F(xt, rho, u):
            xd, v = rho[:n], rho[n:]
            return problem.plant(xt + xd, u) - reference.dynamics(xd, v)

        def Fdot(xt, rho, drho, u):  # d/dt F with u frozen
            return jax.jvp(lambda a, b: F(a, b, u), (xt, rho), (F(xt, rho, u), drho))[1]

        def Phi(xt, rho, drho, step_rho, step_x, d):
            # Taylor's formula with u frozen: x(t + h) = x + h F + int (h - s) F'(s) ds, the
            # last term in h^2/2 hull F' over the step (x + step_x, rho + step_rho)
            u = gamma(xt, rho) + d
            return xt + h * F(xt, rho, u) + (0.5 * h * h) * Fdot(xt + step_x, rho + step_rho,
                                                                   drho, u)

        self.gamma, self.F, self.Fdot, self.Phi = gamma, F, Fdot, Phi
        nr = n + q
        structs = [jax.ShapeDtypeStruct((k,), jnp.float64)
                   for k in (n, nr, nr, nr, n, problem.m)]
        self.Phi_jaxpr = jax.make_jaxpr(Phi)(*structs)
        self.grad_gamma = affine_inclusion(lambda y: jax.jacfwd(
            lambda z: gamma(z[:n], z[n:]))(y))
        self.F_I = natural_inclusion(F)
        self.gamma_I = natural_inclusion(gamma)
        self.Fjac_I = natural_inclusion(lambda x, rho, u: jax.jacfwd(F, (0, 1, 2))(x, rho, u))
        self.gdot_I = natural_inclusion(lambda x, rho, dx, drho: jax.jvp(
            gamma, (x, rho), (dx, drho))[1])
        self.threshold_I = natural_inclusion(problem.trigger_threshold)
        self.L_I = natural_inclusion(problem.lipschitz)


def _splitter(sizes):
    edges = np.cumsum([0] + list(sizes))

    def split(y):
        return tuple(y[a:b] for a, b in zip(edges[:-1], edges[1:]))

    return split


def _box(lo, hi):
    return Interval(lo, hi)


def _cat(*ivs):
    return Interval(jnp.concatenate([a.lower for a in ivs]),
                    jnp.concatenate([a.upper for a in ivs]))


def _pt(x):
    return Interval(x, x)


def _threshold_bounds(P: _Pieces, s_lo, s_hi):
    """Lower and upper bounds of ``sigma alpha3 / beta`` over ``[max(s_lo, r), max(s_hi, r)]``
    (natural inclusions over ``THRESHOLD_PIECES`` geometric pieces)."""
    a = jnp.maximum(s_lo, P.r)
    b = jnp.maximum(s_hi, a)
    frac = jnp.linspace(0.0, 1.0, THRESHOLD_PIECES + 1)
    ratio = jnp.log(b / a)
    edges = a * jnp.exp(ratio * frac)
    edges = edges.at[0].set(a).at[-1].set(b)
    lo_e = jnp.minimum(edges[:-1], edges[1:])
    hi_e = jnp.maximum(edges[:-1], edges[1:])
    th = jax.vmap(lambda x, y: P.threshold_I(Interval(x, y)))(lo_e, hi_e)
    return jnp.min(th.lower), jnp.max(th.upper)


def _norm_range(lo, hi):
    mig = jnp.where((lo <= 0) & (hi >= 0), 0.0, jnp.minimum(jnp.abs(lo), jnp.abs(hi)))
    mag = jnp.maximum(jnp.abs(lo), jnp.abs(hi))
    return jnp.sqrt(jnp.sum(mig * mig)) * (1 - 1e-12), jnp.sqrt(jnp.sum(mag * mag)) * (1 + 1e-12)


class _State(NamedTuple):
    c: jnp.ndarray      # (n,)
    H: jnp.ndarray      # (n, K), first n columns the cell's symbols
    Ec: jnp.ndarray     # (M, d) candidate centres
    Eh: jnp.ndarray     # (M, d, n) their cell-symbol coefficients
    Er: jnp.ndarray     # (M, d) their interval radii
    EL: jnp.ndarray     # (M, d) lower bound of L_i of the trajectories that keep them
    adm: jnp.ndarray    # (M,) admissible
    L_lo: jnp.ndarray   # (d,)
    L_hi: jnp.ndarray   # (d,)
    unstarted: jnp.ndarray  # maybe some trajectory before t_0
    lost: jnp.ndarray
    u0: jnp.ndarray     # cell started at t = 0 with the event there (d = 0 exactly at k = 0)


def _step(P: _Pieces, cfg: SimConfig, st: _State, ref):
    """One step of a cell (see the module doc). ``ref``: this step's reference boxes for the
    cell's phase interval (``rho``, ``drho``, ``w``, ``jump``). Returns the new state and the
    step's output: the a-priori box, whether an event may occur, its norm range."""
    n, d_dim, h = P.n, P.d, cfg.step
    rho_lo, rho_hi, drho_lo, drho_hi, w_lo, w_hi, jump = ref
    rho_I, drho_I = _box(rho_lo, rho_hi), _box(drho_lo, drho_hi)
    absH = jnp.abs(st.H)
    zr = jnp.sum(absH, 1) + _pad(st.c)
    x_lo, x_hi = st.c - zr, st.c + zr
    X_I = _box(x_lo, x_hi)
    s_lo_k, s_hi_k = _norm_range(x_lo, x_hi)

    # D_k: the held control's offset from the admissible candidates (and u = 0 before t_0)
    E_mag = jnp.abs(st.Ec) + jnp.sum(jnp.abs(st.Eh), -1) + st.Er
    e_lo = jnp.min(jnp.where(st.adm[:, None], -E_mag, 0.0), 0)
    e_hi = jnp.max(jnp.where(st.adm[:, None], E_mag, 0.0), 0)
    xi_lo = jnp.concatenate([x_lo, rho_lo])
    xi_hi = jnp.concatenate([x_hi, rho_hi])
    G_box = _box(xi_lo + e_lo, xi_hi + e_hi)
    g = P.grad_gamma(G_box)
    g_lo, g_hi = g.lower.reshape(-1, d_dim), g.upper.reshape(-1, d_dim)  # (m, d)
    gm, gr = 0.5 * (g_lo + g_hi), 0.5 * (g_hi - g_lo)
    # per candidate: d = gm . E + gr . |E|
    dc = jnp.einsum("jd,md->mj", gm, st.Ec)                     # (M, m)
    dh = jnp.einsum("jd,mdk->mjk", gm, st.Eh)                   # (M, m, n)
    drad = (jnp.sum(jnp.abs(dh), -1) + jnp.einsum("jd,md->mj", jnp.abs(gm), st.Er)
            + jnp.einsum("jd,md->mj", gr, E_mag))
    drad = drad + _pad(dc) + _pad(drad)
    D_lo = jnp.min(jnp.where(st.adm[:, None], dc - drad, jnp.inf), 0)
    D_hi = jnp.max(jnp.where(st.adm[:, None], dc + drad, -jnp.inf), 0)
    gam = P.gamma_I(X_I, rho_I)
    D_lo = jnp.where(st.unstarted, jnp.minimum(D_lo, -gam.upper), D_lo)
    D_hi = jnp.where(st.unstarted, jnp.maximum(D_hi, -gam.lower), D_hi)
    D_lo = jnp.where(st.u0, 0.0, D_lo)
    D_hi = jnp.where(st.u0, 0.0, D_hi)
    D_ok = jnp.all(jnp.isfinite(D_lo) & jnp.isfinite(D_hi))
    D_lo = jnp.where(D_ok, D_lo, 0.0)
    D_hi = jnp.where(D_ok, D_hi, 0.0)
    D_I = _box(D_lo, D_hi)

    # the a-priori box of the step (Picard): B >= X + [0, h] F(B, rho, U), checked
    def rates(B):
        gB = P.gamma_I(B, rho_I)
        U = Interval(jnp.minimum(gam.lower + D_lo, gB.lower),
                     jnp.maximum(gam.upper + D_hi, gB.upper))
        return P.F_I(B, rho_I, U), U

    Fx, _ = rates(X_I)
    grow_lo = jnp.minimum(0.0, h * Fx.lower)
    grow_hi = jnp.maximum(0.0, h * Fx.upper)
    span = (grow_hi - grow_lo) + 1e-9 * (1 + jnp.abs(st.c))
    B = _box(x_lo + grow_lo - span, x_hi + grow_hi + span)
    FB, U_B = rates(B)
    apriori_ok = jnp.all((x_lo + jnp.minimum(0.0, h * FB.lower) >= B.lower)
                         & (x_hi + jnp.maximum(0.0, h * FB.upper) <= B.upper))
    s_lo_B, s_hi_B = _norm_range(B.lower, B.upper)

    # events possible in the step?
    grow_xi = jnp.concatenate([jnp.maximum(jnp.abs(FB.lower), jnp.abs(FB.upper)),
                               jnp.maximum(jnp.abs(drho_lo), jnp.abs(drho_hi))]) * h
    grow_xi = grow_xi + jnp.concatenate([jnp.zeros(2 * n), jump])
    th_lo_B, _ = _threshold_bounds(P, s_lo_B, s_hi_B)
    lhs_hi = jnp.sum(st.L_hi[None, :] * (E_mag + grow_xi[None, :]), -1)
    trig_possible = jnp.any(st.adm & (lhs_hi >= th_lo_B))
    event = (s_hi_B >= P.r) & (trig_possible | st.unstarted)

    # the step: Taylor's formula in affine arithmetic over the zonotope (x's generators)
    # and rho's own symbols (so that the plant's and the controller's terms cancel)
    K = st.H.shape[1]
    nr = n + P.q
    Kt = K + nr
    rc, rr = _mid_rad(rho_lo, rho_hi)
    x_aff = Affine(st.c, jnp.concatenate([st.H, jnp.zeros((n, nr))], 1), jnp.zeros(n))
    rho_aff = Affine(rc, jnp.concatenate([jnp.zeros((nr, K)), jnp.diag(rr)], 1), jnp.zeros(nr))
    step_x = _box(jnp.minimum(0.0, h * FB.lower), jnp.maximum(0.0, h * FB.upper))
    jz = jnp.concatenate([jnp.zeros(n), jump])
    step_rho = _box(jnp.minimum(0.0, h * drho_lo) - jz, jnp.maximum(0.0, h * drho_hi) + jz)
    ins = [x_aff, rho_aff] + [from_interval(box_I, Kt) for box_I in (drho_I, step_rho, step_x, D_I)]
    out = eval_jaxpr_affine(P.Phi_jaxpr.jaxpr, P.Phi_jaxpr.consts, *ins)[0]
    pc = out.c
    H_step = out.h[:, :K]
    box = out.err + jnp.sum(jnp.abs(out.h[:, K:]), 1)
    Fx_o, Fr_o, Fu = P.Fjac_I(B, rho_I, U_B)
    # a jump of v inside the step
    Fv_mag = jnp.maximum(jnp.abs(Fr_o.lower[:, n:]), jnp.abs(Fr_o.upper[:, n:]))
    box = box + h * (Fv_mag @ jump)
    # an event inside the step: the new control on the rest of it
    Jn = jnp.max(jnp.sum(jnp.maximum(jnp.abs(Fx_o.lower), jnp.abs(Fx_o.upper)), 1))
    Fu_mag = jnp.maximum(jnp.abs(Fu.lower), jnp.abs(Fu.upper))
    gdot = P.gdot_I(B, rho_I, FB, drho_I)
    du = jnp.maximum(jnp.abs(D_lo), jnp.abs(D_hi)) + h * jnp.maximum(
        jnp.abs(gdot.lower), jnp.abs(gdot.upper)) + jnp.where(st.unstarted, jnp.maximum(
            jnp.abs(gam.lower), jnp.abs(gam.upper)), 0.0)
    box = box + jnp.where(event, h * jnp.exp(h * Jn) * (Fu_mag @ du), 0.0)
    box = box + _pad(box)
    c_new = pc
    H_new = _reduce(H_step, box, n)

    # candidates: age by one step (E_{l+1} = E_l - increment), a new one if an event may
    # have happened in this step, drop those that surely fired by t_{k+1}
    inc_c = c_new - st.c
    inc_h = H_step[:, :n] - st.H[:, :n]
    inc_r = jnp.sum(jnp.abs(H_step[:, n:] - st.H[:, n:]), 1) + box + _pad(inc_c)
    rinc_c, rinc_r = _mid_rad(h * drho_lo, h * drho_hi)
    rinc_r = rinc_r + jnp.concatenate([jnp.zeros(n), jump])
    Ic = jnp.concatenate([inc_c, rinc_c])
    Ih = jnp.concatenate([inc_h, jnp.zeros((n + P.q, n))], 0)
    Ir = jnp.concatenate([inc_r, rinc_r])
    Ec = jnp.concatenate([jnp.zeros((1, d_dim)), st.Ec[:-1] - Ic[None]], 0)
    Eh = jnp.concatenate([jnp.zeros((1, d_dim, n)), st.Eh[:-1] - Ih[None]], 0)
    Er = jnp.concatenate([jnp.zeros((1, d_dim)), st.Er[:-1] + Ir[None]], 0)
    # the new candidate: an event at s in the step, e = xi(s) - xi(t_{k+1})
    new_c, new_r = _mid_rad(-h * jnp.concatenate([FB.upper, drho_hi]),
                            -h * jnp.concatenate([FB.lower, drho_lo]))
    new_r = new_r + jnp.concatenate([jnp.zeros(2 * n), jump])
    # the interval -[0, h] rate holds 0 and -h rate: take the hull with 0
    lo_new = jnp.minimum(new_c - new_r, 0.0)
    hi_new = jnp.maximum(new_c + new_r, 0.0)
    new_c, new_r = _mid_rad(lo_new, hi_new)
    Ec = Ec.at[0].set(new_c)
    Er = Er.at[0].set(new_r)
    # L_i's bounds after an event in this step
    sL = jnp.maximum(s_lo_B, P.r)
    L_here = P.L_I(Interval(sL, sL)).lower
    if cfg.policy == "adaptive":
        L_lo = jnp.where(event, jnp.minimum(st.L_lo, L_here), st.L_lo)
    else:
        L_r = P.L_I(Interval(jnp.float64(P.r), jnp.float64(P.r))).lower
        L_lo = jnp.where(event & st.unstarted, jnp.minimum(st.L_lo, L_r), st.L_lo)
    EL = jnp.concatenate([L_lo[None], st.EL[:-1]], 0)
    overflow = st.adm[-1]
    adm = jnp.concatenate([event[None], st.adm[:-1]])
    # exclusion at t_{k+1}
    zr_new = jnp.sum(jnp.abs(H_new), 1) + _pad(c_new)
    s_lo_n, s_hi_n = _norm_range(c_new - zr_new, c_new + zr_new)
    _, th_hi_n = _threshold_bounds(P, s_lo_n, s_hi_n)
    E_mig = jnp.maximum(jnp.abs(Ec) - jnp.sum(jnp.abs(Eh), -1) - Er, 0.0)
    fired = (s_lo_n >= P.r) & (jnp.sum(EL * E_mig, -1) > th_hi_n)
    adm = adm & ~fired
    unstarted = st.unstarted & ~(s_lo_n >= P.r)
    lost = st.lost | overflow | ~apriori_ok | ~D_ok | ~jnp.all(jnp.isfinite(H_new)) \
        | ~jnp.all(jnp.isfinite(c_new))
    new = _State(c_new, H_new, Ec, Eh, Er, EL, adm, L_lo, st.L_hi, unstarted, lost,
                 jnp.zeros((), bool))
    ev_box = (B.lower, B.upper)
    ev_out = event | st.u0  # the event at t_0 = 0 of a cell outside the ball
    return new, (B.lower, B.upper, s_hi_B, s_lo_B, ev_out, ev_box, w_lo, w_hi, rho_lo, rho_hi)


def _reduce(H_cells_and_free, box, n):
    """``[cell gens | free gens | diag(box)]`` back to the same number of free generators:
    the ``2 n`` smallest free ones (by 1-norm) become one box (``n`` diagonal columns)."""
    cells = H_cells_and_free[:, :n]
    free = jnp.concatenate([H_cells_and_free[:, n:], jnp.diag(box)], 1)
    norms = jnp.sum(jnp.abs(free), 0)
    order = jnp.argsort(norms)
    small = free[:, order[:2 * n]]
    keep = free[:, order[2 * n:]]
    merged = jnp.diag(jnp.sum(jnp.abs(small), 1) * (1 + 1e-12))
    return jnp.concatenate([cells, keep, merged], 1)


def _init_state(P: _Pieces, cfg: SimConfig, x_lo, x_hi, ref0_lo, ref0_hi):
    """The cell's state at ``t = 0``: ``xt(0) = x(0) - xd(phi)``, with ``x(0)``'s symbols as
    the first ``n`` generators and ``xd(phi)``'s box as free ones."""
    n, d, M = P.n, P.d, cfg.buffer
    xc, xr = _mid_rad(x_lo, x_hi)
    dc, dr = _mid_rad(ref0_lo[:n], ref0_hi[:n])
    c = xc - dc
    free = jnp.zeros((n, cfg.free_per_dim * n))
    free = free.at[:, :n].set(jnp.diag(dr + _pad(c)))
    H = jnp.concatenate([jnp.diag(xr), free], 1)
    zr = jnp.sum(jnp.abs(H), 1)
    s_lo, s_hi = _norm_range(c - zr, c + zr)
    started = s_lo >= P.r
    L_start = P.L_I(Interval(s_lo, s_lo)).lower
    R0 = jnp.maximum(s_hi, P.r)
    L_hi = P.L_I(Interval(R0, R0)).upper
    L_lo = jnp.where(started, L_start, jnp.inf)
    Ec = jnp.zeros((M, d))
    adm = jnp.zeros(M, bool).at[0].set(started)
    EL = jnp.full((M, d), jnp.inf).at[0].set(L_lo)
    return _State(c, H, Ec, jnp.zeros((M, d, n)), jnp.zeros((M, d)), EL, adm, L_lo, L_hi,
                  ~started, jnp.zeros((), bool), started)


def build_runner(problem, reference, cfg: SimConfig):
    """``run(x_lo, x_hi, phase_index, ref0_lo, ref0_hi, tables) -> CellOut`` for a batch of
    cells (jitted, vmapped over cells, scanned over windows and steps)."""
    def build():
        P = _Pieces(problem, reference, cfg.step)

        def one_cell(x_lo, x_hi, p_idx, ref0_lo, ref0_hi, tables: RefTables):
            st0 = _init_state(P, cfg, x_lo, x_hi, ref0_lo, ref0_hi)

            def step(st, tab):
                ref = tuple(a[p_idx] for a in tab)
                new, out = _step(P, cfg, st, ref)
                return new, out

            def window(st, tabs):
                lost_before = st.lost
                st, outs = jax.lax.scan(step, st, tabs)
                b_lo, b_hi, s_hi, s_lo, ev, (e_lo, e_hi), w_lo, w_hi, r_lo, r_hi = outs
                big = jnp.inf
                evm = ev[:, None]
                ev_x_lo = jnp.min(jnp.where(evm, e_lo, big), 0)
                ev_x_hi = jnp.max(jnp.where(evm, e_hi, -big), 0)
                nn = P.n
                ev_r_lo = jnp.min(jnp.where(evm, jnp.concatenate(
                    [r_lo[:, :nn], w_lo], 1), big), 0)
                ev_r_hi = jnp.max(jnp.where(evm, jnp.concatenate(
                    [r_hi[:, :nn], w_hi], 1), -big), 0)
                out = CellOut(jnp.min(b_lo, 0), jnp.max(b_hi, 0), jnp.max(s_hi),
                              jnp.min(s_lo), jnp.any(ev),
                              jnp.concatenate([ev_x_lo, ev_r_lo]),
                              jnp.concatenate([ev_x_hi, ev_r_hi]), st.lost | lost_before)
                return st, out

            _, outs = jax.lax.scan(window, st0, tables)
            return outs

        return jax.jit(jax.vmap(one_cell, in_axes=(0, 0, 0, 0, 0, None)))

    return kernel("reach_tube_cells", problem, reference, cfg, build=build)


def reference_tables(problem, reference, rate, phase_edges, steps: int, h: float,
                     per_window: int, windows: int) -> RefTables:
    """:class:`RefTables` for phase cells ``[phase_edges[p], phase_edges[p + 1]]`` and steps
    ``[k h, (k + 1) h]``, shaped ``(windows, per_window, P, ...)``."""
    from etverify.bounds import reference_state_cells as _reference_cells
    from etverify.bounds import sampled_modes as _sampled_modes

    n = problem.n
    P_cells = len(phase_edges) - 1
    k = np.arange(steps)
    a = (k[:, None] * h + phase_edges[None, :-1]).ravel()
    b = ((k[:, None] + 1) * h + phase_edges[None, 1:]).ravel()
    lo, hi = _reference_cells(reference, n, rate, jnp.asarray(a), jnp.asarray(b))
    lo, hi = np.asarray(lo), np.asarray(hi)
    xd_lo, xd_hi, w_lo, w_hi = lo[:, :n], hi[:, :n], lo[:, n:], hi[:, n:]
    if reference.has_jumps:
        t, modes = _sampled_modes(reference, float(a.min()) - 1e-3, float(b.max()) + 1e-3, 1e-3)
        spacing = t[1] - t[0]
        ia = np.clip(np.floor((a - t[0]) / spacing).astype(int) - 1, 0, len(t) - 1)
        ib = np.clip(np.ceil((b - t[0]) / spacing).astype(int) + 1, 0, len(t) - 1)
        # sliding min / max over [ia, ib] (ranges of equal length per phase cell)
        m_lo = np.empty(len(a))
        m_hi = np.empty(len(a))
        for p in range(P_cells):  # one vectorized window length per phase cell
            sel = np.arange(p, len(a), P_cells)
            width = int((ib[sel] - ia[sel]).max()) + 1
            pad_modes = np.concatenate([modes, np.full(width, modes[-1])])
            view = np.lib.stride_tricks.sliding_window_view(pad_modes, width)
            m_lo[sel] = view[ia[sel]].min(1)
            m_hi[sel] = view[ia[sel]].max(1)
    else:
        m0 = float(np.asarray(reference.initial(jnp.float64(0.0))[2]))
        m_lo = m_hi = np.full(len(a), m0)

    @jax.jit
    def derived(xd_lo, xd_hi, w_lo, w_hi, m_lo, m_hi):
        def one(xl, xh, wl, wh, ml, mh):
            W = Interval(wl, wh)
            mode = Interval(ml, mh)
            v = natural_inclusion(reference.exo_output)(W, mode)
            xd = Interval(xl, xh)
            dxd = natural_inclusion(reference.dynamics)(xd, v)
            dv = natural_inclusion(lambda w, md: jax.jvp(
                lambda ww: reference.exo_output(ww, md), (w,),
                (reference.exo_dynamics(w),))[1])(W, mode)
            return v.lower, v.upper, dxd.lower, dxd.upper, dv.lower, dv.upper
        return jax.vmap(one)(xd_lo, xd_hi, w_lo, w_hi, m_lo, m_hi)

    v_lo, v_hi, dxd_lo, dxd_hi, dv_lo, dv_hi = (np.asarray(x) for x in derived(
        jnp.asarray(xd_lo), jnp.asarray(xd_hi), jnp.asarray(w_lo), jnp.asarray(w_hi),
        jnp.asarray(m_lo), jnp.asarray(m_hi)))
    jumps = m_lo < m_hi
    # between jumps v is smooth (dv); a possible jump's size is bounded by the box of v
    jump = np.where(jumps[:, None], v_hi - v_lo, 0.0)

    def shape(x):
        x = np.asarray(x, np.float64).reshape(steps, P_cells, *x.shape[1:])
        return jnp.asarray(x.reshape(windows, per_window, P_cells, *x.shape[2:]))

    return RefTables(shape(np.concatenate([xd_lo, v_lo], 1)),
                     shape(np.concatenate([xd_hi, v_hi], 1)),
                     shape(np.concatenate([dxd_lo, dv_lo], 1)),
                     shape(np.concatenate([dxd_hi, dv_hi], 1)),
                     shape(w_lo), shape(w_hi), shape(jump))


def cell_grid(x0_lo, x0_hi, per_axis, phase_lo, phase_hi, phase_cells):
    """Cells of a regular grid: ``(x_lo, x_hi, phase_index)`` and the phase edges."""
    from etverify.certify import grid_boxes

    n = len(x0_lo)
    counts = [per_axis if x0_hi[j] > x0_lo[j] else 1 for j in range(n)]
    xlo, xhi = grid_boxes(np.asarray(x0_lo), np.asarray(x0_hi), counts)
    pc = phase_cells if phase_hi > phase_lo else 1
    edges = np.linspace(phase_lo, phase_hi, pc + 1)
    edges[-1] = phase_hi
    X_lo = np.repeat(xlo, pc, 0)
    X_hi = np.repeat(xhi, pc, 0)
    p_idx = np.tile(np.arange(pc), len(xlo))
    return X_lo, X_hi, p_idx, edges


