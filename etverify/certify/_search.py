"""A certified lower bound on every inter-event time of every trajectory from a region.

Given a region of initial states (a box of ``x(0)`` and a range of reference phases) and a
horizon, :func:`certify` returns ``T_certified`` with this guarantee: for every trajectory of
the event-triggered loop (eqn:xt_trig, eqn:trig_con, Remark rem:Li) that starts in the region,
every inter-event time ``t_{i+1} - t_i`` with ``t_i`` in ``[0, horizon]`` is at least
``T_certified`` (for an input with jumps, (A5), jump instants included; see below). The method
(docs/certify.md):

1. **Where events can happen.** Along any trajectory ``V(xt(t)) <= max(V(xt(0)), alpha2(r))``
   (Lemma lem:bounded: ``V`` decreases while ``||xt|| >= r`` by eqn:Vdot_neg, and stays below
   ``alpha2(r)`` inside the ball), events need ``||xt|| >= r``, and the reference is at its own
   state at time ``phi + t``. So every event state ``xi(t_i)`` lies in
   ``E = {V(xt) <= V_bar, ||xt|| >= r} x {reference states at times in [phi_lo, phi_hi + horizon]}``
   with ``V_bar`` a certified upper bound over the initial region. ``L_i <= L_0`` (both
   policies) and ``L_0 = L(||xt(t_0)||)`` with ``||xt(t_0)||`` in ``[r, R0_max]``; with the
   adaptive policy also ``L_i <= L(||xt(t_i)||)``. So ``L_i`` is bounded on each box of ``E``.
2. **No event for a while after one.** For a box ``B`` of event states, the flow with the
   control held at ``gamma(xi(t_i))`` (``xi(t_i)`` in ``B``) is enclosed over ``[0, T]`` by an
   interval Picard iteration (a box ``Z`` with ``B + [0, T] F(Z) subset Z`` contains every
   solution). Then ``|e_j(tau)| <= tau sup_Z |xi_j'|`` (mean value theorem; plus ``k J_v`` on
   the input's components for the at most ``k = floor(T / T_v) + 1`` jumps in the window, and
   none where the window's reference times meet no sampled switch) and
   ``||xt(tau)||`` lies in the norm range of ``Z``. If ``sup L^T |e| < inf sigma alpha3 / beta``
   over that range (or ``||xt|| < r`` throughout), the trigger cannot hold in ``(0, T]``: the
   next event is at least ``T`` later. The largest such ``T`` is found by bisection.
3. **Branch and bound.** ``E`` is covered by boxes (tracking error x reference-phase cells);
   the boxes with the smallest ``T`` are split until the budget is spent or the smallest ``T``
   is within ``rtol`` of the bound at the centre points (what no finer split can beat).
   ``T_certified`` is the minimum over the boxes.

Premises (checked here, :mod:`etverify.certify._premises`): the claimed ``L(R)`` satisfies
eqn:lip_gamma on ``S(R)`` for ``R`` in ``[r, R0_max]``, and ``V`` does not increase where
``||xt|| >= r`` (implied by (A1), eqn:Vdot_neg); step 1 rests on both. The result's
``guarantee`` says whether they were proved (``"certified"``), one was refuted (``"none"``) or
neither (``"conditional"``).

For an input with jumps, a jump adds at most ``J_v`` to ``|e_v|``, which the check includes, so
the bound also covers events fired at a jump instant, provided ``T_certified < T_v``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from etverify._chunked import run_chunked
from etverify._config import require_x64
from etverify.bounds import (
    Interval,
    ReferenceSet,
    mode_hull,
    natural_inclusion,
    reference_rates,
    reference_state_cells,
    switch_brackets,
)
from etverify.bounds import interval as iv
from etverify.certify import _disturbance, _measured, _premises
from etverify.certify._box import (
    T_MAX,
    BoxParams,
    MeasuredParams,
    _kernels,
    box_bound_kernel,
    threshold_ceiling,
    threshold_table,
)
from etverify.certify._region import _CHUNK, CertifyResult, Region
from etverify.errors import InputError
from etverify.loop import L_POLICIES
from etverify.problem import (
    check_beta,
    check_finite_at_reference,
    check_lyapunov_sandwich,
    check_reference_box,
)

# ================================================================ step 3: branch and bound


def _cell_edges(lo: float, hi: float, cells: int) -> np.ndarray:
    """Edges of ``cells`` equal cells of ``[lo, hi]``; one degenerate cell if ``lo == hi``."""
    return np.array([lo, lo]) if hi == lo else np.linspace(lo, hi, cells + 1)


def grid_boxes(lo: np.ndarray, hi: np.ndarray, counts) -> tuple[np.ndarray, np.ndarray]:
    """The boxes of a regular grid over ``[lo, hi]`` with ``counts[j]`` cells along axis ``j``."""
    edges = [np.linspace(a, b, k + 1) for a, b, k in zip(lo, hi, counts)]
    idx = np.stack(np.meshgrid(*[np.arange(k) for k in counts], indexing="ij"), -1)
    idx = idx.reshape(-1, len(counts))
    blo = np.stack([edges[j][idx[:, j]] for j in range(len(counts))], -1)
    bhi = np.stack([edges[j][idx[:, j] + 1] for j in range(len(counts))], -1)
    return blo, bhi


def _event_domain(problem, reference, V_bar: float, per_axis: int, pad=None):
    """Boxes covering ``{V(xt) <= V_bar, ||xt|| >= r}`` (inside the ball
    ``||xt|| <= alpha1^{-1}(V_bar)``); boxes that provably miss it are dropped (``pad``:
    :func:`_keep_fn`'s)."""
    n = problem.n
    rho = sublevel_radius(problem, V_bar)
    lo, hi = grid_boxes(-rho * np.ones(n), rho * np.ones(n), [per_axis] * n)
    keep = _keep_fn(problem, reference, V_bar, pad)(lo, hi)
    return lo[keep], hi[keep], rho


def sublevel_radius(problem, V_bar: float) -> float:
    """A radius of a ball holding ``{V(xt) <= V_bar}``: ``alpha1^{-1}(V_bar)``, rounded up."""
    rho = float(natural_inclusion(problem.lyapunov.alpha1_inv)(Interval(V_bar, V_bar)).upper)
    return iv.up(rho * (1 + 1e-12))


def _chunked(fn: Callable, chunk: int = 4096) -> Callable:
    """``fn`` (one output) over batches of any length in fixed-size padded chunks
    (:func:`etverify._chunked.run_chunked`), so that a jitted ``fn`` compiles once."""

    def call(*arrays):
        out = run_chunked(lambda *a: (fn(*a),), [np.asarray(x) for x in arrays], chunk)
        return np.zeros(0) if out is None else out[0]

    return call


FIRST_COVER_MAX = 65536  # boxes in the first cover (the spring's: 456 x 66 = 30096)


def default_per_axis(n: int) -> int:
    """Grid points per tracking-error axis of the first cover: about a thousand boxes, not
    ``32^n``."""
    return 32 if n <= 2 else max(4, int(round(1024 ** (1.0 / n))))


def first_cover(problem, reference, V_bar: float, th_lo: float, th_hi: float,
                per_axis: int | None = None, theta_cell: float = 0.25,
                max_boxes: int = FIRST_COVER_MAX, pad=None):
    """Certify's first boxes of the event-state set ``E``: the tracking-error grid
    (:func:`_event_domain`, ``per_axis`` default: 32 for ``n <= 2``, else
    ``max(4, round(1024^(1/n)))``, about a thousand boxes), refined near the r-ball, times
    reference-time cells of about ``theta_cell`` over ``[th_lo, th_hi]``, fewer (wider) cells
    where that would make more than ``max_boxes`` boxes (the branch and bound splits the
    reference time where it matters). Returns ``((xt_lo, xt_hi, th_lo, th_hi), rho)``,
    ``rho`` the radius of the grid. ``pad`` (measurement noise): :func:`_keep_fn`'s."""
    per_axis = default_per_axis(problem.n) if per_axis is None else per_axis
    xlo, xhi, rho = _event_domain(problem, reference, V_bar, per_axis, pad)
    xlo, xhi = _refine_near_ball(problem, reference, xlo, xhi, V_bar, pad=pad)
    cells = max(1, int(math.ceil((th_hi - th_lo) / theta_cell)))
    # Near the r-ball a 4-state set needs tens of thousands of tracking-error boxes
    # (flexible_joint: 33680); times 66 cells that would be 2.2M boxes.
    cells = max(1, min(cells, max_boxes // max(1, len(xlo))))
    edges = _cell_edges(th_lo, th_hi, cells)
    k = len(edges) - 1
    boxes = (np.repeat(xlo, k, axis=0), np.repeat(xhi, k, axis=0),
             np.tile(edges[:-1], len(xlo)), np.tile(edges[1:], len(xlo)))
    return boxes, rho


def _keep_fn(problem, reference, V_bar: float, pad=None) -> Callable:
    """``(lo, hi) -> mask`` of the boxes that may meet ``{V <= V_bar, ||xt|| >= r}``; with
    ``pad`` (measurement noise ``|n_j| <= pad_j``: an event needs ``||xt + n|| >= r``) of the
    boxes widened by it (a superset of what is kept unwidened)."""
    keep = _kernels(problem, reference).keep
    vb = jnp.float64(V_bar)
    if pad is not None:
        pad = np.asarray(pad, np.float64)
        return lambda lo, hi: _chunked(lambda a, b: keep(a, b, vb))(
            np.asarray(lo) - pad, np.asarray(hi) + pad).astype(bool)
    return lambda lo, hi: _chunked(lambda a, b: keep(a, b, vb))(lo, hi).astype(bool)


def _halves(lo: np.ndarray, hi: np.ndarray, axis: int):
    """The two halves of each box (rows of ``lo``, ``hi``) along ``axis``."""
    mid = 0.5 * (lo[:, axis] + hi[:, axis])
    hi_a, lo_b = hi.copy(), lo.copy()
    hi_a[:, axis] = mid
    lo_b[:, axis] = mid
    return (lo, hi_a), (lo_b, hi)


def _refine_near_ball(problem, reference, lo: np.ndarray, hi: np.ndarray, V_bar: float,
                      max_levels: int = 40, pad=None):
    """Split boxes whose norm range is wide relative to their distance from the origin
    (``s_hi > 2 max(s_lo, r)``) into ``2^n`` until none is: near the r-ball the threshold is
    small, and a box reaching from ``r`` to far out would certify almost nothing."""
    n, r = problem.n, float(problem.r)
    keep = _keep_fn(problem, reference, V_bar, pad)
    done_lo, done_hi = [], []
    for _ in range(max_levels):
        s_lo = np.sqrt(np.sum(np.where((lo <= 0) & (hi >= 0), 0.0,
                                       np.minimum(lo * lo, hi * hi)), 1))
        s_hi = np.sqrt(np.sum(np.maximum(lo * lo, hi * hi), 1))
        wide = (s_hi > 2.0 * np.maximum(s_lo, r)) & (np.max(hi - lo, 1) > 0.25 * r)
        done_lo.append(lo[~wide])
        done_hi.append(hi[~wide])
        lo, hi = lo[wide], hi[wide]
        if len(lo) == 0:
            break
        for axis in range(n):
            (a, b), (c, d) = _halves(lo, hi, axis)
            lo, hi = np.concatenate([a, c]), np.concatenate([b, d])
        alive = keep(lo, hi)
        lo, hi = lo[alive], hi[alive]
    done_lo.append(lo)
    done_hi.append(hi)
    return np.concatenate(done_lo), np.concatenate(done_hi)


def _checked(problem, reference, region: Region, policy: str):
    """``(reference, region)``: the reference by name or as given, the region validated;
    float64 on; :class:`InputError` for an unknown ``L`` policy or a bad region."""
    require_x64()
    if policy not in L_POLICIES:
        raise InputError("L", f"one of {list(L_POLICIES)}", policy)
    if isinstance(reference, str):
        reference = problem.reference(reference)
    return reference, region.validated(problem.n)


def event_set_data(problem, reference, region: Region):
    """``(kernels, mode hull, reference rate bound M, V_bar, R0_max, L0_cap)`` of step 1 for
    a validated region: the modes over ``[phi_lo, phi_hi + horizon]``, the sublevel bound and
    the largest ``||xt(t_0)||`` (:func:`initial_set_bounds`), ``L_0 <= L([r, R0_max])``."""
    # (A3) before anything is built on it: a reference leaving its box is bad input
    check_reference_box(problem, reference, region.phase_lo, region.phase_hi + region.horizon)
    check_finite_at_reference(problem, reference, region.phase_lo,
                              region.phase_hi + region.horizon)
    kernels = _kernels(problem, reference)
    mode_I = mode_hull(reference, region.phase_lo, region.phase_hi + region.horizon)
    rate = reference_rates(problem, reference)
    V_bar, R0_max = initial_set_bounds(problem, reference, region, rate)
    # the ball alpha1^{-1}(V_bar) that the cover fills is only as good as the alphas
    radius = max(R0_max, sublevel_radius(problem, V_bar))
    check_lyapunov_sandwich(problem, radius)
    # beta: the decrease premise's D_sigma and the threshold rest on it (eqn:beta)
    check_beta(problem, reference, radius)
    L0_cap = np.asarray(kernels.model.lipschitz(Interval(float(problem.r), R0_max)).upper,
                        np.float64)
    return kernels, mode_I, rate, V_bar, R0_max, L0_cap


def _switches(reference, region: Region):
    """The input's switch brackets over the reference times an inter-event window of a
    region's event can reach: ``[phi_lo, phi_hi + horizon + T_MAX]`` (None without jumps)."""
    return switch_brackets(reference, region.phase_lo,
                           region.phase_hi + region.horizon + T_MAX)


def _box_params(problem, mode_I, rate, L0_cap, rho: float, ceiling=None,
                L_floor=None, switches=None, dist=None, meas=None) -> BoxParams:
    """Step 2's runtime data from step 1's (:func:`event_set_data`): the threshold table up
    to ``4 rho`` (``rho``: :func:`sublevel_radius`), PETC's ``ceiling`` and ``L_floor``;
    ``dist``: an additive disturbance's ``|E| w_max`` on ``xt'`` (None: the nominal loop)."""
    params = BoxParams(jnp.asarray(L0_cap), mode_I.lower, mode_I.upper, jnp.asarray(rate),
                       threshold_table(problem, 4.0 * rho), ceiling, L_floor, switches)
    if dist is not None:
        params = params._replace(dist=jnp.asarray(dist, jnp.float64))
    if meas is not None:
        params = params._replace(meas=meas)
    return params


class EventStates(NamedTuple):
    """Step 1 for a region (see the module docstring): the exosystem's modes ``mode`` over the
    reference times ``[theta_lo, theta_hi] = [phi_lo, phi_hi + horizon]``, the reference rate
    bound ``rate`` (``M``), ``V_bar``, ``R0_max``, the cap ``L0_cap`` of ``L_0``, the radius
    ``rho`` of a ball holding ``{V(xt) <= V_bar}`` and the input's switch brackets (None
    without jumps)."""

    mode: Interval
    rate: np.ndarray
    V_bar: float
    R0_max: float
    L0_cap: np.ndarray
    rho: float
    theta_lo: float
    theta_hi: float
    switches: tuple | None


def event_states(problem, reference, region: Region) -> EventStates:
    """The :class:`EventStates` of ``region`` as :func:`certify` computes them (the region
    validated, (A3) and the Lyapunov data checked first: :class:`InputError`)."""
    reference, region = _checked(problem, reference, region, "adaptive")
    _, mode_I, rate, V_bar, R0_max, L0_cap = event_set_data(problem, reference, region)
    return EventStates(mode_I, rate, V_bar, R0_max, L0_cap, sublevel_radius(problem, V_bar),
                       region.phase_lo, region.phase_hi + region.horizon,
                       _switches(reference, region))


def box_params(problem, states: EventStates) -> BoxParams:
    """The static rule's runtime data of the per-box bound (:func:`box_bound_kernel`) over
    the event states ``states``."""
    return _box_params(problem, states.mode, states.rate, states.L0_cap, states.rho,
                       switches=states.switches)


def event_state_filter(problem, reference, V_bar: float) -> Callable:
    """``(xt_lo, xt_hi) -> mask`` of the boxes that may meet ``{V <= V_bar, ||xt|| >= r}``."""
    return _keep_fn(problem, reference, V_bar)


def point_bounds(problem, reference, region: Region, xt, theta, *,
                 policy: str = "adaptive", sigma_check: float | None = None,
                 disturbance=None, noise=None, delay=None) -> np.ndarray:
    """Step 2's bound at single event states: for each tracking error ``xt[k]`` and reference
    time ``theta[k]``, the ``T`` that certify's check proves for the point box, with the
    ``L_i`` bound of the region (as :func:`certify` bounds it: ``L_0 <= L(R0_max)``, and
    ``L(||xt||)`` for the adaptive policy).

    No refinement of certify's boxes certifies more than the minimum of this over the
    event-state set they cover (its ``T_centres``). Evaluated at the states that simulated
    trajectories reach, it tells how much of a certificate's slack lies in the set of event
    states rather than in the per-box check (benchmarks/certify_slack.py). A point outside the
    event-state set gets a number too (the check does not test membership). With
    ``sigma_check``: PETC's period bound at single sample states, as certify's. With
    ``disturbance`` (``w_max``): the bound under that additive disturbance, as certify's;
    ``noise``, ``delay``: under measurement noise and a transmission delay, as certify's (the
    points are true event states)."""
    reference, region = _checked(problem, reference, region, policy)
    _check_sigma_check(problem, sigma_check)
    noise, delay = _checked_perturbation(problem, sigma_check, disturbance, noise, delay)
    xt = np.asarray(xt, np.float64).reshape(-1, problem.n)
    theta = np.asarray(theta, np.float64).reshape(-1)
    if len(theta) != len(xt):
        raise InputError("theta", f"one reference time per state ({len(xt)})", len(theta))
    kernels, mode_I, rate, V_bar, R0_max, L0_cap = event_set_data(problem, reference, region)
    dd, md, V_bar, L0_cap = _perturbed_event_set(problem, kernels, V_bar, R0_max, L0_cap,
                                                 policy, disturbance, noise, delay)
    dist = None if dd is None else dd.d
    rho = sublevel_radius(problem, V_bar)
    ceiling, L_floor = _petc_data(problem, kernels, sigma_check, rho, R0_max)
    params = _box_params(problem, mode_I, rate, L0_cap, rho, ceiling, L_floor,
                         switches=_switches(reference, region), dist=dist,
                         meas=None if md is None else _measured_params(problem, reference,
                                                                        md, rho))
    box_T = box_bound_kernel(problem, reference, policy,
                   None if sigma_check is None else float(sigma_check))
    return _chunked(lambda *a: box_T(*a, params), _CHUNK)(xt, xt, theta, theta)  # no known T


def _checked_perturbation(problem, sigma_check, disturbance, noise, delay):
    """``(noise, delay)`` validated (:func:`etverify.certify._measured.checked_noise`,
    ``checked_delay``); :class:`InputError` for a perturbation with a PETC check."""
    if disturbance is not None and sigma_check is not None:
        raise InputError("disturbance", "the static rule (a PETC period is not certified "
                         "under a disturbance)", "sigma_check")
    noise = _measured.checked_noise(problem, noise)
    delay = _measured.checked_delay(delay)
    if (noise is not None or delay > 0) and sigma_check is not None:
        raise InputError("noise" if noise is not None else "delay", "the static rule (a PETC "
                         "period is not certified under noise or a delay)", "sigma_check")
    return noise, delay


def _perturbed_event_set(problem, kernels, V_bar: float, R0_max: float, L0_cap, policy: str,
                         disturbance, noise, delay):
    """``(dd, md, V_bar, L0_cap)``: the disturbance's and the noise/delay's data (None where
    absent) and the event set's ``V_bar`` and ``L_0``'s cap under them, from the nominal
    ``V_bar`` (:func:`event_set_data`)."""
    dd = md = None
    V_bar_nominal = V_bar
    if disturbance is not None:
        dd = _disturbance.disturbance_data(problem, disturbance, V_bar)
        V_bar = max(V_bar, dd.alpha2_R_w)
    if noise is not None or delay > 0:
        md = _measured.measured_data(problem, kernels.model, noise, delay, V_bar_nominal,
                                     R0_max, c_E=0.0 if dd is None else dd.c_E, policy=policy)
        V_bar, L0_cap = max(V_bar, md.alpha2_R_n), md.L0_cap
    return dd, md, V_bar, L0_cap


def _check_sigma_check(problem, sigma_check: float | None) -> None:
    if sigma_check is not None and not 0.0 < float(sigma_check) < float(problem.sigma):
        raise InputError("sigma-check", f"a number in the open interval (0, sigma = "
                         f"{float(problem.sigma):g}) (a stricter check at the samples)",
                         sigma_check)


def _petc_data(problem, kernels, sigma_check: float | None, rho: float, R0_max: float):
    """PETC's ``(ceiling, L_floor)`` for the box kernel (None, None for the static rule): the
    table of ``sigma_check alpha3 / beta`` upper bounds over ``[r, 4 rho]`` and the lower end
    of ``L`` over ``[r, max(rho, R0_max)]``, a relative 1e-9 below (every ``L_i`` is a
    componentwise minimum of nearest-rounded ``L(||xt(t_k)||)``, ``||xt(t_k)||`` in that range;
    ``L(r)`` for a non-decreasing ``L``)."""
    if sigma_check is None:
        return None, None
    ceiling = threshold_ceiling(problem, float(sigma_check), 4.0 * rho)
    r = float(problem.r)
    span = Interval(r, max(r, float(rho), float(R0_max)))
    L_floor = jnp.asarray(np.asarray(kernels.model.lipschitz(span).lower) * (1.0 - 1e-9))
    return ceiling, L_floor


def certify(problem, reference, region: Region, *, policy: str = "adaptive",
            budget_s: float = 300.0, max_rounds: int = 200, rtol: float = 0.02,
            split_batch: int = 2048, per_axis: int | None = None, theta_cell: float = 0.25,
            progress: Callable[[str], None] | None = None,
            check_premises: bool = True, sigma_check: float | None = None,
            disturbance=None, noise=None, delay=None) -> CertifyResult:
    """Certified lower bound on the inter-event times of all trajectories from ``region``.

    **Arguments:** ``policy``: the ``L`` update, ``"adaptive"`` (Remark rem:Li) or
    ``"constant"`` (``L_i = L_0``); ``budget_s``: wall-time budget of the branch and bound
    and of the premise checks beside it (none starts a new round after it);
    ``rtol``: stop when the certified bound is within ``rtol`` of the bound at box centres;
    ``split_batch``: about ``split_batch / (n + 1)`` boxes split per round (rounded up so
    that a round's halves and centres fill whole compiled chunks); ``per_axis``,
    ``theta_cell``: the first grid (``per_axis`` default: 32 for ``n <= 2``, else
    ``max(4, round(1024^(1/n)))``, so that the first grid has about a thousand
    tracking-error boxes and not ``32^n``);
    ``check_premises``: check the claimed ``L(R)`` over ``[r, R0_max]`` and the decrease of
    ``V`` over the boxes of event states (:mod:`etverify.certify._premises`); the result's
    ``guarantee`` is ``"certified"`` only when both are VERIFIED, ``"none"`` when one is
    FALSIFIED, else ``"conditional"`` (also when they are not checked).

    ``sigma_check`` (in ``(0, sigma)``): certify a PETC period instead (docs/certify.md,
    "PETC"): ``T_certified`` is then a period ``h`` such that PETC checking eqn:trig_con with
    ``sigma_check`` at ``t = k h`` keeps eqn:Vdot_neg (with ``sigma``) over every sample
    interval that starts at an event-state box, fired or not; ``guarantee`` is at best
    ``"conditional"`` (``notes``: an interval in which the trajectory leaves the r-ball is
    not covered).

    ``disturbance`` (``w_max``, one bound per component of ``w``): certify the loop under an
    additive disturbance ``x' = f(x, u) + E w``, ``|w_j| <= w_max,j``, any signal within the
    bound (:mod:`etverify.certify._disturbance`; docs/certify.md, "Under an additive
    disturbance"): the event states lie in ``V <= V_bar_w = max(sup V(xt(0)), alpha2(R_w))``,
    the held-control flow is enclosed with ``E [-w_max, w_max]`` added, first-order bound of
    ``e`` only. Quadratic Lyapunov data, the static rule only. The ISS decrease premise is
    assumed (``guarantee`` at best ``"conditional"``); the result's ``disturbance`` holds
    ``w_max``, ``c_E``, ``R_w``, ``V_bar_w``.

    ``noise`` (a :class:`~etverify.certify.NoiseBound`, or the bounds ``n_max`` alone: any
    signal within them) and ``delay`` (``Delta_max``, seconds): certify the loop whose
    trigger and controller see ``xt + n`` and whose update lands ``Delta`` in ``[0,
    Delta_max]`` after the event (:mod:`etverify.certify._measured`; docs/certify.md, "Under
    measurement noise and a delay"). The static rule only; the perturbed premises are
    assumed (``guarantee`` at best ``"conditional"``; ``"none"`` with a delay where the bound
    is not above ``Delta_max``); the result's ``perturbation`` holds their data.

    **Returns:** a :class:`CertifyResult`. Raises :class:`InputError` for a bad region.
    """
    reference, region = _checked(problem, reference, region, policy)
    _check_sigma_check(problem, sigma_check)
    noise, delay = _checked_perturbation(problem, sigma_check, disturbance, noise, delay)
    t_start = time.perf_counter()
    say = progress or (lambda _msg: None)
    n = problem.n
    kernels, mode_I, rate, V_bar, R0_max, L0_cap = event_set_data(problem, reference, region)
    V_bar_nominal = V_bar
    dd, md, V_bar, L0_cap = _perturbed_event_set(problem, kernels, V_bar, R0_max, L0_cap,
                                                 policy, disturbance, noise, delay)
    if dd is not None:
        say(f"additive disturbance |w| <= {dd.w_max.tolist()}: c_E = {dd.c_E:.6g}, "
            f"R_w = {dd.R_w:.6g}, V_bar_w = {max(V_bar_nominal, dd.alpha2_R_w):.6g}")
    if noise is not None:
        say(f"measurement noise |n| <= {noise.bound.tolist()}: K = {md.K:.6g}, "
            f"R_n = {md.R_n:.6g}, V_bar = {V_bar:.6g}")
    if V_bar > V_bar_nominal:  # a larger sublevel set: the alphas and beta over it
        radius = max(R0_max, sublevel_radius(problem, V_bar))
        check_lyapunov_sandwich(problem, radius)
        check_beta(problem, reference, radius)
    th_lo, th_hi = region.phase_lo, region.phase_hi + region.horizon
    say(f"event states: V(xt) <= {V_bar:.6g}, ||xt(t_0)|| <= {R0_max:.6g}")
    # the premises over the same W as the event states: the reference at its own times
    w_set = ReferenceSet("trajectory", phases=(region.phase_lo, region.phase_hi),
                         horizon=region.horizon)
    per_axis = default_per_axis(n) if per_axis is None else per_axis
    pad = None if noise is None else noise.bound
    (X_lo, X_hi, T_lo, T_hi), rho = first_cover(problem, reference, V_bar, th_lo, th_hi,
                                                per_axis, theta_cell, pad=pad)
    # the premises share the budget: neither starts a new round after it
    premise_jobs = _premises.start(problem, reference, (X_lo, X_hi, T_lo, T_hi), V_bar,
                                   max(R0_max + (0.0 if md is None else md.nu),
                                       0.0 if dd is None else dd.R_w), rate,
                                   mode_I, reference_set=w_set,
                                   deadline=t_start + budget_s) \
        if check_premises and len(X_lo) else None
    ceiling, L_floor = _petc_data(problem, kernels, sigma_check, rho, R0_max)
    params = _box_params(problem, mode_I, rate, L0_cap, rho, ceiling, L_floor,
                         _switches(reference, region), None if dd is None else dd.d,
                         None if md is None else _measured_params(problem, reference, md, rho))
    keep = _keep_fn(problem, reference, V_bar, pad)
    box_T = box_bound_kernel(problem, reference, policy,
                   None if sigma_check is None else float(sigma_check))
    evaluate = _chunked(lambda xl, xh, tl, th, known: box_T(xl, xh, tl, th, params, known),
                        _CHUNK)

    def centre_T(a, b, c, d, known):
        m = 0.5 * (a + b)
        t = 0.5 * (c + d)
        return evaluate(m, m, t, t, known)

    if len(X_lo) == 0:  # cannot happen for V_bar >= alpha2(r); kept for odd user data
        raise InputError("region", "a region whose event-state set is not empty",
                         "no box of {V(xt) <= V_bar, ||xt|| >= r}")
    Ts = evaluate(X_lo, X_hi, T_lo, T_hi, np.zeros(len(X_lo)))
    scale = np.concatenate([np.full(n, 2 * rho / per_axis), [theta_cell]])
    # a box's certified T holds at its centre: the centre's bisection starts there
    worst = np.argsort(Ts)[:split_batch]
    upper = float(np.min(centre_T(X_lo[worst], X_hi[worst], T_lo[worst], T_hi[worst],
                                  Ts[worst])))
    rounds, converged, stopped_by = 0, False, "converged"
    dims = n + 1
    # Boxes split per round: about split_batch / dims, rounded up so that a round's one call
    # (2 dims halves per box, and the centres of the previous round's 2 new boxes per box)
    # fills whole compiled chunks.
    per_box = 2 * dims + 2
    k_round = max(1, split_batch // dims)
    k_round = max(k_round, -(-k_round * per_box // _CHUNK) * _CHUNK // per_box)
    pending = None  # the previous round's new boxes, their centres not yet bounded
    while True:
        best = float(Ts.min())
        if best >= upper * (1.0 - rtol):  # the pending centres can only lower ``upper``
            converged = True
            break
        if premise_jobs is not None and _premises.falsified(premise_jobs):
            stopped_by = "premise FALSIFIED"  # no guarantee either way: stop at once
            break
        if rounds >= max_rounds:
            stopped_by = "round cap"
            break
        if time.perf_counter() - t_start > budget_s:
            stopped_by = "budget"
            break
        rounds += 1
        k = min(k_round, len(Ts))
        pick = np.argpartition(Ts, k - 1)[:k]
        rest = np.ones(len(Ts), bool)
        rest[pick] = False
        # Try a split along every axis (tracking error and reference time) and keep the one
        # whose worse half certifies most: cheaper overall than always halving the widest.
        lo = np.concatenate([X_lo[pick], T_lo[pick, None]], 1)
        hi = np.concatenate([X_hi[pick], T_hi[pick, None]], 1)
        kids_lo, kids_hi = [], []
        for axis in range(dims):
            for half in _halves(lo, hi, axis):
                kids_lo.append(half[0])
                kids_hi.append(half[1])
        kl = np.concatenate(kids_lo)  # (2 dims k, dims): axis-major, then half, then box
        kh = np.concatenate(kids_hi)
        alive = keep(kl[:, :n], kh[:, :n])
        Tk = np.full(len(kl), np.inf)
        # a half's T starts at its parent's: the parent's certificate covers the half
        parent_T = np.tile(Ts[pick], 2 * dims)
        a_lo, a_hi, a_T = kl[alive], kh[alive], parent_T[alive]
        if pending is not None:  # the centres of the previous round's boxes, in the same call
            p_lo, p_hi, p_T = pending
            mid = 0.5 * (p_lo + p_hi)
            a_lo, a_hi = np.concatenate([a_lo, mid]), np.concatenate([a_hi, mid])
            a_T = np.concatenate([a_T, p_T])
        out = evaluate(a_lo[:, :n], a_hi[:, :n], a_lo[:, n], a_hi[:, n], a_T) \
            if len(a_T) else np.zeros(0)
        n_alive = int(alive.sum())
        Tk[alive] = out[:n_alive]
        if len(out) > n_alive:
            upper = min(upper, float(out[n_alive:].min()))
        Tk = Tk.reshape(dims, 2, k)
        score = Tk.min(1)  # (dims, k): the worse half of each split
        widths = ((hi - lo) / scale[None, :]).T  # tie-break: the widest axis
        score_tb = np.where(score >= score.max(0, keepdims=True) * (1 - 1e-9), widths, -1.0)
        axis = np.argmax(score_tb, 0)
        sel = (axis[None, :] * 2 + np.arange(2)[:, None]) * k + np.arange(k)[None, :]
        sel = sel.reshape(-1)
        sel = sel[alive[sel]]
        new_lo, new_hi, Tn = kl[sel], kh[sel], Tk.reshape(-1)[sel]
        pending = (new_lo, new_hi, Tn)
        X_lo = np.concatenate([X_lo[rest], new_lo[:, :n]])
        X_hi = np.concatenate([X_hi[rest], new_hi[:, :n]])
        T_lo = np.concatenate([T_lo[rest], new_lo[:, n]])
        T_hi = np.concatenate([T_hi[rest], new_hi[:, n]])
        Ts = np.concatenate([Ts[rest], Tn])
        if len(Ts) == 0:
            stopped_by = "no boxes"
            break
        say(f"round {rounds}: {len(Ts)} boxes, certified {float(Ts.min()):.6g} s, "
            f"centre bound {upper:.6g} s")
    if pending is not None and len(pending[2]):  # every new box's centre is in T_centres
        p_lo, p_hi, p_T = pending
        upper = min(upper, float(centre_T(p_lo[:, :n], p_hi[:, :n], p_lo[:, n], p_hi[:, n],
                                          p_T).min()))
    if not converged and len(Ts) and float(Ts.min()) >= upper * (1.0 - rtol):
        converged, stopped_by = True, "converged"
    if check_premises:
        say("checking the premises: L(R) over [r, R0_max], the decrease of V")
    premise_verdicts, guarantee = _premises.conclude(premise_jobs)
    i = int(np.argmin(Ts))
    notes = []
    covers = (f"every inter-event time t_(i+1) - t_i with t_i in [0, {region.horizon:g}] s of "
              f"every trajectory from the region, L_i {policy}")
    if sigma_check is not None:
        covers = (f"PETC with eqn:trig_con checked with sigma_check = {float(sigma_check):g} at "
                  f"t = k h, any h <= T_certified: over every sample interval [k h, (k + 1) h] "
                  f"with k h in [0, {region.horizon:g}] s that starts with ||xt(k h)|| >= r and "
                  f"V(xt(k h)) <= V_bar, eqn:Vdot_neg holds with sigma (Vdot <= -(1 - sigma) "
                  f"alpha3) wherever ||xt|| >= r, L_i {policy}")
        notes.append(PETC_GAP)
        if guarantee == "certified":
            guarantee = "conditional"
    if reference.has_jumps:
        covers += (f"; events at jumps of v included (a jump adds at most J_v = "
                   f"{reference.jump_size:g} to |e_v|; jumps >= T_v = {reference.dwell_time:.4g} "
                   f"s apart)")
    if reference.has_jumps and float(Ts[i]) == 0.0:
        jump_note = _jump_fires_note(problem, reference, L0_cap, X_lo[i], X_hi[i],
                                     sigma_check)
        if jump_note:
            notes.append(jump_note)
    premises = ("the claimed L(R) satisfies eqn:lip_gamma on S(R) for R <= R0_max "
                "(etverify bounds checks it)",
                "V, alpha1..alpha3, beta satisfy (A1) and eqn:beta for the continuous loop",
                "so V decreases wherever ||xt|| >= r (eqn:Vdot_neg): event states have "
                "V(xt) <= V_bar")
    box = {"xt_lo": X_lo[i].tolist(), "xt_hi": X_hi[i].tolist(),
           "reference_time_lo": float(T_lo[i]), "reference_time_hi": float(T_hi[i])}
    extra = {}
    if dd is not None:
        covers, premises, notes, premise_verdicts, guarantee = _disturbance.disturbed_terms(
            dd, V_bar, covers, premises, notes, premise_verdicts, guarantee)
        # Lemma lem:bounded with R_w in place of r: once ||xt|| <= R_w, V <= alpha2(R_w)
        extra["disturbance"] = {**dd.to_dict(V_bar),
                                "ultimate_bound": sublevel_radius(problem, dd.alpha2_R_w)}
    if md is not None:
        covers, premises, notes, premise_verdicts, guarantee = _measured.measured_terms(
            md, V_bar, float(Ts[i]), covers, premises, notes, premise_verdicts, guarantee)
        extra["perturbation"] = md.to_dict(V_bar)
        if md.noise is not None:  # as above, with R_n (the disturbance's gain included)
            extra["perturbation"]["ultimate_bound"] = sublevel_radius(problem, md.alpha2_R_n)
    return CertifyResult(
        T_certified=float(Ts[i]), T_centres=float(upper), box=box, boxes=int(len(Ts)),
        rounds=rounds, converged=converged, seconds=time.perf_counter() - t_start,
        V_bar=V_bar, R0_max=R0_max, L0_cap=L0_cap, policy=policy, covers=covers,
        premises=premises, notes=tuple(notes), premise_verdicts=premise_verdicts,
        guarantee=guarantee, stopped_by=stopped_by, **extra)


def _measured_params(problem, reference, md, rho: float) -> MeasuredParams:
    """The per-box data of noise and delay (:class:`~etverify.certify._box.MeasuredParams`):
    the threshold's upper bounds up to ``4 rho`` and the jumps' share of the previous error
    where there is a delay."""
    noise = md.noise
    out = MeasuredParams()
    if noise is not None:
        out = out._replace(noise=jnp.asarray(noise.bound, jnp.float64),
                           noise_rate=jnp.float64(noise.rate))
    if md.delay > 0:
        out = out._replace(ceiling=threshold_ceiling(problem, float(problem.sigma), 4.0 * rho),
                           carried_jumps=jnp.float64(_measured.carried_jumps(problem,
                                                                             reference, md)))
    return out


def _jump_fires_note(problem, reference, L0_cap, xt_lo, xt_hi,
                     sigma_check: float | None = None) -> str | None:
    """Why a bound is 0 with jumps, where that is the reason: on the deciding box a single jump
    of ``v`` (``L_v^T J_v``, ``L_v`` capped by ``L_0``) reaches the trigger's threshold
    ``sigma alpha3(s) / beta(s)`` at an end of the box's norm range (events need ``s >= r``),
    so an event at a jump may follow the previous event at once (float evaluation: an
    explanation, not a bound). With ``sigma_check`` (PETC) the room a jump must fit in is
    ``(sigma - sigma_check) alpha3 / beta``, what the check at the sample leaves."""
    xt_lo, xt_hi = np.asarray(xt_lo, np.float64), np.asarray(xt_hi, np.float64)
    nearest = np.where((xt_lo <= 0) & (xt_hi >= 0), 0.0, np.minimum(abs(xt_lo), abs(xt_hi)))
    ends = (max(float(np.linalg.norm(nearest)), float(problem.r)),
            float(np.linalg.norm(np.maximum(abs(xt_lo), abs(xt_hi)))))
    room = 1.0 if sigma_check is None else 1.0 - float(sigma_check) / float(problem.sigma)
    s, threshold = min(((e, room * float(problem.trigger_threshold(e))) for e in ends),
                       key=lambda p: p[1])
    jump = float(np.sum(np.asarray(L0_cap, np.float64)[2 * problem.n:])) * reference.jump_size
    if not jump >= threshold:
        return None
    if sigma_check is not None:
        return (f"period 0: at ||xt|| = {s:.4g} a single jump of v (L_v^T J_v = {jump:.4g}) "
                f"inside a sample interval takes L_i^T |e| from below the checked "
                f"sigma_check alpha3 / beta past sigma alpha3 / beta (the room between them is "
                f"{threshold:.4g} there), so eqn:Vdot_neg may fail before the next sample for "
                f"any period whose intervals can hold a switch; a smaller sigma_check, a "
                f"smaller J_v or reference times without a switch leave room")
    return (f"T = 0: at ||xt|| = {s:.4g} a single jump of v (L_v^T J_v = {jump:.4g}) "
            f"reaches the trigger's threshold sigma alpha3 / beta ({threshold:.4g} there), so "
            f"an event fired at a jump can follow the previous event at once; a smaller jump "
            f"J_v or a larger r (etverify bounds: r_min of Theorem 3) keeps every gap > 0")


# What the PETC period does not cover (docs/certify.md, "PETC").
PETC_GAP = (
    "not covered: a sample interval that starts inside the r-ball (||xt(k h)|| < r) and in "
    "which the trajectory leaves it, and the time before t_0: there e is not bounded by the "
    "rule until the next sample, and after such an interval V may exceed V_bar; the period "
    "covers every trajectory until its first such exit")


def initial_set_bounds(problem, reference, region: Region, rate: np.ndarray,
                       per_axis: int | None = None, phase_cells: int = 256):
    """Certified ``V_bar >= max(sup V(xt(0)), alpha2(r))`` and ``R0_max >= sup max(||xt(0)||, r)``
    over the region (a grid of ``x(0)`` boxes x phase cells, natural inclusions)."""
    n = problem.n
    per_axis = per_axis or max(2, int(round(4096 ** (1.0 / n))))
    counts = [per_axis if region.x0_hi[j] > region.x0_lo[j] else 1 for j in range(n)]
    xlo, xhi = grid_boxes(region.x0_lo, region.x0_hi, counts)
    edges = _cell_edges(region.phase_lo, region.phase_hi, phase_cells)
    rlo, rhi = reference_state_cells(reference, n, rate, jnp.asarray(edges[:-1]),
                                jnp.asarray(edges[1:]))
    sup_over = _kernels(problem, reference).initial_sup
    V0, R0 = (float(a) for a in sup_over(jnp.asarray(xlo), jnp.asarray(xhi), rlo, rhi))
    r = float(problem.r)
    a2r = float(natural_inclusion(problem.lyapunov.alpha2)(Interval(r, r)).upper)
    return max(V0, a2r), max(R0, r)
