"""The reference at its own times: certified rates of ``[xd; w]``, the exosystem's modes and
switches over a time range, and boxes enclosing ``[xd; w]`` over time cells (the W-part of
``S(R)``, certify's event-state set and the timing map's cells).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from etverify._cache import kernel
from etverify.bounds._interpreter import natural_inclusion
from etverify.bounds._interval_ops import Interval


def reference_rates(problem, reference) -> np.ndarray:
    """``M_j >= sup |d/dt [xd; w]_j|`` over the reference box ``[xd; v]`` and the exosystem box
    (computed once per reference and state dimension: the kernel cache)."""
    n = problem.n

    def build():
        r_lo, r_hi = (np.asarray(b, np.float64) for b in reference.bounds)
        w_lo, w_hi = (np.asarray(b, np.float64) for b in reference.exo_bounds)
        xd_I = Interval(jnp.asarray(r_lo[:n]), jnp.asarray(r_hi[:n]))
        v_I = Interval(jnp.asarray(r_lo[n:]), jnp.asarray(r_hi[n:]))
        w_I = Interval(jnp.asarray(w_lo), jnp.asarray(w_hi))

        # jitted: evaluated eagerly, the interpreter compiles and keeps each of its small ops
        # (memory: benchmarks/README.md)
        @jax.jit
        def rates(xd_I, v_I, w_I):
            fr = natural_inclusion(lambda xd, v: reference.dynamics(xd, v))(xd_I, v_I)
            fw = natural_inclusion(lambda w: reference.exo_dynamics(w))(w_I)
            return jnp.concatenate([fr.magnitude(), fw.magnitude()])

        rate = np.asarray(rates(xd_I, v_I, w_I))
        rate.setflags(write=False)  # shared by every caller
        return rate

    return kernel("reference_rate_bound", reference, n, build=build)


def mode_hull(reference, lo: float, hi: float, spacing: float = 1e-3) -> Interval:
    """The exosystem modes taken at times in ``[lo, hi]``, sampled at ``spacing`` (finer than
    any dwell time of the built-in inputs, so every mode that lasts longer is seen)."""
    if not reference.has_jumps:
        m = float(np.asarray(reference.initial(jnp.float64(lo))[2]))
        return Interval(jnp.float64(m), jnp.float64(m))
    _, modes = _sampled_modes(reference, lo, hi, spacing)
    return Interval(jnp.float64(modes.min()), jnp.float64(modes.max()))


def _sampled_modes(reference, lo: float, hi: float, spacing: float):
    """``(t, mode(t))`` at times from ``lo`` to at least ``hi``, at most ``spacing`` and a
    quarter of the dwell time apart (the one sampling :func:`mode_hull` and
    :func:`switch_brackets` share; the jitted evaluation is built once per reference)."""
    spacing = min(spacing, 0.25 * reference.dwell_time)
    t = np.arange(lo, hi + spacing, spacing)
    modes_of = kernel("reference_modes", reference,
                      build=lambda: jax.jit(jax.vmap(lambda p: reference.initial(p)[2])))
    return t, np.asarray(modes_of(jnp.asarray(t)))


def switch_brackets(reference, lo: float, hi: float, spacing: float = 1e-3):
    """Sample intervals ``[t_k, t_{k+1}]`` in which the exosystem's mode changes, over the
    reference times ``[lo, hi]``, padded with ``+inf`` to a power of two (one compilation for
    many regions); None for an input without jumps. Sampled as :func:`mode_hull` is, at most
    a quarter of the dwell time apart, so no two switches share an interval and every switch
    in ``[lo, hi]`` lies in one of them ((A5)'s dwell time is sampled too:
    etverify.problem's checks)."""
    if not reference.has_jumps:
        return None
    t, modes = _sampled_modes(reference, lo, hi, spacing)
    k = np.nonzero(modes[1:] != modes[:-1])[0]
    size = max(8, 1 << int(np.ceil(np.log2(max(len(k), 1)))))
    b_lo = np.full(size, np.inf)
    b_hi = np.full(size, np.inf)
    b_lo[:len(k)], b_hi[:len(k)] = t[k], t[k + 1]
    return jnp.asarray(b_lo), jnp.asarray(b_hi), jnp.float64(t[-1])


def switches_in(brackets, a, b):
    """An upper bound of the number of switches at reference times in ``[a, b]``: the sample
    intervals of :func:`switch_brackets` that meet it (sorted, disjoint), or ``inf`` past the
    sampled range."""
    b_lo, b_hi, end = brackets
    count = (jnp.searchsorted(b_lo, b, side="right")
             - jnp.searchsorted(b_hi, a, side="left")).astype(jnp.float64)
    return jnp.where(b <= end, jnp.maximum(count, 0.0), jnp.inf)


def reference_state_cells(reference, n: int, rate: np.ndarray, th_lo, th_hi):
    """Enclosure of ``[xd; w]`` at reference times in ``[th_lo, th_hi]`` (per cell).

    With ``r_a = r(th_lo)``, ``r_b = r(th_hi)`` and ``|r_j'| <= M_j``, every ``r_j(theta)`` in
    the cell is within ``[(r_a + r_b - h M) / 2, (r_a + r_b + h M) / 2]``, ``h = th_hi - th_lo``
    (the two cones from the ends meet there). The ends are float evaluations of
    ``reference.initial``; a pad of ``1e-9 (1 + |r|)`` covers their rounding. (The built-in
    references evaluate a few sin/cos and products of magnitude <= 3 after one range
    reduction: within 1e-15 (1 + |r|) of the exact value, 10^5 times inside the pad;
    tests/test_enclosures_mpmath.py checks them against mpmath. A user's reference must be
    as accurate. The half-width ``h M / 2`` and the sums are rounded to nearest, each within a
    relative 2^-53 of values <= 1e3 here, also far inside the pad.)
    """
    def state(theta):
        xd, w, _ = reference.initial(theta)
        return jnp.concatenate([xd, w])

    ra = jax.vmap(state)(th_lo)
    rb = jax.vmap(state)(th_hi)
    h = (th_hi - th_lo)[:, None]
    mid = 0.5 * (ra + rb)
    half = 0.5 * h * jnp.asarray(rate)[None, :]
    pad = 1e-9 * (1.0 + jnp.abs(mid))
    # A wide cell's cones reach past the reference's box (A3), which holds every state (the
    # rates M are bounded over it): intersect.
    box_lo, box_hi = _state_box(reference, n)
    # (An empty intersection means a wrong box: keep the cones there.)
    c_lo, c_hi = mid - half - pad, mid + half + pad
    lo = jnp.maximum(c_lo, box_lo[None, :])
    hi = jnp.minimum(c_hi, box_hi[None, :])
    empty = lo > hi
    return jnp.where(empty, c_lo, lo), jnp.where(empty, c_hi, hi)


def _state_box(reference, n: int):
    """The box (A3) of ``[xd; w]``: ``reference.bounds`` on ``xd``, ``exo_bounds`` on ``w``."""
    r_lo, r_hi = (np.asarray(b, np.float64) for b in reference.bounds)
    w_lo, w_hi = (np.asarray(b, np.float64) for b in reference.exo_bounds)
    return (jnp.asarray(np.concatenate([r_lo[:n], w_lo])),
            jnp.asarray(np.concatenate([r_hi[:n], w_hi])))
