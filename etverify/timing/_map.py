"""The timing map of a region: cells of event states, each with a certified ``T_lower`` and
``T_upper`` on the time to the next event, and the cells the next event state can lie in
(a traffic model for tracking; docs/timing_map.md).

For every trajectory of the event-triggered loop (eqn:xt_trig, eqn:trig_con, Remark rem:Li)
from the region and every event ``t_i`` in ``[0, horizon]`` with event state
``(xt(t_i), phi + t_i)`` in a cell ``c``:

- ``t_(i+1) - t_i >= T_lower[c]`` (certify's per-box bound, etverify/certify/_box.py);
- ``t_(i+1) - t_i <= T_event[c]``, and the first of the next event and the entry into the
  r-ball is at most ``T_upper[c] = min(T_event[c], T_ball[c])`` after ``t_i``
  (:mod:`etverify.timing._upper`; ``inf``: not bounded);
- the next event state lies in a cell of ``next[c]`` when ``t_(i+1) <= horizon`` (``None``:
  not bounded, any cell).

The premises are certify's (the claimed ``L(R)`` on ``[r, R0_max]``, the decrease of ``V``
where ``||xt|| >= r``), checked over certify's boxes of the same event-state set;
``guarantee`` as in certify.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from etverify._cache import kernel
from etverify._chunked import run_chunked
from etverify._config import require_x64
from etverify.bounds import Interval, ReferenceSet, natural_inclusion
from etverify.certify import (
    Region,
    box_bound_kernel,
    box_params,
    conclude_premises,
    event_state_filter,
    event_states,
    first_cover,
    premise_summary,
    start_premises,
)
from etverify.errors import InputError
from etverify.loop import L_POLICIES
from etverify.timing._partition import Cells, cells_meeting, partition
from etverify.timing._upper import (
    UpperGrid,
    UpperOut,
    threshold_upper_table,
    upper_grid,
    upper_kernel,
)

_CHUNK = 4096  # boxes per compiled evaluation
_TIME_PAD = 1e-12  # relative pad of the next event's reference-time range (float sums)


class TimingMap(NamedTuple):
    """The map: ``cells`` (:class:`~etverify.timing._partition.Cells`) and per cell
    ``T_lower``, ``T_upper``, ``T_event``, ``T_ball`` (s; inf: not bounded) and ``next``
    (an index array per cell, ``None``: not bounded); the event-state set (``V_bar``,
    ``R0_max``, ``rho``), the policy, the region, the premises and the time taken."""

    cells: Cells
    T_lower: np.ndarray
    T_upper: np.ndarray
    T_event: np.ndarray
    T_ball: np.ndarray
    next: list
    V_bar: float
    R0_max: float
    rho: float
    policy: str
    region: Region
    cap: float
    guarantee: str
    premise_verdicts: tuple
    seconds: float
    notes: tuple = ()

    @property
    def verdicts(self) -> dict:
        """``{premise: status}`` of the premises checked."""
        return {v.check: v.status for v in self.premise_verdicts}

    def to_dict(self) -> dict:
        """The figures of :func:`summary`, the guarantee, the premises and per cell
        ``T_lower``, ``T_upper`` (JSON values; :func:`map_json` has the cells' boxes too)."""
        from etverify.verdicts import jsonable

        return jsonable({**summary(self), "guarantee": self.guarantee, "policy": self.policy,
                         "V_bar": self.V_bar, "R0_max": self.R0_max,
                         "premises": premise_summary(self.premise_verdicts),
                         "T_lower": self.T_lower, "T_upper": self.T_upper,
                         "notes": list(self.notes)})

    def to_json(self, **kwargs) -> str:
        import json

        return json.dumps(self.to_dict(), **kwargs)

    def __repr__(self) -> str:
        return (f"TimingMap(cells={len(self.T_lower)}, T_lower_min={float(self.T_lower.min())!r}, "
                f"guarantee={self.guarantee!r}, verdicts={self.verdicts!r})")


def _L_lower_kernel(problem):
    """Jitted ``(xt_lo, xt_hi, R_hi) -> L_lo``: a lower bound of ``L_i`` at an event with
    ``xt(t_i)`` in the box (docs/timing_map.md; :mod:`etverify.timing._upper`)."""
    lyap = problem.lyapunov
    r = float(problem.r)
    V_I = natural_inclusion(lyap.V)
    a2_inv = natural_inclusion(lyap.alpha2_inv)
    lip = natural_inclusion(lambda R: problem.lipschitz(R))
    a2r = natural_inclusion(lyap.alpha2)(Interval(jnp.float64(r), jnp.float64(r))).upper

    def one(lo, hi, R_hi):
        V_lo = V_I(Interval(lo, hi)).lower
        # V(xt(t_i)) > alpha2(r): no visit of the r-ball before t_i, V did not increase, so
        # every earlier event norm s_k >= alpha2^{-1}(V_lo); else only s_k >= r.
        s_hist = jnp.where(V_lo > a2r, a2_inv(Interval(V_lo, V_lo)).lower, r)
        s_hist = jnp.clip(s_hist, r, R_hi)
        return lip(Interval(s_hist, R_hi)).lower

    return jax.jit(jax.vmap(one, in_axes=(0, 0, None)))


def _chunks(fn: Callable, arrays, chunk: int = _CHUNK) -> list:
    out = run_chunked(fn, [np.asarray(a) for a in arrays], chunk)
    return [] if out is None else out


def timing_map(problem, reference, region: Region, *, policy: str = "adaptive",
               cells: int = 1024, grid: UpperGrid | None = None, check_premises: bool = True,
               spread: float = 1.0,
               progress: Callable[[str], None] | None = None) -> TimingMap:
    """The timing map of ``region`` with at least ``cells`` cells (see the module docstring).

    ``grid``: the time grid of the upper bound (:func:`~etverify.timing._upper.upper_grid`,
    default up to 2 s in steps of 4 %). Raises :class:`InputError` for bad input.
    """
    require_x64()
    if policy not in L_POLICIES:
        raise InputError("L", f"one of {list(L_POLICIES)}", policy)
    if not (isinstance(cells, int) and 1 <= cells <= 1_000_000):
        raise InputError("cells", "an integer in [1, 1000000]", cells)
    if isinstance(reference, str):
        reference = problem.reference(reference)
    region = region.validated(problem.n)
    grid = grid or upper_grid()
    t_start = time.perf_counter()
    say = progress or (lambda _msg: None)
    n, r = problem.n, float(problem.r)
    states = event_states(problem, reference, region)
    mode_I, rate, V_bar, R0_max = states.mode, states.rate, states.V_bar, states.R0_max
    th_lo, th_hi, rho = states.theta_lo, states.theta_hi, states.rho
    keep = event_state_filter(problem, reference, V_bar)
    C = partition(keep, n, rho, th_lo, th_hi, cells, r, spread)
    N = len(C.time_lo)
    if N == 0:
        raise InputError("region", "a region whose event-state set is not empty",
                         "no cell of {V(xt) <= V_bar, ||xt|| >= r}")
    say(f"{N} cells; event states V(xt) <= {V_bar:.6g}")
    w_set = ReferenceSet("trajectory", phases=(region.phase_lo, region.phase_hi),
                         horizon=region.horizon)
    # the decrease premise over certify's first cover of E, not the map's cells (coarse where
    # the cells are few: the premise would stay UNKNOWN)
    jobs = start_premises(problem, reference,
                          first_cover(problem, reference, V_bar, th_lo, th_hi)[0], V_bar,
                          R0_max, rate, mode_I, reference_set=w_set) if check_premises else None

    # T_lower: certify's per-box bound on each cell.
    params = box_params(problem, states)
    box_T = box_bound_kernel(problem, reference, policy)
    (T_lower,) = _chunks(lambda *a: (box_T(*a, params),), (C.xt_lo, C.xt_hi, C.time_lo,
                                                           C.time_hi))
    say(f"T_lower: min {T_lower.min():.4g} s")

    # T_upper and the windows of the next event.
    R_hi = jnp.float64(max(rho, R0_max))
    L_fn = kernel("timing_L_lower", problem, build=lambda: _L_lower_kernel(problem))
    (L_lo,) = _chunks(lambda a, b: (L_fn(a, b, R_hi),), (C.xt_lo, C.xt_hi))
    notes = []
    if reference.has_jumps:
        inf = np.full(N, np.inf)
        up = UpperOut(inf, inf, None, None, None, None, None)
        notes.append("the exogenous input jumps: no upper bound (a jump can make |e_v| "
                     "smaller); T_upper and next are not bounded")
    else:
        fn = upper_kernel(problem, reference, grid)
        t = jnp.asarray(grid.t)
        rate_j = jnp.asarray(rate)
        table = threshold_upper_table(problem, 4.0 * rho)
        up = UpperOut(*_chunks(
            lambda *a: fn(*a, t, rate_j, mode_I.lower, mode_I.upper, table),
            (C.xt_lo, C.xt_hi, C.time_lo, C.time_hi, L_lo, T_lower), 1024))
    T_upper = np.minimum(up.T_event, up.T_ball)
    say(f"T_upper: {np.isfinite(T_upper).mean():.1%} of the cells bounded")
    nxt = _next_cells(C, up)
    if check_premises:
        say("checking the premises: L(R) over [r, R0_max], the decrease of V")
    premise_verdicts, guarantee = conclude_premises(jobs)
    return TimingMap(C, T_lower, T_upper, up.T_event, up.T_ball, nxt, V_bar, R0_max, rho,
                     policy, region, float(grid.t[-1]), guarantee, premise_verdicts,
                     time.perf_counter() - t_start, tuple(notes))


def _next_cells(C: Cells, up: UpperOut) -> list:
    """Per cell the indices of the cells that meet a window of its next event (``None`` where
    ``T_event`` is not bounded)."""
    out: list = []
    for c in range(len(C.time_lo)):
        if not math.isfinite(up.T_event[c]):
            out.append(None)
            continue
        hits = []
        for w in np.flatnonzero(up.win_any[c]):
            t0 = C.time_lo[c] + up.win_t0[c, w]
            t1 = C.time_hi[c] + up.win_t1[c, w]
            hits.append(cells_meeting(C, up.win_lo[c, w], up.win_hi[c, w],
                                      t0 - _TIME_PAD * (1 + abs(t0)),
                                      t1 + _TIME_PAD * (1 + abs(t1))))
        out.append(np.unique(np.concatenate(hits)) if hits else np.zeros(0, np.int64))
    return out


def map_json(m: TimingMap, problem, reference) -> dict:
    """The map as the JSON object of ``timing_map.json`` (docs/timing_map.md)."""
    def num(x):
        return float(x) if math.isfinite(x) else None

    C = m.cells
    cells = [{
        "xt_lo": C.xt_lo[c].tolist(), "xt_hi": C.xt_hi[c].tolist(),
        "reference_time_lo": float(C.time_lo[c]), "reference_time_hi": float(C.time_hi[c]),
        "T_lower": float(m.T_lower[c]), "T_upper": num(m.T_upper[c]),
        "T_event": num(m.T_event[c]), "T_ball": num(m.T_ball[c]),
        "next": None if m.next[c] is None else [int(k) for k in m.next[c]],
    } for c in range(len(C.time_lo))]
    reg = m.region
    return {
        "problem": problem.name, "reference": reference.name, "L_policy": m.policy,
        "region": {"x0_lo": reg.x0_lo.tolist(), "x0_hi": reg.x0_hi.tolist(),
                   "phase_lo": reg.phase_lo, "phase_hi": reg.phase_hi, "horizon": reg.horizon},
        "guarantee": m.guarantee, "premises": premise_summary(m.premise_verdicts),
        "V_bar": m.V_bar, "R0_max": m.R0_max, "rho": m.rho, "r": float(problem.r),
        "T_upper_cap": m.cap,
        "grid": {"xt_edges": C.x_edges.tolist(), "reference_time_range": list(C.t_range),
                 "box_first": C.box_first.tolist(), "box_time_cells": C.box_m.tolist()},
        "seconds": round(m.seconds, 3), "notes": list(m.notes), "cells": cells,
    }


def summary(m: TimingMap) -> dict:
    """Figures of a map: cell count, bounded fraction, median ``T_upper / T_lower``."""
    fin = np.isfinite(m.T_upper) & (m.T_lower > 0)
    ratio = m.T_upper[fin] / m.T_lower[fin]
    n_next = [len(x) for x in m.next if x is not None]
    return {
        "cells": int(len(m.T_lower)),
        "T_lower_min": float(m.T_lower.min()),
        "T_upper_bounded_fraction": float(np.isfinite(m.T_upper).mean()),
        "T_event_bounded_fraction": float(np.isfinite(m.T_event).mean()),
        "median_upper_over_lower": float(np.median(ratio)) if len(ratio) else None,
        "median_next_cells": float(np.median(n_next)) if n_next else None,
        "seconds": round(m.seconds, 3),
    }
