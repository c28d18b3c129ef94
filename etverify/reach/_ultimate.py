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
from etverify.bounds._affine import from_box
from etverify.bounds._affine_rules import eval_jaxpr_affine
from etverify.bounds._interpreter import natural_inclusion
from etverify.bounds._interval_ops import Interval
from etverify.certify._event_set import _reference_cells, _reference_rate_bound, switch_brackets
from etverify.reach._segment import SegmentConfig, functions, segment_kernel

CHUNK = 1024  # cells per compiled batch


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
            from etverify.bounds._affine import Affine
            Z = Affine(aff.c[:N], aff.h[:N], aff.err[:N])
            A = Affine(aff.c[N:], aff.h[N:], aff.err[N:])
            M = Interval(mode, mode)

            def ev(closed, *a):
                return eval_jaxpr_affine(closed.jaxpr, closed.consts, *a)[0]
            from etverify.bounds._affine_rules import AFFINE_RULES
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


def ultimate_bound(problem, reference, *, theta_lo: float, theta_hi: float,
                   policy: str = "adaptive", L0_cap=None, cell: float | None = None,
                   dtheta: float = 0.05, h: float = 2e-4, t_max: float = 1.5,
                   a_pieces: int = 4, budget_s: float = 300.0, max_cells: int = 2_000_000,
                   progress=None) -> UltimateBound:
    """Certified ``sup ||xt(t)||`` over every time after the first entry into the r-ball, for
    every trajectory whose exits from the ball are at reference times in
    ``[theta_lo, theta_hi]`` (module docstring). ``cell``: the ``xt`` grid's width (default
    ``r / 8``); ``dtheta``: the reference-time cells; ``h``: the enclosure's step;
    ``a_pieces``: pieces of the held offset of branch B per control component; ``L0_cap``:
    the cap of ``L_0`` (needed for the constant policy).
    """
    start = time.monotonic()
    say = progress or (lambda msg: None)
    n, m = problem.n, problem.m
    r = float(problem.r)
    cell = float(cell if cell is not None else r / 8.0)
    cfg = SegmentConfig(h=float(h), t_max=float(t_max))
    notes: list[str] = []
    if policy == "constant" and L0_cap is None:
        raise ValueError("the constant L policy needs L0_cap")

    bl, bh, modes = _refined_switches(reference, theta_lo, theta_hi + t_max)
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
    cap = None if L0_cap is None else np.asarray(L0_cap, np.float64)

    def L_hi_of(far):
        if policy == "constant":
            return np.broadcast_to(cap, (len(far), xi_dim))
        return np.asarray(L_up(jnp.asarray(far)))

    def run(idx, ph, a_lo, a_hi, slack, L_hi):
        """Segments from cells ``idx`` (xt grid) x ``ph`` (phase cell) in chunks."""
        outs = []
        for s in range(0, len(idx), CHUNK):
            sl = slice(s, s + CHUNK)
            k = len(idx[sl])
            pad = CHUNK - k

            def P(a):
                a = np.asarray(a)
                return np.concatenate([a, np.repeat(a[-1:], pad, 0)]) if pad else a
            xt_lo, xt_hi = idx[sl] * cell, (idx[sl] + 1) * cell
            z_lo = np.concatenate([xt_lo, ref_lo[ph[sl]]], 1)
            z_hi = np.concatenate([xt_hi, ref_hi[ph[sl]]], 1)
            out = seg(jnp.asarray(P(z_lo)), jnp.asarray(P(z_hi)), jnp.asarray(P(a_lo[sl])),
                      jnp.asarray(P(a_hi[sl])), jnp.asarray(P(slack[sl])),
                      jnp.asarray(P(np.broadcast_to(L_lo, (k, xi_dim)))),
                      jnp.asarray(P(L_hi[sl])), jnp.asarray(P(edges[ph[sl]])),
                      jnp.asarray(P(edges[ph[sl] + 1])), table)
            outs.append(jax.tree_util.tree_map(lambda x: np.asarray(x)[:k], out))
        return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *outs)

    def successors(out):
        """Event cells met by the records of ``out``: ``(idx, ph)`` arrays."""
        f = out.fire
        if not np.any(f):
            return np.zeros((0, n), np.int64), np.zeros(0, np.int64), 0.0
        lo, hi = out.xt_lo[f], out.xt_hi[f]
        plo, phi = out.ph_lo[f], out.ph_hi[f]
        i_lo = np.floor(lo / cell).astype(np.int64)
        i_hi = np.floor(hi / cell).astype(np.int64)
        j_lo = np.clip(np.searchsorted(edges, plo, side="right") - 1, 0, J - 1)
        j_hi = np.searchsorted(edges, phi, side="left") - 1
        inside_range = plo <= edges[-1]
        j_hi = np.clip(j_hi, 0, J - 1)
        span = np.max(i_hi - i_lo) + 1 if len(i_lo) else 1
        pspan = int(np.max(j_hi - j_lo)) + 1 if len(j_lo) else 1
        got_i, got_j = [], []
        for off in itertools.product(range(span), repeat=n):
            off = np.asarray(off)
            ii = i_lo + off
            ok_i = np.all(ii <= i_hi, 1) & inside_range
            for dj in range(pspan):
                jj = j_lo + dj
                ok = ok_i & (jj <= j_hi)
                got_i.append(ii[ok])
                got_j.append(jj[ok])
        ii = np.concatenate(got_i)
        jj = np.concatenate(got_j)
        near, far = _box_norms(ii * cell, (ii + 1) * cell)
        keep = far >= r  # an event needs ||xt|| >= r
        largest = float(np.max(_box_norms(lo, hi)[1]))
        return ii[keep], jj[keep], largest

    visited: set = set()

    def keys(ii, jj):
        return [tuple(a) + (int(b),) for a, b in zip(ii.tolist(), jj.tolist())]

    # ---------------------------------------------------------------- the exits (A and B)
    sph = _sphere_cells(n, r, cell)
    ii = np.repeat(sph, J, 0)
    jj = np.tile(np.arange(J), len(sph))
    say(f"ultimate bound: {len(sph)} xt cells on the r-sphere x {J} reference-time cells "
        f"(cell {cell:.3g}, dtheta {dtheta:.3g} s, step {h:.2g} s)")
    proven = True
    segments = 0
    longest = 0.0
    largest_event = r

    # branch B: the control held through the exit, offset a in pieces, exit velocity >= 0
    edges_a = np.linspace(-thr_r, thr_r, a_pieces + 1)
    pieces = np.array(list(itertools.product(range(a_pieces), repeat=m)), np.int64)
    b_ii = np.repeat(ii, len(pieces), 0)
    b_jj = np.repeat(jj, len(pieces))
    b_pc = np.tile(pieces, (len(ii), 1))
    a_lo = edges_a[b_pc]
    a_hi = edges_a[b_pc + 1]
    vel = _exit_velocity_kernel(problem, reference)
    mode_of_cell = np.asarray(jax.vmap(lambda p: reference.initial(p)[2])(
        jnp.asarray(0.5 * (edges[:-1] + edges[1:]))), np.float64)
    vmax = []
    for s in range(0, len(b_ii), CHUNK * 4):
        sl = slice(s, s + CHUNK * 4)
        z_lo = np.concatenate([b_ii[sl] * cell, ref_lo[b_jj[sl]], a_lo[sl]], 1)
        z_hi = np.concatenate([(b_ii[sl] + 1) * cell, ref_hi[b_jj[sl]], a_hi[sl]], 1)
        vmax.append(np.asarray(vel(jnp.asarray(z_lo), jnp.asarray(z_hi),
                                   jnp.asarray(mode_of_cell[b_jj[sl]]))))
    vmax = np.concatenate(vmax)
    exits_b = vmax >= 0
    say(f"  branch B (no event at the exit): {int(exits_b.sum())} of {len(vmax)} "
        f"(cell, offset) pieces can leave the ball")
    b_ii, b_jj, a_lo, a_hi = b_ii[exits_b], b_jj[exits_b], a_lo[exits_b], a_hi[exits_b]

    out_b = run(b_ii, b_jj, a_lo, a_hi, np.full(len(b_ii), thr_r),
                np.full((len(b_ii), xi_dim), np.inf))
    segments += len(b_ii)
    sup_b = float(np.max(out_b.sup_norm)) if len(b_ii) else r
    if len(b_ii) and not np.all(out_b.done):
        proven = False
        notes.append(f"branch B: {int((~out_b.done).sum())} segments did not end within "
                     f"{t_max} s")
    longest = max(longest, float(np.max(out_b.duration)) if len(b_ii) else 0.0)
    nb_i, nb_j, lg = successors(out_b)
    largest_event = max(largest_event, lg)

    # branch A and every event cell: one worklist
    todo_i = np.concatenate([ii, nb_i])
    todo_j = np.concatenate([jj, nb_j])
    sup_a = r
    sup_ev = r
    first = True
    while len(todo_i):
        fresh = []
        for k, key in enumerate(keys(todo_i, todo_j)):
            if key not in visited:
                visited.add(key)
                fresh.append(k)
        if not fresh:
            break
        fi, fj = todo_i[fresh], todo_j[fresh]
        if len(visited) > max_cells or time.monotonic() - start > budget_s:
            proven = False
            notes.append(f"stopped: {len(visited)} cells, "
                         f"{time.monotonic() - start:.0f} s (budget {budget_s:.0f} s)")
            break
        _, far = _box_norms(fi * cell, (fi + 1) * cell)
        k = len(fi)
        out = run(fi, fj, np.zeros((k, m)), np.zeros((k, m)), np.zeros(k), L_hi_of(far))
        segments += k
        if not np.all(out.done):
            proven = False
            notes.append(f"{int((~out.done).sum())} event-cell segments did not end "
                         f"within {t_max} s")
        sup = float(np.max(out.sup_norm))
        if first:
            sup_a = sup
            first = False
        sup_ev = max(sup_ev, sup)
        longest = max(longest, float(np.max(out.duration)))
        todo_i, todo_j, lg = successors(out)
        largest_event = max(largest_event, lg)
        say(f"  {len(visited)} event cells explored, sup ||xt|| so far "
            f"{max(sup_ev, sup_b):.6g}, {len(todo_i)} successors to check "
            f"({time.monotonic() - start:.0f} s)")
    bound = max(r, sup_a, sup_b, sup_ev) if proven else math.inf
    return UltimateBound(
        bound=float(bound), proven=bool(proven), sup_branch_a=float(sup_a),
        sup_branch_b=float(sup_b), sup_after_event=float(sup_ev), cells=len(visited),
        exit_cells=int(len(ii)), segments=int(segments), longest_segment=float(longest),
        largest_event_norm=float(largest_event), theta_lo=float(theta_lo),
        theta_hi=float(theta_hi), cell=cell, dtheta=float(dtheta), h=float(h),
        seconds=time.monotonic() - start, notes=tuple(notes))
