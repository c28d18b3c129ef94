"""A certified ultimate bound: ``sup ||xt(t)||`` after the first entry into the r-ball.

After the first entry, ``||xt|| > r`` only on *excursions*, each starting at an exit from the
ball (``||xt|| = r``) at some reference time ``theta`` in the range covered. At an exit
either the trigger already holds and an event fires at the crossing (``e = 0`` from a state
on the r-sphere: branch A), or it does not (branch B): ``L_j^T |e_x| < sigma alpha3(r) /
beta(r) =: thr(r)`` and the control stays held, ``u = gamma(xi_x) + a`` with ``|a| <=
L_j^T |e_x| < thr(r)`` (eqn:lip_gamma), and leaving the ball needs ``d||xt||^2/dt >= 0``
there. Every event during an excursion is at a state with ``||xt|| >= r``; from it the next
segment has ``e = 0`` and ``L_i`` in ``[L(r), L(||xt(t_i)||)]`` (adaptive: ``L_i =
min(L_{i-1}, L(||xt(t_i)||))`` and every event has ``||xt|| >= r``, ``L`` non-decreasing;
constant: ``[L(r), L0_cap]``).

So the excursions are closed under a finite abstraction: *event cells* (boxes of a grid of
``xt`` of width ``cell`` times reference-time cells of width ``dtheta``, aligned to the
exosystem's switches). From every cell the held-control segment is enclosed
(:mod:`etverify.reach._segment`); its possible event states are mapped to the cells they meet,
which are explored in turn until no new cell appears. The bound is the largest ``||xt||`` over
every segment explored (and ``r``, inside the ball); it holds for every trajectory that
enters the ball, whatever its initial state (region independent), at reference times in the
range covered.
"""

from __future__ import annotations

import itertools
import math
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from etverify._cache import kernel
from etverify.bounds import Interval, eval_jaxpr_affine, natural_inclusion, switch_brackets
from etverify.bounds import affine_from_box as from_box
from etverify.bounds import reference_rates as _reference_rate_bound
from etverify.bounds import reference_state_cells as _reference_cells
from etverify.reach._segment import SegmentConfig, functions, segment_kernel

CHUNK = 1024  # cells per compiled batch
# Bytes the affine forms of one generation of segments may take (their coefficient arrays,
# about (N + m) x K doubles a segment): past this the exploration is not attempted (or not
# continued), so that a fine cover of a sphere in n >= 3 ends with a note, not a memory error.
FORMS_MEMORY_CAP = 2 * 1024**3
MAX_EXIT_COMBINATIONS = 4_000_000  # (sphere piece, reference cell, exit kind) before the filter


def _forms_bytes(count: int, N: int, m: int, K: int) -> int:
    """Bytes of ``count`` segments' affine forms (state, held offset, their errors and the
    per-segment scalars), as one generation holds them."""
    return 8 * int(count) * ((N + m) * (K + 1) + 4 * N + 16)


class UltimateBound(NamedTuple):
    """``bound``: certified ``sup ||xt||`` after the first entry (``inf`` when not proven);
    ``proven``: every segment explored ended and the exploration closed; the rest describes
    the abstraction and the work (see :func:`ultimate_bound`)."""

    bound: float
    proven: bool
    sup_branch_a: float
    sup_branch_b: float
    sup_after_event: float
    cells: int
    exit_cells: int
    segments: int
    longest_segment: float
    largest_event_norm: float
    theta_lo: float
    theta_hi: float
    cell: float
    dtheta: float
    h: float
    seconds: float
    notes: tuple


def _padded(a: np.ndarray, size: int):
    """``a`` with its last row repeated up to ``size`` rows, as a JAX array."""
    pad = size - len(a)
    return jnp.asarray(np.concatenate([a, np.repeat(a[-1:], pad, 0)]) if pad else a)


def _refined_switches(reference, lo: float, hi: float):
    """Brackets ``[bl_k, bh_k]`` (width <= 1e-9 s) holding every switch of the exosystem's mode
    at reference times in ``[lo, hi]``, and the modes between them (``modes[j]`` between
    bracket ``j - 1`` and ``j``)."""
    modes_of = kernel("reference_modes", reference,
                      build=lambda: jax.jit(jax.vmap(lambda p: reference.initial(p)[2])))
    if not reference.has_jumps:
        m = float(np.asarray(modes_of(jnp.asarray([lo])))[0])
        return np.array([np.inf]), np.array([np.inf]), np.array([m, m])
    b_lo, b_hi, _ = switch_brackets(reference, lo, hi)
    b_lo, b_hi = np.asarray(b_lo), np.asarray(b_hi)
    keep = np.isfinite(b_lo)
    a, b = b_lo[keep], b_hi[keep]
    ma = np.asarray(modes_of(jnp.asarray(a)))
    for _ in range(60):
        if np.all(b - a <= 1e-9):
            break
        c = 0.5 * (a + b)
        mc = np.asarray(modes_of(jnp.asarray(c)))
        same = mc == ma
        a = np.where(same, c, a)
        b = np.where(same, b, c)
    # a pad covers the float evaluation of the switch instant
    bl, bh = a - 1e-9, b + 1e-9
    mids = np.concatenate([[lo - 1.0], 0.5 * (bh[:-1] + bl[1:]), [hi + 1.0]]) if len(a) else \
        np.array([lo, hi])
    if len(a) == 0:
        m = float(np.asarray(modes_of(jnp.asarray([lo])))[0])
        return np.array([np.inf]), np.array([np.inf]), np.array([m, m])
    modes = np.asarray(modes_of(jnp.asarray(mids)))
    return bl, bh, modes


def _phase_edges(lo: float, hi: float, dtheta: float, bl, bh) -> np.ndarray:
    cells = max(1, int(math.ceil((hi - lo) / dtheta)))
    edges = np.linspace(lo, hi, cells + 1)
    extra = np.concatenate([bl[np.isfinite(bl)], bh[np.isfinite(bh)]])
    extra = extra[(extra > lo) & (extra < hi)]
    return np.unique(np.concatenate([edges, extra]))


def _padded_table(bl, bh, modes, size: int | None = None):
    k = len(bl)
    size = size or max(8, 1 << int(np.ceil(np.log2(max(k, 1)))))
    pbl = np.full(size, np.inf)
    pbh = np.full(size, np.inf)
    pm = np.full(size + 1, modes[-1])
    pbl[:k], pbh[:k], pm[:k + 1] = bl, bh, modes
    return jnp.asarray(pbl), jnp.asarray(pbh), jnp.asarray(pm)


def _box_norms(lo: np.ndarray, hi: np.ndarray):
    """Smallest and largest ``||x||`` over boxes (rows), rounded outward a little."""
    near = np.where((lo <= 0) & (hi >= 0), 0.0, np.minimum(np.abs(lo), np.abs(hi)))
    far = np.maximum(np.abs(lo), np.abs(hi))
    return (np.sqrt(np.sum(near * near, 1)) * (1 - 1e-12),
            np.sqrt(np.sum(far * far, 1)) * (1 + 1e-12))


def _L_upper(problem):
    def build():
        inc = natural_inclusion(lambda R: problem.lipschitz(R))
        return jax.jit(jax.vmap(lambda s: inc(Interval(s, s)).upper))
    return kernel("reach_L_upper", problem, build=build)


def _L_lower_at_r(problem) -> np.ndarray:
    inc = natural_inclusion(lambda R: problem.lipschitz(R))
    r = jnp.float64(problem.r)
    return np.asarray(inc(Interval(r, r)).lower, np.float64)


def _thr_upper_at_r(problem) -> float:
    inc = natural_inclusion(lambda s: problem.trigger_threshold(s))
    r = jnp.float64(problem.r)
    return float(inc(Interval(r, r)).upper)


def _exit_velocity_kernel(problem, reference):
    """Upper bound of ``xt . xt'`` over a box of ``[z; a]`` with ``u = gamma(xi(z)) + a``
    held (affine arithmetic): an exit needs it ``>= 0``."""
    def build():
        fns = functions(problem, reference)
        n, m = problem.n, problem.m

        def one(lo, hi, mode):
            aff = from_box(Interval(lo, hi))
            N = lo.shape[0] - m
            from etverify.bounds import Affine
            Z = Affine(aff.c[:N], aff.h[:N], aff.err[:N])
            A = Affine(aff.c[N:], aff.h[N:], aff.err[N:])
            from etverify.bounds import affine_from_interval as from_interval

            M = from_interval(Interval(mode, mode), Z.K)

            def ev(closed, *a):
                return eval_jaxpr_affine(closed.jaxpr, closed.consts, *a)[0]
            from etverify.bounds import AFFINE_RULES
            U = AFFINE_RULES["add"](ev(fns.control, Z, M), A)
            Fz = ev(fns.F, Z, U, M)
            xt = Affine(Z.c[:n], Z.h[:n], Z.err[:n])
            fx = Affine(Fz.c[:n], Fz.h[:n], Fz.err[:n])
            prod = AFFINE_RULES["mul"](xt, fx)
            tot = AFFINE_RULES["reduce_sum"](prod, axes=(0,))
            return tot.to_interval().upper

        return jax.jit(jax.vmap(one))

    return kernel("reach_exit_velocity", problem, reference, build=build)


def _sphere_cells(n: int, r: float, cell: float) -> np.ndarray:
    """Integer grid indices of the ``xt`` cells (width ``cell``) meeting the r-sphere."""
    k = int(math.ceil(r / cell)) + 1
    axes = [np.arange(-k, k) for _ in range(n)]
    idx = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, n)
    lo, hi = idx * cell, (idx + 1) * cell
    near, far = _box_norms(lo, hi)
    return idx[(near <= r) & (far >= r)]


def _reference_accel_bound(problem, reference) -> np.ndarray:
    """``M2_j >= sup |d^2/dt^2 [xd; w]_j|`` between jumps, over the reference box (A3), the
    exosystem box and the modes (natural inclusion of the flow's derivative along itself)."""
    n = problem.n

    def build():
        r_lo, r_hi = (np.asarray(b, np.float64) for b in reference.bounds)
        w_lo, w_hi = (np.asarray(b, np.float64) for b in reference.exo_bounds)
        if reference.has_jumps:
            from etverify.bounds import mode_hull

            mI = mode_hull(reference, -2 * math.pi, 4 * math.pi + 30.0)
            m_lo, m_hi = float(mI.lower), float(mI.upper)
        else:
            m_lo = m_hi = float(np.asarray(reference.initial(jnp.float64(0.0))[2]))

        def flow(y, mode):
            xd, w = y[:n], y[n:]
            v = reference.exo_output(w, mode)
            return jnp.concatenate([reference.dynamics(xd, v), reference.exo_dynamics(w)])

        def accel(y, mode):
            return jax.jvp(lambda a: flow(a, mode), (y,), (flow(y, mode),))[1]

        box = Interval(jnp.asarray(np.concatenate([r_lo[:n], w_lo])),
                       jnp.asarray(np.concatenate([r_hi[:n], w_hi])))
        out = natural_inclusion(accel)(box, Interval(jnp.float64(m_lo), jnp.float64(m_hi)))
        acc = np.asarray(out.magnitude(), np.float64)
        acc.setflags(write=False)
        return acc

    return kernel("reach_reference_accel", reference, n, build=build)


def _reference_affine(problem, reference, edges, box_lo, box_hi):
    """Per reference-time cell ``[a, b]``: ``[xd; w](theta)`` as ``c + (theta - theta_c)/half
    * slope + err`` (one symbol): Taylor's formula at the centre with the remainder
    ``half^2/2 M2`` (between jumps: the cells are aligned to the switches); a cell narrower
    than 1e-6 s (around a located switch) keeps its cone box (``box_lo``, ``box_hi``)."""
    a, b = edges[:-1], edges[1:]
    mid = 0.5 * (a + b)
    half = 0.5 * (b - a)

    def state_rate(theta):
        xd, w, mode = reference.initial(theta)
        v = reference.exo_output(w, mode)
        z = jnp.concatenate([xd, w])
        return z, jnp.concatenate([reference.dynamics(xd, v), reference.exo_dynamics(w)])

    z, dz = (np.asarray(x, np.float64) for x in jax.vmap(state_rate)(jnp.asarray(mid)))
    acc = _reference_accel_bound(problem, reference)
    # float evaluation of the reference and its rate: a pad as certify's cones use
    pad = 1e-9 * (1.0 + np.abs(z)) + half[:, None] * 1e-9 * (1.0 + np.abs(dz))
    err = 0.5 * half[:, None] ** 2 * acc[None, :] * (1 + 1e-12) + pad
    slope = half[:, None] * dz
    narrow = half < 5e-7
    c = np.where(narrow[:, None], 0.5 * (box_lo + box_hi), z)
    slope = np.where(narrow[:, None], 0.0, slope)
    err = np.where(narrow[:, None], 0.5 * (box_hi - box_lo) * (1 + 1e-12) + 1e-300, err)
    return c, slope, err


def _sphere_arcs(r: float, count: int):
    """``count`` arcs of the circle of radius ``r`` as affine forms in one symbol ``s`` in
    ``[-1, 1]`` (``s = sin(alpha - alpha_c) / sin(delta)``): ``(c, h, err)`` with
    ``c = r (1 + cos delta)/2 u(alpha_c)``, ``h = r sin(delta) u'(alpha_c)``, ``err`` the
    radial spread ``r (1 - cos delta)/2 |u|`` (and float padding)."""
    delta = math.pi / count
    ac = (np.arange(count) + 0.5) * 2 * delta
    u = np.stack([np.cos(ac), np.sin(ac)], 1)
    up = np.stack([-np.sin(ac), np.cos(ac)], 1)
    c = 0.5 * r * (1 + math.cos(delta)) * u
    h = r * math.sin(delta) * up
    err = 0.5 * r * (1 - math.cos(delta)) * np.abs(u) + 1e-15 * r
    return c, h, err


def ultimate_bound(problem, reference, *, theta_lo: float, theta_hi: float,
                   policy: str = "adaptive", L0_cap=None, cell: float | None = None,
                   dtheta: float = 0.01, h: float = 5e-4, t_max: float = 1.0,
                   a_pieces: int = 32, window: int = 8, children: int = 8, events: int = 16,
                   budget_s: float = 300.0, progress=None) -> UltimateBound:
    """Certified ``sup ||xt(t)||`` over every time after the first entry into the r-ball, for
    every trajectory whose exits from the ball are at reference times in
    ``[theta_lo, theta_hi]`` (module docstring). ``cell``: the length of the arcs (``n = 2``)
    or the width of the boxes that cover the r-sphere (default ``r / 16``); ``dtheta``: the
    reference-time cells; ``h``: the
    enclosure's step; ``a_pieces``: pieces of the held offset of branch B per control
    component; ``window``: steps per child; ``children``: children per segment; ``events``:
    the longest chain of events followed; ``L0_cap``: the cap of ``L_0`` (the constant
    policy needs it).
    """
    start = time.monotonic()
    say = progress or (lambda msg: None)
    n, m = problem.n, problem.m
    r = float(problem.r)
    cell = float(cell if cell is not None else r / 16.0)
    cfg = SegmentConfig(h=float(h), t_max=float(t_max), window=int(window),
                        children=int(children), events=int(events))
    notes: list[str] = []
    if policy == "constant" and L0_cap is None:
        raise ValueError("the constant L policy needs L0_cap")

    # the modes over every reference time a chain can reach (events x t_max past theta_hi)
    bl, bh, modes = _refined_switches(reference, theta_lo,
                                      theta_hi + (int(events) + 1) * float(t_max))
    table = _padded_table(bl, bh, modes)
    edges = _phase_edges(theta_lo, theta_hi, dtheta, bl, bh)
    J = len(edges) - 1
    rate = _reference_rate_bound(problem, reference)
    ref_lo, ref_hi = (np.asarray(a) for a in _reference_cells(
        reference, n, rate, jnp.asarray(edges[:-1]), jnp.asarray(edges[1:])))
    seg = segment_kernel(problem, reference, cfg)
    L_lo = _L_lower_at_r(problem)
    L_up = _L_upper(problem)
    thr_r = _thr_upper_at_r(problem)
    xi_dim = 2 * n + problem.q
    N = n + ref_lo.shape[1]
    K = N + m + cfg.events
    cap = None if L0_cap is None else np.asarray(L0_cap, np.float64)

    def L_hi_of(far):
        if policy == "constant":
            return np.broadcast_to(cap, (len(far), xi_dim))
        return np.asarray(L_up(jnp.asarray(far)))

    def affine_of_boxes(lo, hi):
        """Boxes (rows) as affine forms with one symbol per coordinate, ``K`` symbols."""
        c = 0.5 * (lo + hi)
        rad = np.maximum(hi - c, c - lo) * (1 + 1e-15) + 1e-300
        B, D = lo.shape
        hh = np.zeros((B, D, K))
        hh[:, np.arange(D), np.arange(D)] = rad
        return c, hh

    def run(Yc, Yh, Ye, Ac, Ah, Ae, depth, slack, L_hi, ph_lo, ph_hi):
        """Segments in chunks of :data:`CHUNK` (the last padded: one compilation); None when
        the budget is spent between two chunks (a generation can take hours)."""
        L_lo_all = np.broadcast_to(L_lo, (len(Yc), xi_dim))
        arrays = (Yc, Yh, Ye, Ac, Ah, Ae, depth, slack, L_lo_all, L_hi, ph_lo, ph_hi)
        outs = []
        for s0 in range(0, len(Yc), CHUNK):
            if s0 and time.monotonic() - start > budget_s:
                return None
            k = min(CHUNK, len(Yc) - s0)
            chunk = [_padded(np.asarray(a)[s0:s0 + k], CHUNK) for a in arrays]
            out = seg(*chunk, table)
            outs.append([np.asarray(x)[:k] for x in out])
        return type(out)(*[np.concatenate(xs) for xs in zip(*outs)])

    # ---------------------------------------------------------------- the exits (A and B)
    # xt on the r-sphere: arcs (n = 2, one symbol) or the boxes of a grid meeting it
    if n == 2:
        arcs = max(16, int(math.ceil(2 * math.pi * r / cell)))
        xc, xh1, xe = _sphere_arcs(r, arcs)
        xh = np.zeros((arcs, n, K))
        xh[:, :, 0] = xh1
        x_lo = xc - np.abs(xh1) - xe
        x_hi = xc + np.abs(xh1) + xe
    else:
        sph = _sphere_cells(n, r, cell)
        x_lo, x_hi = sph * cell, (sph + 1) * cell
        xc, xh_box = affine_of_boxes(x_lo, x_hi)
        xh = xh_box[:, :n, :]
        xe = np.zeros_like(xc)
    X = len(xc)
    zc, zslope, zerr = _reference_affine(problem, reference, edges, ref_lo, ref_hi)
    say(f"ultimate bound: {X} pieces of the r-sphere x {J} reference-time cells "
        f"(cell {cell:.3g}, dtheta {dtheta:.3g} s, step {h:.2g} s)")
    def not_attempted(count: int, too_many: str):
        note = (f"not attempted: the exits' cover ({X} pieces of the r-sphere x {J} "
                f"reference-time cells: {count} {too_many} (a coarser --cell or --dtheta, "
                f"or --exit-times, makes it smaller)")
        say(f"ultimate bound: {note}")
        return UltimateBound(
            bound=math.inf, proven=False, sup_branch_a=math.nan, sup_branch_b=math.nan,
            sup_after_event=math.nan, cells=0, exit_cells=int(X * J), segments=0,
            longest_segment=0.0, largest_event_norm=math.nan, theta_lo=float(theta_lo),
            theta_hi=float(theta_hi), cell=cell, dtheta=float(dtheta), h=float(h),
            seconds=time.monotonic() - start, notes=(note,))

    # branch B's leaving filter takes every (piece, cell, offset) combination (index arrays
    # of ~64 bytes each, one velocity enclosure each): past MAX_EXIT_COMBINATIONS, neither
    # its memory nor its time (minutes) would be spent on a cover that cannot be explored
    starts = X * J * (1 + a_pieces ** m)
    if starts > MAX_EXIT_COMBINATIONS:
        return not_attempted(starts, f"exit combinations) is more than the "
                                     f"{MAX_EXIT_COMBINATIONS} its filter takes")
    ii = np.repeat(np.arange(X), J)
    jj = np.tile(np.arange(J), X)

    def start_forms(ii, jj):
        """Affine forms of ``z = [xt; xd; w]`` for (sphere piece, reference cell) pairs."""
        B = len(ii)
        c = np.concatenate([xc[ii], zc[jj]], 1)
        hh = np.zeros((B, N, K))
        hh[:, :n, :] = xh[ii]
        hh[:, n:, n] = zslope[jj]  # the reference time's symbol
        e = np.concatenate([xe[ii], zerr[jj]], 1)
        return c, hh, e

    edges_a = np.linspace(-thr_r, thr_r, a_pieces + 1)
    pieces = np.array(list(itertools.product(range(a_pieces), repeat=m)), np.int64)
    b_ii = np.repeat(ii, len(pieces))
    b_jj = np.repeat(jj, len(pieces))
    b_pc = np.tile(pieces, (len(ii), 1))
    a_lo, a_hi = edges_a[b_pc], edges_a[b_pc + 1]
    vel = _exit_velocity_kernel(problem, reference)
    mode_of_cell = np.asarray(jax.vmap(lambda p: reference.initial(p)[2])(
        jnp.asarray(0.5 * (edges[:-1] + edges[1:]))), np.float64)
    z_box_lo = zc - np.abs(zslope) - zerr
    z_box_hi = zc + np.abs(zslope) + zerr
    vmax = []
    for s0 in range(0, len(b_ii), CHUNK * 4):
        sl = slice(s0, s0 + CHUNK * 4)
        z_lo = np.concatenate([x_lo[b_ii[sl]], z_box_lo[b_jj[sl]], a_lo[sl]], 1)
        z_hi = np.concatenate([x_hi[b_ii[sl]], z_box_hi[b_jj[sl]], a_hi[sl]], 1)
        vmax.append(np.asarray(vel(jnp.asarray(z_lo), jnp.asarray(z_hi),
                                   jnp.asarray(mode_of_cell[b_jj[sl]]))))
    vmax = np.concatenate(vmax) if vmax else np.zeros(0)
    # a cell around a located switch has two modes: the filter (one mode) does not apply
    narrow = (edges[1:] - edges[:-1]) < 1e-6
    leave = (vmax >= 0) | narrow[b_jj]
    say(f"  branch B (no event at the exit): {int(leave.sum())} of {len(vmax)} "
        f"(piece, offset) combinations can leave the ball")
    b_ii, b_jj, a_lo, a_hi = b_ii[leave], b_jj[leave], a_lo[leave], a_hi[leave]
    first = len(ii) + len(b_ii)  # generation 0: A pieces and the B pieces that can leave
    if _forms_bytes(first, N, m, K) > FORMS_MEMORY_CAP:
        return not_attempted(first, f"segments) needs about "
                                    f"{_forms_bytes(first, N, m, K) / 1024**3:.1f} GB, more "
                                    f"than {FORMS_MEMORY_CAP / 1024**3:.0f} GB")

    # generation 0: A (e = 0 at a state on the sphere) and B (held through the exit)
    cA, hA, eA = start_forms(ii, jj)
    cB, hB, eB = start_forms(b_ii, b_jj)
    a_c = 0.5 * (a_lo + a_hi)
    a_h = np.zeros((len(b_ii), m, K))
    a_h[:, np.arange(m), N + np.arange(m)] = 0.5 * (a_hi - a_lo) * (1 + 1e-15)
    count_a = len(ii)
    farA = np.sqrt(np.sum(np.maximum(np.abs(x_lo), np.abs(x_hi)) ** 2, 1))[ii] * (1 + 1e-12)
    gen = dict(
        Yc=np.concatenate([cA, cB]), Yh=np.concatenate([hA, hB]),
        Ye=np.concatenate([eA, eB]),
        Ac=np.concatenate([np.zeros((count_a, m)), a_c]),
        Ah=np.concatenate([np.zeros((count_a, m, K)), a_h]),
        Ae=np.zeros((count_a + len(b_ii), m)),
        depth=np.zeros(count_a + len(b_ii), np.int32),
        slack=np.concatenate([np.zeros(count_a), np.full(len(b_ii), thr_r)]),
        L_hi=np.concatenate([L_hi_of(farA), np.full((len(b_ii), xi_dim), np.inf)]),
        ph_lo=edges[np.concatenate([jj, b_jj])], ph_hi=edges[np.concatenate([jj, b_jj]) + 1])
    proven = True
    segments = 0
    longest = 0.0
    largest_event = r
    sup_a = sup_b = sup_ev = r
    level = 0
    while len(gen["Yc"]):
        if time.monotonic() - start > budget_s:
            proven = False
            notes.append(f"stopped at event depth {level} ({len(gen['Yc'])} segments to go): "
                         f"the budget ({budget_s:.0f} s) was spent")
            break
        out = run(**gen)
        if out is None:
            proven = False
            notes.append(f"stopped inside event depth {level} ({len(gen['Yc'])} segments): "
                         f"the budget ({budget_s:.0f} s) was spent")
            break
        segments += len(gen["Yc"])
        if not np.all(out.done):
            proven = False
            notes.append(f"{int((~out.done).sum())} segments at event depth {level} did not "
                         f"end within {t_max} s")
        if level == 0:
            sup_a = float(np.max(out.sup_norm[:count_a], initial=r))
            sup_b = float(np.max(out.sup_norm[count_a:], initial=r))
            say(f"  exits: event at the exit (A) sup ||xt|| {sup_a:.6g}; held through it (B) "
                f"{sup_b:.6g}")
        else:
            sup_ev = max(sup_ev, float(np.max(out.sup_norm)))
        longest = max(longest, float(np.max(out.duration)))
        # every child is followed, also past theta_hi: an excursion that starts at an exit in
        # [theta_lo, theta_hi] is enclosed to its end
        idx = np.nonzero(out.valid)
        kids = len(idx[0])
        if kids:
            largest_event = max(largest_event, float(np.max(out.s_hi[idx])))
        level += 1
        say(f"  event depth {level}: {len(gen['Yc'])} segments, sup ||xt|| so far "
            f"{max(sup_a, sup_b, sup_ev):.6g}, {kids} children "
            f"({time.monotonic() - start:.0f} s)")
        if kids and level >= cfg.events:
            proven = False
            notes.append(f"excursions with more than {cfg.events} events: not followed")
            break
        if _forms_bytes(kids, N, m, K) > FORMS_MEMORY_CAP:
            proven = False
            notes.append(f"stopped at event depth {level}: its {kids} children would need "
                         f"about {_forms_bytes(kids, N, m, K) / 1024**3:.1f} GB")
            break
        dep = np.repeat(gen["depth"][:, None], out.valid.shape[1], 1)[idx] + 1
        gen = dict(Yc=out.c[idx], Yh=out.h[idx], Ye=out.err[idx], Ac=np.zeros((kids, m)),
                   Ah=np.zeros((kids, m, K)), Ae=np.zeros((kids, m)),
                   depth=dep.astype(np.int32), slack=np.zeros(kids),
                   L_hi=L_hi_of(out.s_hi[idx]) if kids else np.zeros((0, xi_dim)),
                   ph_lo=out.ph_lo[idx], ph_hi=out.ph_hi[idx])
    bound = max(r, sup_a, sup_b, sup_ev) if proven else math.inf
    return UltimateBound(
        bound=float(bound), proven=bool(proven), sup_branch_a=float(sup_a),
        sup_branch_b=float(sup_b), sup_after_event=float(sup_ev), cells=int(level),
        exit_cells=int(count_a), segments=int(segments), longest_segment=float(longest),
        largest_event_norm=float(largest_event), theta_lo=float(theta_lo),
        theta_hi=float(theta_hi), cell=cell, dtheta=float(dtheta), h=float(h),
        seconds=time.monotonic() - start, notes=tuple(notes))
