"""Branch and bound for the supremum of a function over a box, from an interval upper bound and
point values.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from etverify._chunked import run_chunked as _run_chunked

CHUNK = 4096
SLAB = 4 * CHUNK  # trial halves evaluated per batch (bounds the round's transient arrays)
STALL_WORK = 4.0  # the stall rule's rate is measured over a fourfold increase of evaluations
REFERENCE_SETS = ("trajectory", "ball", "box")  # the W-part of S(R): bounds/_refset.py


# ============================================================================ branch and bound


@dataclass(frozen=True)
class BnBResult:
    """Outcome of :func:`branch_and_bound` for a vector objective ``g`` (length ``m``).

    ``certified[j] >= sup g_j`` over the set (sound); ``sampled[j] = g_j(argmax[j]) <= sup g_j``
    (attained at a point of the set); ``boxes`` counts interval evaluations; ``converged``
    says whether every component met ``certified <= sampled (1 + rtol) + atol``.
    """

    certified: np.ndarray
    sampled: np.ndarray
    argmax: np.ndarray
    boxes: int
    converged: bool
    stopped_by: str = "converged"  # or "max_boxes", "deadline", "stalled", "no split"


def _halves(lo, hi, mid, dims):
    """The two halves of each box ``b`` split at ``mid[b]`` along ``dims[b]``: corner arrays of
    shape ``(boxes, 2, D)``, the lower half first."""
    idx = np.arange(len(lo))
    c_lo = np.repeat(lo[:, None, :], 2, axis=1)
    c_hi = np.repeat(hi[:, None, :], 2, axis=1)
    c_hi[idx, 0, dims] = mid[idx, dims]
    c_lo[idx, 1, dims] = mid[idx, dims]
    return c_lo, c_hi


def _trial_bounds(upper_fn, lo, hi, mid, trial, chunk):
    """``upper_fn`` on both halves of every box split along every coordinate in ``trial``:
    ``(ub, excluded)`` of shapes ``(boxes, len(trial), 2, m)`` and ``(boxes, len(trial), 2)``.
    The halves (:func:`_halves`, coordinate then box) are made and evaluated ``SLAB`` at a
    time, so that the trial corners of a large round never exist all at once."""
    n_a, n_d, dim = len(lo), len(trial), lo.shape[1]
    splits = n_a * n_d
    ubs, exs = [], []
    for start in range(0, splits, SLAB // 2):
        k = np.arange(start, min(start + SLAB // 2, splits))
        box = k % n_a
        c_lo, c_hi = _halves(lo[box], hi[box], mid[box], trial[k // n_a])
        ub, ex = _run_chunked(upper_fn, [c_lo.reshape(-1, dim), c_hi.reshape(-1, dim)], chunk)
        ubs.append(ub)
        exs.append(ex)
    ub = np.concatenate(ubs).reshape(n_d, n_a, 2, -1).transpose(1, 0, 2, 3)
    return ub, np.concatenate(exs).reshape(n_d, n_a, 2).transpose(1, 0, 2)


def _stalled(history, goal, max_boxes: int) -> bool:
    """Whether no component still above its tolerance would reach it within ``max_boxes``
    evaluations at the rate its relative gap has been closing.

    ``history``: ``(evaluations, gap)`` per round, ``gap[j]`` the certified bound's excess over
    the sampled value relative to it (0 for components already within tolerance); ``goal``: the
    tolerance on the same scale. The rate is the power law through the latest round and the
    last one with at most a quarter of its evaluations, ``gap ~ evaluations^-p``; a gap that did
    not shrink has rate 0. Judged only after ``max_boxes / 8`` evaluations, so that the rate
    comes from the cover's fine scale rather than its first, fast splits. (Why covers stall:
    a first-order enclosure in ``D`` split coordinates closes about as
    ``evaluations^(-1/D)``, so nine coordinates need ~10^9 times the work for a tenfold
    tighter gap.)
    """
    work, gap = history[-1]
    if work < max_boxes / 8 or not np.any(gap > 0):
        return False
    earlier = [h for h in history if h[0] * STALL_WORK <= work]
    if not earlier:
        return False
    work0, gap0 = earlier[-1]
    open_ = gap > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        rate = np.log(gap0[open_] / gap[open_]) / np.log(work / work0)
        need = np.where(rate > 0, np.log(work) + np.log(gap[open_] / goal[open_]) / rate,
                        np.inf)
    return bool(np.all(need > np.log(max_boxes)))


# The bookkeeping handles infinite bounds and samples with np.where (a problem that is NaN or
# infinite somewhere gives -inf samples and inf enclosures); both branches are computed, so
# inf - inf is evaluated where it is then discarded: not worth a warning.
@np.errstate(invalid="ignore")
def branch_and_bound(upper_fn, point_fn, lo, hi, *, rtol: float = 1e-2, atol: float = 1e-12,
                     max_boxes: int = 400_000, chunk: int = CHUNK, extra_points=None,
                     max_active: int = 5_000, weights=None, project=None, targets=None,
                     deadline: float | None = None, stop_stalled: bool = False) -> BnBResult:
    """Certified supremum of a vector function over a set covered by boxes.

    **Arguments:**

    - ``upper_fn(lo, hi)``: jitted, on ``(chunk, D)`` arrays of box corners, returns
      ``(ub, excluded)``: ``ub[b, j] >= sup g_j`` over box ``b`` intersected with the set, and
      ``excluded[b]`` true only where the box provably misses the set.
    - ``point_fn(points)``: jitted, returns ``(values, inside)``: ``g`` at points and whether
      each point is in the set.
    - ``lo, hi``: a box containing the set (``D`` numbers each).
    - ``extra_points``: points to evaluate first (samples in the set).
    - ``weights``: 0/1 per component; components with weight 0 are bounded (over the final
      cover) but do not drive the refinement.
    - ``project``: optional map of box centres to nearby points meant to lie in the set
      (e.g. radially onto its boundary); the centres and their projections are both tried.
    - ``targets``: optional per-component thresholds (a claim to separate from the bracket):
      a box is also retired for component ``j`` once ``ub_j <= targets[j]``, and component
      ``j`` stops driving the refinement once a sampled value exceeds ``targets[j]`` (the
      claim is then beaten from below). Tightens each component only as far as the
      threshold needs.
    - ``deadline``: a ``time.perf_counter()`` value; the refinement stops (``converged``
      false) at the first round that starts after it.
    - ``stop_stalled``: also stop (``converged`` false) once the cover cannot reach the
      tolerance within ``max_boxes`` at the rate it has been closing: see :func:`_stalled`.

    Boxes are split in two along the coordinate that lowers the larger half's bound most
    (all coordinates are tried); a box is retired once all its bounds are within the
    tolerance of the best sampled values. Returns a :class:`BnBResult`.
    """
    lo = np.asarray(lo, np.float64).reshape(1, -1)
    hi = np.asarray(hi, np.float64).reshape(1, -1)
    dim = lo.shape[1]
    widths0 = np.maximum(hi - lo, 0.0)[0]
    split_dims = np.nonzero(widths0 > 0)[0]
    scale0 = np.where(widths0 > 0, widths0, 1.0)

    sampled = None
    argmax = None

    def absorb(points):
        nonlocal sampled, argmax
        if points is None or len(points) == 0:
            return
        vals, inside = _run_chunked(point_fn, [np.asarray(points, np.float64)], chunk)
        vals = np.where(inside[:, None] & np.isfinite(vals), vals, -np.inf)
        best = np.argmax(vals, axis=0)
        best_vals = vals[best, np.arange(vals.shape[1])]
        if sampled is None:
            sampled = np.full(vals.shape[1], -np.inf)
            argmax = np.full((vals.shape[1], dim), np.nan)
        better = best_vals > sampled
        sampled = np.where(better, best_vals, sampled)
        argmax[better] = np.asarray(points)[best[better]]

    def absorb_centres(points):
        absorb(points)
        if project is not None:
            absorb(np.asarray(project(points), np.float64))

    absorb(extra_points)
    ub, excl = _run_chunked(upper_fn, [lo, hi], chunk)
    evaluated = 1
    keep = ~excl
    lo, hi, ub = lo[keep], hi[keep], ub[keep]
    m = ub.shape[1] if len(ub) else (len(sampled) if sampled is not None else 1)
    retired = np.full(m, -np.inf)
    wmask = np.ones(m, bool) if weights is None else np.asarray(weights) > 0
    if targets is not None:
        targets = np.broadcast_to(np.asarray(targets, np.float64), (m,))
    converged = True
    stopped_by = "converged"
    # coordinates worth trying: all at first and every 4th round; in between only those
    # that were chosen for at least 1% of the splits of the last full round
    useful = np.ones(len(split_dims), bool)
    it = 0
    history = []  # (evaluations, relative gap per component) at the start of each round
    while len(lo):
        absorb_centres(0.5 * lo + 0.5 * hi)
        low = np.where(np.isfinite(sampled), sampled, -np.inf) if sampled is not None \
            else np.full(m, -np.inf)
        target = np.where(np.isfinite(low), low + rtol * np.abs(low) + atol, -np.inf)
        active = wmask
        if targets is not None:
            target = np.maximum(target, targets)
            active = wmask & ~(low > targets)
        done = np.all((ub <= target) | ~active, axis=1)
        if np.any(done):
            retired = np.maximum(retired, ub[done].max(axis=0))
        lo, hi, ub = lo[~done], hi[~done], ub[~done]
        if not len(lo):
            break
        scale = np.maximum(np.abs(low), atol)
        # a component whose sampled sup is 0 (e.g. a coordinate g does not depend on) with
        # atol = 0 would give 0/0 in the priorities below
        scale = np.where(np.isfinite(scale) & (scale > 0), scale, 1.0)
        if stop_stalled:
            cert = np.maximum(retired, ub.max(axis=0))
            gap = np.where(active & (cert > target), (cert - low) / scale, 0.0)
            history.append((evaluated, gap))
        stop = ("max_boxes" if evaluated >= max_boxes else "no split" if len(split_dims) == 0
                else "deadline" if deadline is not None and time.perf_counter() > deadline
                else "stalled" if stop_stalled and _stalled(history, (target - low) / scale,
                                                            max_boxes) else None)
        if stop is not None:
            converged = False
            stopped_by = stop
            break
        excess = np.max(np.where(active, (ub - np.where(np.isfinite(low), low, 0.0)) / scale,
                                 -np.inf), axis=1)
        order = np.argsort(-excess)
        take = order[:max_active]
        rest = order[max_active:]
        a_lo, a_hi, a_ub = lo[take], hi[take], ub[take]
        full_round = it % 4 == 0
        trial = split_dims if full_round else split_dims[useful]
        it += 1
        n_a, n_d = len(a_lo), len(trial)
        mid = 0.5 * a_lo + 0.5 * a_hi
        c_ub, c_ex = _trial_bounds(upper_fn, a_lo, a_hi, mid, trial, chunk)
        evaluated += 2 * n_a * n_d
        c_ub = np.where(c_ex[..., None], -np.inf, c_ub)
        lowv = np.where(np.isfinite(low), low, 0.0)
        score = np.max(np.where(active, (c_ub - lowv) / scale, -np.inf), axis=(2, 3))
        parent = np.max(np.where(active, (a_ub - lowv) / scale, -np.inf), axis=1)
        best = np.argmin(score, axis=1)
        gain = parent - score[np.arange(n_a), best]
        rel_w = (a_hi - a_lo)[:, trial] / scale0[trial]
        widest = np.argmax(rel_w, axis=1)
        choice = np.where(gain > 1e-12 * np.maximum(np.abs(parent), 1.0), best, widest)
        if full_round:
            counts = np.bincount(choice, minlength=n_d)
            useful = counts >= max(1, int(0.01 * n_a))
            if not np.any(useful):
                useful[np.argmax(counts)] = True
        idx = np.arange(n_a)
        new_lo, new_hi = _halves(a_lo, a_hi, mid, trial[choice])
        new_lo, new_hi = new_lo.reshape(-1, dim), new_hi.reshape(-1, dim)
        new_ub = c_ub[idx, choice].reshape(-1, m)
        new_ex = c_ex[idx, choice].reshape(-1)
        lo = np.concatenate([lo[rest], new_lo[~new_ex]])
        hi = np.concatenate([hi[rest], new_hi[~new_ex]])
        ub = np.concatenate([ub[rest], new_ub[~new_ex]])
    if len(lo):
        retired = np.maximum(retired, ub.max(axis=0))
    if sampled is None:
        sampled = np.full(m, -np.inf)
        argmax = np.full((m, dim), np.nan)
    certified = np.maximum(retired, sampled)  # an empty cover: the set has no box left
    return BnBResult(certified, sampled, argmax, evaluated, converged, stopped_by)
