"""The cells of a timing map: boxes of tracking error x reference time over the event-state
set.

The event states of every trajectory from a region lie in
``E = {V(xt) <= V_bar, ||xt|| >= r} x [phi_lo, phi_hi + horizon]`` (reference time), the set
certify bounds (etverify/certify/_search.py, step 1). The map covers ``E`` by the boxes of a
tensor grid of tracking error (``p`` cells per axis over ``[-rho, rho]``,
``rho >= alpha1^{-1}(V_bar)``; boxes that provably miss ``E`` are dropped), each box cut into
its own number of equal cells of reference time, more near ``xt = 0`` (:func:`time_counts`).
The tensor grid makes the cells an enclosure meets a matter of index ranges
(:func:`cells_meeting`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


class Cells(NamedTuple):
    """The cells (rows) and the grid they come from.

    ``xt_lo``, ``xt_hi``: ``(N, n)``; ``time_lo``, ``time_hi``: ``(N,)`` reference times;
    ``x_edges``: ``(n, p + 1)`` grid lines of each tracking-error axis; ``t_range``: the
    reference times covered; per tracking-error box of the grid (C order, ``p^n``),
    ``box_first``: the index of its first cell (-1 where the box was dropped) and ``box_m``:
    its number of equal cells of reference time (cells ``box_first .. box_first + box_m - 1``
    in time order).
    """

    xt_lo: np.ndarray
    xt_hi: np.ndarray
    time_lo: np.ndarray
    time_hi: np.ndarray
    x_edges: np.ndarray
    t_range: tuple
    box_first: np.ndarray
    box_m: np.ndarray


def grid_counts(n: int, cells: int, kept_fraction) -> int:
    """``p`` (even, so that 0 is a grid line) with about ``cells ** (n / (n + 1))`` kept
    tracking-error boxes: ``kept_fraction(p)`` is the fraction of the ``p^n`` boxes kept."""
    target = cells ** (n / (n + 1.0))
    p = max(2, 2 * int(math.floor(0.5 * target ** (1.0 / n))))
    while p ** n * kept_fraction(p) < target and p < 4096:
        p += 2
    return p


def time_counts(s_lo: np.ndarray, s_hi: np.ndarray, r: float, cells: int) -> np.ndarray:
    """Cells of reference time per kept box, ``ceil(cells w_b / sum w)`` with
    ``w_b = 1 / max(s_lo, s_hi / 2, r)`` (at least ``cells`` in all): near ``xt = 0`` the
    reference's spread over a cell decides the sign of the rates more than the tracking
    error's does."""
    w = 1.0 / np.maximum(np.maximum(s_lo, 0.5 * s_hi), r)
    return np.maximum(1, np.ceil(cells * w / w.sum())).astype(np.int64)


def axis_edges(rho: float, p: int, spread: float) -> np.ndarray:
    """``p + 1`` grid lines over ``[-rho, rho]``, ``A sinh``-spaced with ``A = rho / spread``
    (cells about ``spread`` times narrower at 0 than at ``+-rho``), uniform for
    ``spread <= 1``."""
    if spread <= 1.0:
        e = np.linspace(-rho, rho, p + 1)
    else:
        e = rho / spread * np.sinh(np.linspace(-1.0, 1.0, p + 1) * np.arcsinh(spread))
    e[0], e[-1] = -rho, rho
    if p % 2 == 0:
        e[p // 2] = 0.0
    return e


def _tensor_boxes(edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The boxes of the tensor grid with grid lines ``edges[j]`` on axis ``j`` (C order)."""
    n, p = edges.shape[0], edges.shape[1] - 1
    idx = np.stack(np.meshgrid(*[np.arange(p)] * n, indexing="ij"), -1).reshape(-1, n)
    lo = np.stack([edges[j][idx[:, j]] for j in range(n)], -1)
    hi = np.stack([edges[j][idx[:, j] + 1] for j in range(n)], -1)
    return lo, hi


def norm_range(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(min, max)`` of ``||x||`` over each box (rows), in floats (for the layout only)."""
    s_lo = np.sqrt(np.sum(np.where((lo <= 0) & (hi >= 0), 0.0,
                                   np.minimum(lo * lo, hi * hi)), -1))
    return s_lo, np.sqrt(np.sum(np.maximum(lo * lo, hi * hi), -1))


def _time_edges(t_lo: float, t_hi: float, m: int) -> np.ndarray:
    """The ``m`` equal cells of reference time of a box (one degenerate if ``t_lo == t_hi``)."""
    return np.array([t_lo, t_lo]) if t_hi == t_lo else np.linspace(t_lo, t_hi, m + 1)


def partition(keep, n: int, rho: float, t_lo: float, t_hi: float, cells: int, r: float,
              spread: float = 1.0) -> Cells:
    """At least ``cells`` cells over ``E`` (``keep(lo, hi)``: the mask of tracking-error boxes
    that may meet ``{V <= V_bar, ||xt|| >= r}``; ``spread``: :func:`axis_edges`)."""

    def boxes(p):
        edges = np.stack([axis_edges(rho, p, spread)] * n)
        lo, hi = _tensor_boxes(edges)
        return edges, lo, hi, np.asarray(keep(lo, hi), bool)

    p = grid_counts(n, cells, lambda p: float(np.mean(boxes(p)[3])))
    x_edges, lo, hi, mask = boxes(p)
    lo, hi = lo[mask], hi[mask]
    if t_hi == t_lo:
        m = np.ones(len(lo), np.int64)
    else:
        m = time_counts(*norm_range(lo, hi), r, cells)
    box_first = np.full(p ** n, -1, np.int64)
    box_first[mask] = np.concatenate([[0], np.cumsum(m)[:-1]]) if len(m) else []
    box_m = np.zeros(p ** n, np.int64)
    box_m[mask] = m
    edges = [_time_edges(t_lo, t_hi, int(k)) for k in m]
    cat = (lambda xs: np.concatenate(xs)) if edges else (lambda xs: np.zeros(0))
    return Cells(np.repeat(lo, m, 0), np.repeat(hi, m, 0), cat([e[:-1] for e in edges]),
                 cat([e[1:] for e in edges]), x_edges, (float(t_lo), float(t_hi)),
                 box_first, box_m)


def _index_range(edges: np.ndarray, a: float, b: float) -> tuple[int, int]:
    """Indices ``[i, j)`` of the grid cells ``[edges[k], edges[k + 1]]`` that meet ``[a, b]``
    (closed cells: a point on a grid line meets both neighbours)."""
    i = int(np.searchsorted(edges, a, side="left")) - 1  # the first cell with edges[i + 1] >= a
    j = int(np.searchsorted(edges, b, side="right"))  # past the last with edges[j - 1] <= b
    return max(i, 0), min(j, len(edges) - 1)


def cells_meeting(cells: Cells, xt_lo, xt_hi, t_lo: float, t_hi: float) -> np.ndarray:
    """Indices of the cells that meet the box ``[xt_lo, xt_hi] x [t_lo, t_hi]``."""
    n = len(xt_lo)
    ranges = [_index_range(cells.x_edges[j], xt_lo[j], xt_hi[j]) for j in range(n)]
    if any(i >= j for i, j in ranges):
        return np.zeros(0, np.int64)
    p = cells.x_edges.shape[1] - 1
    grid = np.meshgrid(*[np.arange(i, j) for i, j in ranges], indexing="ij")
    flat = np.ravel_multi_index(tuple(g.reshape(-1) for g in grid), (p,) * n)
    out = []
    for b in flat[cells.box_first[flat] >= 0]:
        i, j = _index_range(_time_edges(*cells.t_range, int(cells.box_m[b])), t_lo, t_hi)
        out.append(cells.box_first[b] + np.arange(i, j))
    return np.concatenate(out) if out else np.zeros(0, np.int64)


def cells_containing(cells: Cells, xt, t: float) -> np.ndarray:
    """Indices of the cells whose closed box contains the point ``(xt, t)``."""
    return cells_meeting(cells, xt, xt, t, t)
