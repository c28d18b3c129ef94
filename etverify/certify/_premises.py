"""The premises of a certificate, checked: the claimed ``L(R)`` (eqn:lip_gamma) and the decrease
of ``V`` (A1) on which :func:`etverify.certify.certify`'s set of event states rests.

A certificate is only as good as these two:

- **L(R).** The trigger eqn:trig_con uses ``L_i = L(||xt(t_i)||)`` with ``||xt(t_i)||`` in
  ``[r, R0_max]``; eqn:Vdot needs ``L(R)`` to satisfy eqn:lip_gamma on ``S(R)`` for every such
  ``R``. :func:`lipschitz_premise` is the ONE place that calls the bound module's verdict
  (:func:`etverify.bounds.check_lipschitz_claim`) for it. It decides as ``bounds`` does:
  a claim within ``ROUNDING_RTOL`` (relative) of the certified sup is VERIFIED (an exact
  claim is certified a few ulps above itself); the decrease below is then checked with
  ``sigma (1 + ROUNDING_RTOL)``, which covers an ``L`` that much larger.
- **Decrease.** With the trigger holding ``beta L_i^T |e| <= sigma alpha3`` between events,
  eqn:Vdot_asymp gives ``Vdot <= dV/dxt G(xi) + sigma alpha3(||xt||)``. So ``V`` does not increase
  while ``||xt|| >= r`` (the step of Lemma lem:bounded that bounds the event states by
  ``V_bar``) as soon as ``D_sigma(xi) = dV/dxt G(xi) + sigma alpha3(||xt||) <= 0`` on
  ``{V(xt) <= V_bar, ||xt|| >= r}`` x the reference's states. (A1) implies it
  (``D_sigma <= D_1``) with the margin ``(1 - sigma) alpha3 > 0``: it is strict where (A1)
  holds with equality (the spring: ``D_1 = 0``) and can in principle be proved by intervals;
  a point with ``D_sigma > 0`` breaks (A1) too. (For the spring the margin at the r-sphere,
  ``(1 - sigma) alpha3(r) = 1.2e-5``, is small against the affine enclosure's second-order
  remainders, ``~ w^2`` for boxes of width ``w``; the cancelling cubic terms, one value to
  the affine interpreter, cancel exactly: see docs/certify.md.)
  :func:`decrease_on_boxes` bounds ``D_sigma`` over certify's first cover of the event states
  (which cover ``{V(xt) <= V_bar, ||xt|| >= r}`` x the reference's orbit: where the trajectory
  is while ``||xt|| >= r``). (:func:`etverify.bounds.decrease_check`, (A1) over ``S(R0_max)``,
  is not called: it cannot prove (A1) where it holds with equality, and its compilation alone
  took about a minute for the spring on the shared machine.)

Each premise ends as a :class:`etverify.verdicts.Verdict` (VERIFIED, FALSIFIED with the point,
UNKNOWN with the bracket); :func:`guarantee` turns them into ``"certified"``, ``"conditional"``
or ``"none"``.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from etverify._cache import kernel
from etverify._config import kept_jit
from etverify._stored_kernels import content_key
from etverify.bounds import (
    DEFAULT_BUDGET_S,
    EXPECTED_FAILURES,
    ROUNDING_RTOL,
    Interval,
    natural_inclusion,
    within_rounding,
)
from etverify.verdicts import FALSIFIED, UNKNOWN, VERIFIED, Verdict, worst

LIPSCHITZ = "L(R) eqn:lip_gamma on S(R), R in [r, R0_max]"
DECREASE = ("decrease: dV/dxt G + sigma alpha3 <= 0 where V <= V_bar, ||xt|| >= r "
            "((A1), eqn:Vdot_neg)")


def lipschitz_premise(problem, reference, r: float, R_max: float, *, max_radii: int = 12,
                      reference_set="box", rtol_coarse: float = 0.25,
                      rtol_fine: float = 1e-2, cancel: threading.Event | None = None,
                      deadline: float | None = None) -> Verdict:
    """The claimed ``L(R)`` over the whole interval ``[r, R_max]`` (eqn:lip_gamma).

    The bound module (:func:`etverify.bounds.check_lipschitz_claim`) certifies the sup
    ``L_cert(R_k)`` over ``S(R_k)`` at radii ``r = R_0 < ... < R_K = R_max``. ``S(R)`` grows
    with ``R``, so ``L_cert(R_{k+1})`` holds on ``S(R)`` for every ``R <= R_{k+1}``: the claim
    holds on the cell ``[R_k, R_{k+1}]`` if ``L_cert(R_{k+1})`` is at most the claim's interval
    lower bound over the cell (natural inclusion of ``problem.lipschitz``). The radii start as
    ``[r, R_max]``; a cell not covered is split at its geometric midpoint, and a radius whose
    coarse bracket (``rtol_coarse``) is not below the claim is bracketed again with
    ``rtol_fine``, until every cell is covered or ``max_radii`` radii are used. VERIFIED when
    every cell is covered, FALSIFIED when the bound module finds a counterexample pair at some
    radius, else UNKNOWN (the cells not covered are named in the evidence). ``cancel``: when
    set (the decrease premise was FALSIFIED), stop before the next bracket, UNKNOWN;
    ``deadline`` (``time.perf_counter()``): no new bracket after it, UNKNOWN with the cells
    not covered.
    """
    from etverify.bounds import check_lipschitz_claim

    claim_I = natural_inclusion(problem.lipschitz)
    done: dict[float, tuple] = {}  # R -> (L_certified, rtol used, verdict)

    def bracket(Rs, rtol):
        # within the budget left, and stopping between radii once cancelled
        budget = DEFAULT_BUDGET_S if deadline is None else \
            min(DEFAULT_BUDGET_S, max(deadline - time.perf_counter(), 1e-3))
        _, parts = check_lipschitz_claim(problem, reference, Rs, reference_set=reference_set,
                                         rtol=rtol, budget_s=budget, stop=cancelled)
        for R, part in zip(Rs, parts):
            done[float(R)] = (np.asarray(part.evidence["L_certified"], np.float64), rtol, part)

    def claim_lo(a, b):
        # within rounding, as `bounds` decides (ROUNDING_RTOL): the decrease premise is
        # checked with sigma (1 + ROUNDING_RTOL), which covers an L that large (_decrease_fn)
        return within_rounding(claim_I(Interval(float(a), float(b))).lower)

    def cancelled():
        return cancel is not None and cancel.is_set()

    if cancelled():
        return _SKIPPED
    Rs = [float(r)] if not R_max > r else [float(r), float(R_max)]
    bracket(Rs, rtol_coarse)
    out_of_time = False
    while True:
        if cancelled():
            return _SKIPPED
        bad = [p for _, _, p in done.values() if p.status == FALSIFIED]
        if bad:
            evidence = {"radii": sorted(done), "reference_set": _set_name(reference_set),
                        "counterexample": bad[0].evidence.get("counterexample")}
            return Verdict(FALSIFIED, LIPSCHITZ, evidence)
        Rs = sorted(done)
        cells = [(Rs[0], Rs[0])] + list(zip(Rs[:-1], Rs[1:]))
        uncovered = [(a, b) for a, b in cells if not np.all(claim_lo(a, b) >= done[b][0])]
        if not uncovered or len(done) >= max_radii:
            break
        refine = sorted({b for a, b in uncovered if done[b][1] > rtol_fine})
        mids = [math.sqrt(a * b) for a, b in uncovered if b > a * (1 + 1e-6)]
        mids = mids[:max(0, max_radii - len(done))]
        if not refine and not mids:
            break
        if cancelled():
            return _SKIPPED
        if deadline is not None and time.perf_counter() > deadline:
            out_of_time = True
            break
        if refine:  # first make the brackets at the cells' upper ends tight
            bracket(refine, rtol_fine)
        else:
            bracket(mids, rtol_coarse)
    evidence = {"radii": Rs, "reference_set": _set_name(reference_set),
                "statuses": [done[R][2].status for R in Rs],
                "L_certified": [done[R][0].tolist() for R in Rs],
                "L_claimed": [np.asarray(done[R][2].evidence["L_claimed"]).tolist() for R in Rs],
                "uncovered_cells": [[float(a), float(b)] for a, b in uncovered],
                "rounding_rtol": ROUNDING_RTOL}
    if out_of_time:
        evidence["stopped"] = "the budget was spent (raise --budget)"
    return Verdict(UNKNOWN if uncovered else VERIFIED, LIPSCHITZ, evidence)


class BoxCondition(NamedTuple):
    """A function ``g(y)`` of the event states, ``y = [xt, xd, w, mode]`` (certify's
    coordinates), that :func:`condition_on_boxes` proves ``<= 0`` over certify's cover of
    ``{V(xt) <= V_bar, ||xt|| >= r}`` x the reference's states. ``name``: the verdict's
    claim; ``value_name``: the name of ``g``'s value in a counterexample; ``key``: plain
    values that identify ``g`` beyond the problem and reference (its kernels are cached and
    kept under them); ``scale``: a point with ``g > 1e-9 scale`` is a counterexample."""

    name: str
    value_name: str
    fn: Callable
    key: tuple
    scale: float


def event_state_flow(problem, reference) -> Callable:
    """``y -> (xt, G)`` for an event state ``y = [xt, xd, w, mode]`` (certify's coordinates):
    the tracking error and its rate with the control continuous, ``G(xi) = f(xt + xd,
    gamma(xi)) - f_r(xd, v)``."""
    n = problem.n

    def flow(y):
        xt, xd = y[:n], y[n:2 * n]
        w, mode = y[2 * n:-1], y[-1]
        v = reference.exo_output(w, mode)
        xi = jnp.concatenate([xt, xd, v])
        return xt, problem.plant(xt + xd, problem.controller(xi)) - reference.dynamics(xd, v)

    return flow


def _decrease_fn(problem, reference):
    """``D_sigma(y)``, ``y = [xt, xd, w, mode]`` (module docstring)."""
    # A claimed L VERIFIED within rounding may be below the true Lipschitz vector by the
    # factor 1 + ROUNDING_RTOL; the trigger's margin then covers sigma that much larger.
    sigma = float(problem.sigma) * (1 + ROUNDING_RTOL)
    lyap = problem.lyapunov
    flow = event_state_flow(problem, reference)

    def D(y):
        xt, G = flow(y)
        return jnp.dot(jax.grad(lyap.V)(xt), G) + sigma * lyap.alpha3(jnp.sqrt(jnp.sum(xt**2)))

    return D


def decrease_condition(problem, reference) -> BoxCondition:
    """The decrease premise ``D_sigma <= 0`` (module docstring) as a :class:`BoxCondition`."""
    r = float(problem.r)
    scale = float(natural_inclusion(problem.lyapunov.alpha3)(Interval(r, r)).lower)
    return BoxCondition(DECREASE, "D_sigma", _decrease_fn(problem, reference), ("D_sigma",),
                        scale)


def _condition_point_lower(problem, reference, condition: BoxCondition):
    """Jitted ``(xt, theta, rate, mode_lo, mode_hi) -> lower end of g``: the tracking error
    ``xt`` with the reference enclosed at time ``theta`` (certify's cells, of width 0) and its
    mode over ``[mode_lo, mode_hi]``; the proof that a sampled point breaks the condition
    (``> 0``) rather than its float value alone."""
    from etverify.bounds import affine_inclusion, reference_state_cells

    D_I = affine_inclusion(condition.fn, intersect=True)
    n = problem.n

    @jax.jit
    def lower(xt, theta, rate, mode_lo, mode_hi):
        t = jnp.reshape(theta, (1,))
        rlo, rhi = reference_state_cells(reference, n, rate, t, t)
        lo = jnp.concatenate([xt, rlo[0], mode_lo])
        hi = jnp.concatenate([xt, rhi[0], mode_hi])
        return D_I(Interval(lo, hi)).lower

    return lower


def _condition_box_kernel(problem, reference, condition: BoxCondition):
    """Jitted ``(xt_lo, xt_hi, th_lo, th_hi, rate, mode_lo, mode_hi) -> (upper, centre)``:
    an affine-arithmetic upper bound of ``g`` over each box of event states (tracking
    error box x reference-time cell, the reference enclosed on its orbit as in certify) and
    ``g`` at the box's centre (the reference at its state at the centre time)."""
    from etverify.bounds import affine_inclusion, reference_state_cells

    n = problem.n
    D = condition.fn
    D_I = affine_inclusion(D, intersect=True)

    def build(m):
        def batch(xlo, xhi, th_lo, th_hi, rate, mode_lo, mode_hi):
            rlo, rhi = reference_state_cells(reference, n, rate, th_lo, th_hi)
            k = xlo.shape[0]
            lo = jnp.concatenate([xlo, rlo, jnp.broadcast_to(mode_lo, (k, m))], 1)
            hi = jnp.concatenate([xhi, rhi, jnp.broadcast_to(mode_hi, (k, m))], 1)
            ub = jax.vmap(lambda a, b: D_I(Interval(a, b)).upper)(lo, hi)
            th_c = 0.5 * (th_lo + th_hi)
            xd_c, w_c, _ = jax.vmap(reference.initial)(th_c)
            rc = jnp.concatenate([xd_c, w_c], 1)
            mc = jnp.broadcast_to(0.5 * (mode_lo + mode_hi), (k, m))
            centre = jax.vmap(D)(jnp.concatenate([0.5 * (xlo + xhi), rc, mc], 1))
            return ub, centre

        # the code's own digest is part of every key, so no older name needs keeping
        return kept_jit(batch, keep=content_key("condition boxes " + repr(condition.key),
                                                problem, reference, m, whole_problem=True))

    return build


DECREASE_MAX_BOXES = 8_000_000  # the built-in Case I / II regions need 0.87M / 0.87M


def condition_kernel(problem, reference, n_mode: int = 1,
                     condition: BoxCondition | None = None):
    """The jitted kernel of :func:`condition_on_boxes`, built once per problem, reference and
    condition (default: the decrease premise)."""
    condition = condition or decrease_condition(problem, reference)
    return kernel("condition_boxes", problem, reference, int(n_mode), condition.key,
                  build=lambda: _condition_box_kernel(problem, reference, condition)(
                      int(n_mode)))


def decrease_on_boxes(problem, reference, boxes, V_bar: float, rate, mode_I, **options
                      ) -> Verdict:
    """The decrease premise ``D_sigma <= 0`` (module docstring) over ``boxes``:
    :func:`condition_on_boxes` with :func:`decrease_condition`."""
    return condition_on_boxes(problem, reference, boxes, V_bar, rate, mode_I, **options)


def condition_on_boxes(problem, reference, boxes, V_bar: float, rate, mode_I, *,
                      max_boxes: int = DECREASE_MAX_BOXES, max_rounds: int = 64,
                      deadline: float | None = None,
                      cancel: threading.Event | None = None,
                      share: tuple | None = None,
                      condition: BoxCondition | None = None) -> Verdict:
    """``D_sigma <= 0`` (module docstring), or ``condition``'s ``g <= 0`` (a
    :class:`BoxCondition`), over the event-state set that certify covered:
    ``boxes = (xt_lo, xt_hi, th_lo, th_hi)`` cover ``{V(xt) <= V_bar, ||xt|| >= r}`` x the
    reference at its times in the cells. Boxes whose bound is not ``<= 0`` are halved along
    the coordinate whose split bounds lowest (ties: the widest, the reference time scaled by
    the reference's rate) for up to ``max_rounds`` rounds or ``max_boxes`` box evaluations (a
    round that would pass it is not started: time and memory stay bounded) or until
    ``deadline`` (``time.perf_counter()``);
    boxes that provably miss the set are dropped. VERIFIED when every
    box is ``<= 0``; FALSIFIED when a box centre in the set has ``g`` clearly ``> 0`` and
    its enclosure there (:func:`_condition_point_lower`) is ``> 0`` too (for the decrease,
    that point breaks (A1) too); else UNKNOWN with the bracket (a point whose float value
    alone is positive is reported with ``proven: False``). ``cancel``: when set (the L(R)
    premise FALSIFIED), stop at the next round, UNKNOWN and skipped. ``share``: ``(time,
    busy)``: no round starts after ``time`` while ``busy()`` (the L(R) premise still running)
    is true, so that the decrease, whose cap grows with the budget, leaves that premise its
    share of it."""
    from etverify._chunked import run_chunked
    from etverify.certify._region import _CHUNK
    from etverify.certify._search import _chunked, _halves, _keep_fn

    n, r = problem.n, float(problem.r)
    condition = condition or decrease_condition(problem, reference)
    name, value_name = condition.name, condition.value_name
    mode_lo = jnp.atleast_1d(jnp.asarray(mode_I.lower, jnp.float64))
    mode_hi = jnp.atleast_1d(jnp.asarray(mode_I.upper, jnp.float64))
    kern = condition_kernel(problem, reference, int(mode_lo.shape[0]), condition)
    rate_j = jnp.asarray(rate, jnp.float64)
    keep = _keep_fn(problem, reference, V_bar)  # chunked: one compilation for every round

    def evaluate(xl, xh, tl, th):
        out = run_chunked(lambda *a: kern(*a, rate_j, mode_lo, mode_hi),
                           [xl, xh, tl, th], _CHUNK)
        return out if out is not None else (np.zeros(0), np.zeros(0))

    V = problem.lyapunov.V
    V_batch = _chunked(kernel("batched_V", V, build=lambda: jax.jit(jax.vmap(V))), _CHUNK)

    def in_set(xc):
        V = V_batch(xc)
        return (V <= V_bar * (1 - 1e-12)) & (np.sum(xc**2, 1) >= r * r * (1 + 1e-12))

    xl, xh, tl, th = (np.asarray(a, np.float64) for a in boxes)
    ub, ce = evaluate(xl, xh, tl, th)
    point = {}

    def absorb(xl, xh, tl, th, ce, best):
        vals = np.where(in_set(0.5 * (xl + xh)), ce, -np.inf)
        j = int(np.argmax(vals))
        if vals[j] > best:
            point.update(xt=(0.5 * (xl[j] + xh[j])).tolist(),
                         reference_time=float(0.5 * (tl[j] + th[j])))
            point[value_name] = float(vals[j])
            return float(vals[j])
        return best

    sampled = absorb(xl, xh, tl, th, ce, -np.inf)
    stopped = None
    retired_ub = -np.inf
    total, rounds = len(xl), 0
    scale = condition.scale
    while True:
        bad = ub > 0
        if np.any(~bad):
            retired_ub = max(retired_ub, float(ub[~bad].max()))
        xl, xh, tl, th, ub = xl[bad], xh[bad], tl[bad], th[bad], ub[bad]
        if not len(xl) or sampled > 1e-9 * scale or rounds >= max_rounds or total >= max_boxes:
            break
        if deadline is not None and time.perf_counter() > deadline:
            stopped = "the budget was spent (raise --budget)"
            break
        if cancel is not None and cancel.is_set():
            return _skipped(name)
        if share is not None and time.perf_counter() > share[0] and share[1]():
            stopped = ("its half of the budget was spent while the L(R) premise ran (raise "
                       "--budget)")
            break
        rounds += 1
        # Each box is halved along every axis (tracking error, reference time) and the split
        # whose worse half bounds lowest is kept: on the spring's quick region 3.8x fewer box
        # evaluations than always halving the widest axis (347k against 1.31M).
        lo = np.concatenate([xl, tl[:, None]], 1)
        hi = np.concatenate([xh, th[:, None]], 1)
        k = len(lo)
        w = (hi - lo) / np.concatenate([np.ones(n), [1.0 / max(float(np.max(rate)), 1e-12)]])
        halves = [h for a in range(n + 1) for h in _halves(lo, hi, a)]
        kl = np.concatenate([h[0] for h in halves])
        kh = np.concatenate([h[1] for h in halves])
        alive = keep(kl[:, :n], kh[:, :n])
        if total + int(alive.sum()) > max_boxes:  # the round does not fit: stop (UNKNOWN)
            rounds -= 1
            break
        ubs = np.full(len(kl), -np.inf)  # (axis, half, box) flattened
        if np.any(alive):
            args = (kl[alive, :n], kh[alive, :n], kl[alive, n], kh[alive, n])
            u, c = evaluate(*args)
            ubs[alive] = u
            sampled = absorb(*args, c, sampled)
            total += int(alive.sum())
        score = ubs.reshape(n + 1, 2, k).max(axis=1)  # the worse half of each split
        tie = score <= score.min(axis=0, keepdims=True)
        axis = np.argmax(np.where(tie, w.T, -1.0), axis=0)  # among the best, the widest
        sel = ((axis[None, :] * 2 + np.arange(2)[:, None]) * k + np.arange(k)[None, :]).ravel()
        sel = sel[alive[sel]]
        xl, xh, tl, th, ub = kl[sel, :n], kh[sel, :n], kl[sel, n], kh[sel, n], ubs[sel]
        if not len(xl):
            break
    cert = max(retired_ub, float(ub.max()) if len(ub) else -np.inf)
    evidence = {"V_bar": float(V_bar), "sigma": float(problem.sigma), "sup_sampled": sampled,
                "sup_certified": cert, "boxes": int(total), "rounds": rounds,
                "set": "certify's first cover of {V(xt) <= V_bar, ||xt|| >= r} x reference cells"}
    if stopped:
        evidence["stopped"] = stopped
    if cert <= 0:
        return Verdict(VERIFIED, name, evidence, (sampled, cert))
    if sampled > 1e-9 * scale:
        # xt and the reference at its state at that time; FALSIFIED once the enclosure of
        # g there is above 0, not on its float value alone
        lower = _condition_point_lower(problem, reference, condition)(
            jnp.asarray(point["xt"], jnp.float64), jnp.float64(point["reference_time"]),
            rate_j, mode_lo, mode_hi)
        point[value_name + "_lower"] = float(lower)
        evidence["counterexample"] = point
        if point[value_name + "_lower"] > 0:
            return Verdict(FALSIFIED, name, evidence, (sampled, cert))
        point["proven"] = False
    return Verdict(UNKNOWN, name, evidence, (sampled, cert))


class _Background(NamedTuple):
    decrease: Future  # the decrease verdict
    lip: Future  # the L(R) verdict
    threads: tuple  # the two workers
    cancel: threading.Event  # set when the decrease is FALSIFIED: the L(R) check stops


_SKIPPED = Verdict(UNKNOWN, LIPSCHITZ, {"skipped": "not checked: the decrease premise is "
                                                   "FALSIFIED"})
def _skipped(name: str) -> Verdict:
    return Verdict(UNKNOWN, name, {"skipped": "not finished: the L(R) premise is FALSIFIED"})


def _set_name(reference_set):
    return reference_set if isinstance(reference_set, str) else reference_set.to_dict()


def _failed(name: str, exc: BaseException) -> Verdict:
    """An expected failure (a primitive the interval rules lack, bad input) is UNKNOWN with
    its reason; anything else is a bug and propagates."""
    if not isinstance(exc, EXPECTED_FAILURES):
        raise exc
    return Verdict(UNKNOWN, name, {"error": f"{type(exc).__name__}: {exc}"})


def start(problem, reference, boxes, V_bar: float, R0_max: float, rate, mode_I,
          reference_set="box", deadline: float | None = None) -> _Background:
    """Begin both premise checks, each in a background thread, beside certify's branch and
    bound (their compilations, single-threaded, then overlap on two cores): the decrease over
    ``boxes``, certify's first cover of the event states (:func:`decrease_on_boxes`; any cover
    of the set will do, the branch and bound only refines it), and the L(R) premise over
    ``reference_set``, the W part of ``S(R)``. When the decrease is FALSIFIED (no guarantee
    either way) the L(R) check stops at its next bracket and is reported as not checked.
    ``deadline`` (``time.perf_counter()``, certify's budget): neither starts a new round or
    radius after it (UNKNOWN, "the budget was spent"); while the L(R) premise runs, the
    decrease starts no round after half of it (the L(R) premise's share of the cores)."""
    r = float(problem.r)
    R_max = max(float(R0_max), r)
    decrease, lip = Future(), Future()
    cancel = threading.Event()

    # box evaluations of the decrease: a memory cap of 8M, and a small budget bounds them
    # too (40k per second of it, at least 2M: a quick run spends no more than it used to)
    left = math.inf if deadline is None else deadline - time.perf_counter()
    max_boxes = int(min(DECREASE_MAX_BOXES, max(2_000_000, 40_000 * left)))
    # while the L(R) premise runs, the decrease takes at most half of the budget left
    share = None if deadline is None else (time.perf_counter() + 0.5 * left,
                                           lambda: not lip.done())

    def work_decrease():
        try:
            dec = decrease_on_boxes(problem, reference, boxes, V_bar, rate, mode_I,
                                    max_boxes=max_boxes, deadline=deadline, cancel=cancel,
                                    share=share)
            if dec.status == FALSIFIED:
                cancel.set()
            decrease.set_result(dec)
        except BaseException as exc:  # raised again (or UNKNOWN if expected) by finish
            decrease.set_exception(exc)

    def work_lip():
        try:
            verdict = lipschitz_premise(problem, reference, r, R_max,
                                        reference_set=reference_set, cancel=cancel,
                                        deadline=deadline)
            if verdict.status == FALSIFIED:  # no guarantee either way: the decrease stops
                cancel.set()
            lip.set_result(verdict)
        except BaseException as exc:  # raised again (or UNKNOWN if expected) by finish
            lip.set_exception(exc)

    # Daemons: an exception in the caller does not wait for them. finish() joins them, so
    # that the process never exits with a thread inside a JAX computation.
    threads = tuple(threading.Thread(target=fn, name=f"etverify-premise-{name}", daemon=True)
                    for name, fn in (("decrease", work_decrease), ("lipschitz", work_lip)))
    for t in threads:
        t.start()
    return _Background(decrease, lip, threads, cancel)


def finish(bg: _Background) -> list:
    """Both premises from :func:`start`: ``[L(R) verdict, decrease verdict]``. A check that
    failed in an expected way (a primitive the interval rules lack, bad input) is UNKNOWN
    with the error as its evidence; any other exception propagates. When the decrease is
    FALSIFIED the L(R) check is skipped (there is no guarantee either way)."""
    for t in bg.threads:
        t.join()
    try:
        dec = bg.decrease.result()
    except BaseException as exc:
        dec = _failed(DECREASE, exc)
    if dec.status == FALSIFIED:  # the same report whether or not L(R) finished first
        return [_SKIPPED, dec]
    try:
        lip = bg.lip.result()
    except BaseException as exc:
        lip = _failed(LIPSCHITZ, exc)
    return [lip, dec]


def falsified(bg: _Background) -> bool:
    """Whether a premise of :func:`start` has already ended FALSIFIED (certify then stops at
    once: there is no guarantee either way)."""
    for fut in (bg.decrease, bg.lip):
        if fut.done() and fut.exception() is None and fut.result().status == FALSIFIED:
            return True
    return False


def conclude(bg: _Background | None) -> tuple[tuple, str]:
    """``(premise verdicts, guarantee)`` of :func:`start`'s jobs; ``((), "conditional")``
    when the premises were not checked (``bg`` None)."""
    if bg is None:
        return (), "conditional"
    verdicts = tuple(finish(bg))
    return verdicts, guarantee(verdicts)


def guarantee(premises) -> str:
    """``"certified"`` (every premise VERIFIED), ``"none"`` (one FALSIFIED) or
    ``"conditional"`` (none FALSIFIED, one UNKNOWN)."""
    status = worst(p.status for p in premises) if premises else UNKNOWN
    return {VERIFIED: "certified", FALSIFIED: "none", UNKNOWN: "conditional"}[status]


def premise_summary(premises) -> list[dict]:
    """``[{"name", "verdict", "evidence"}]`` for the JSON output."""
    return [{"name": p.check, "verdict": p.status, "evidence": p.to_dict()["evidence"]}
            for p in premises]
