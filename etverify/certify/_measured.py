"""Certify under measurement noise and a transmission delay (docs/certify.md, "Under
measurement noise and a delay"; docs/theory.md section 11).

The loop: the trigger and the controller see ``xi_m = [xt + n; xd; v]`` with
``|n_j(t)| <= n_max,j`` (any signal within the bound, or one whose rate is bounded), and the
control computed at an event lands ``Delta`` in ``[0, Delta_max]`` later; the trigger is muted
while an update is in flight (docs/perturbation.md).

- **Per box** (:func:`etverify.certify._box._no_trigger_measured`): the boxes hold the true
  event states; the sample sent and ``L_i`` are of the measured state, the trigger compares
  ``|e| + |n(t_i) - n(t)|`` with the threshold at ``||xt + n||``; with a delay the control in
  force is anywhere in ``hull(gamma(B_m) + [-C, C], 0)`` (the previous control, or none yet).
- **Event set under noise.** Between events, wherever ``||xt_m|| >= r``, eqn:trig_con on the
  measured error and eqn:lip_gamma give ``|f(x, gamma(xi_m(t_i))) - f(x, gamma(xi))| <=
  L^T |xi_m(t_i) - xi| < sigma alpha3(s_m) / beta(s_m) + K`` with ``K = L_top^T n_max``, so
  ``V' <= -alpha3(s) + beta(s) (sigma alpha3(s_m) / beta(s_m) + K) + gamma_w(s)`` with
  ``|s_m - s| <= nu = ||n_max||``. :func:`noise_radius` finds, with interval cells, a radius
  ``R_n >= r + nu`` beyond which the right side is ``<= 0`` (there ``s_m >= r``: the trigger
  is active), so every event state has ``V <= max(sup V(xt(0)), alpha2(R_n))``.
- **Event set under a delay.** While an update is in flight, the control's error is the
  previous event's threshold plus what ``xi`` moved since; with ``1 - sigma`` small no decrease
  of ``V`` follows from that, so the event states are ASSUMED to lie in ``V <= V_bar`` (the
  premise is reported UNKNOWN: the guarantee is conditional on it).
- **No event at an arrival.** The control in force is bounded by ``C`` because every event
  after the first ends a crossing of the threshold (plus a jump). An event can also fire
  where an update lands; that cannot happen when every box's bound exceeds ``Delta_max``
  (then the condition does not hold at the arrival), which :func:`delay_terms` checks.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from etverify.bounds import Interval, natural_inclusion
from etverify.certify._disturbance import _up, decrease_radius
from etverify.errors import InputError


class NoiseBound(NamedTuple):
    """Measurement noise for certify: ``|n_j(t)| <= bound_j`` on the measured plant state,
    and ``|n_j'(t)| <= rate`` where the noise is continuous (inf: any signal within the
    bound, jumps included)."""

    bound: np.ndarray
    rate: float = math.inf


class MeasuredData(NamedTuple):
    """The certified data of noise and delay: the noise (None: none), ``delay`` (``Delta_max``,
    0: none), ``nu`` (``||n_max||`` rounded up), ``K`` (``L_top^T n_max`` rounded up), the
    radius ``R_n`` (``r`` without noise), ``s_top``, ``alpha2(R_n)`` and ``L0_cap`` (``L``
    over ``[r, R0_max + nu]``: the measured ``||xt(t_0)||``)."""

    noise: NoiseBound | None
    delay: float
    nu: float
    K: float
    R_n: float
    s_top: float
    alpha2_R_n: float
    L0_cap: np.ndarray

    def to_dict(self, V_bar: float) -> dict:
        out = {"delay_max": self.delay, "V_bar": V_bar}
        if self.noise is not None:
            out.update({"noise_max": self.noise.bound.tolist(),
                        "noise_rate": (None if math.isinf(self.noise.rate)
                                       else self.noise.rate),
                        "nu": self.nu, "K": self.K, "R_n": self.R_n,
                        "s_checked": [self.R_n, self.s_top]})
        return out


def checked_noise(problem, noise) -> NoiseBound | None:
    """A :class:`NoiseBound` (or ``(bound, rate)``, or a bound alone) validated against the
    problem; None for no noise. :class:`InputError` for a bad bound or rate."""
    if noise is None:
        return None
    if not isinstance(noise, NoiseBound):
        noise = (NoiseBound(*noise) if isinstance(noise, tuple) and len(noise) == 2
                 and np.ndim(noise[1]) == 0 else NoiseBound(noise))
    b = np.asarray(noise.bound, np.float64).reshape(-1)
    if b.size == 1:
        b = np.full(problem.n, float(b[0]))
    if b.shape != (problem.n,) or not np.all(np.isfinite(b)) or np.any(b < 0):
        raise InputError("noise", f"{problem.n} finite bounds >= 0 (one per plant state)",
                         b.tolist())
    rate = float(noise.rate)
    if math.isnan(rate) or rate < 0:
        rate = math.inf  # unknown rate: any signal within the bound
    if not np.any(b > 0):
        return None
    return NoiseBound(b, rate)


def checked_delay(delay) -> float:
    """``Delta_max`` as a float (0 for None); :class:`InputError` for a negative one."""
    d = 0.0 if delay is None else float(delay)
    if not (math.isfinite(d) and d >= 0.0):
        raise InputError("delay", "a finite delay >= 0 (seconds)", delay)
    return d


def measured_data(problem, model, noise: NoiseBound | None, delay: float, V_bar: float,
                  R0_max: float, c_E: float = 0.0, cells: int = 65536,
                  policy: str = "adaptive") -> MeasuredData:
    """The :class:`MeasuredData` for ``noise`` and ``delay`` given the event set's ``V_bar``
    (``c_E``: an additive disturbance's gain, ``gamma_w(s) <= c_E s``).

    ``K`` bounds ``L_i^T n_max`` for every ``L_i`` (``L_0``'s cap). With the adaptive policy
    the decrease at a radius ``s`` uses a smaller one: wherever the trigger is active,
    ``L_i^T |e_m| < threshold(s_m)``, so the last event's measured state lies within
    ``threshold(s_m) / min_j L_floor,j`` of the measured state now, and ``L_i <=
    L(||xt_m(t_i)||)`` is bounded by ``L`` over ``[r, s_m + threshold(s_m) / L_floor]``
    (``L_floor`` the lower end of ``L`` over the event radii, on the plant's components)."""
    r = float(problem.r)
    if noise is None:
        L0 = np.asarray(model.lipschitz(Interval(r, max(r, R0_max))).upper, np.float64)
        return MeasuredData(None, delay, 0.0, 0.0, r, 0.0, 0.0, L0)
    n = problem.n
    nu = _up(float(np.sqrt(np.sum(noise.bound ** 2))) * (1.0 + 1e-12))
    L0 = np.asarray(model.lipschitz(Interval(r, max(r, R0_max + nu))).upper, np.float64)
    if not np.all(np.isfinite(L0)):
        raise InputError("noise", "a claimed L(R) finite over the measured radii",
                         L0.tolist())
    K = _up(float(np.sum(L0[:n] * noise.bound)) * (1.0 + 1e-12))
    lyap = problem.lyapunov
    rate_I = natural_inclusion(lambda s, thr, k: lyap.alpha3(s) - lyap.beta(s) * (thr + k)
                               - c_E * s)
    thr_I = natural_inclusion(problem.trigger_threshold)
    margin = jax.jit(lambda a, b, thr, k: rate_I(Interval(a, b), Interval(thr, thr),
                                                 Interval(k, k)).lower)
    thr_up = jax.jit(lambda a, b: thr_I(Interval(a, b)).upper)
    bound = jnp.asarray(noise.bound, jnp.float64)
    # L_i^T n_max with L over [r, reach] (rounded up: the products and the sum, 1e-12)
    K_at = jax.jit(jax.vmap(lambda reach: jnp.sum(
        model.lipschitz(Interval(jnp.float64(r), reach)).upper[:n] * bound) * (1.0 + 1e-12)))
    floor = float(np.min(np.asarray(model.lipschitz(Interval(r, 1e6)).lower,
                                    np.float64)[:n])) * (1.0 - 1e-12)
    adaptive = policy == "adaptive" and math.isfinite(floor) and floor > 0

    def excess(a, b):
        # the threshold's sup over [a - nu, b + nu]: the largest upper bound over the fine
        # cells that interval meets (one natural inclusion over it would lose the
        # correlation of alpha3 and beta, ~2 nu / s)
        a, b = np.asarray(a), np.asarray(b)
        lo_end = max(float(a[0]) - nu, float(a[0]) * 1e-3)
        fine = np.geomspace(lo_end, float(b[-1]) + nu, 4 * len(a) + 1)
        ups = np.asarray(thr_up(jnp.asarray(fine[:-1]), jnp.asarray(fine[1:])))
        ups = np.where(np.isnan(ups), np.inf, ups)
        first = np.clip(np.searchsorted(fine, np.maximum(a - nu, lo_end), "right") - 1,
                        0, len(ups) - 1)
        last = np.clip(np.searchsorted(fine, b + nu, "left") - 1, 0, len(ups) - 1)
        thr = _window_max(ups, first, last)
        k = np.full(len(a), K)
        if adaptive:
            reach = (b + nu + thr / floor) * (1.0 + 1e-12)
            k_here = np.asarray(K_at(jnp.asarray(reach)))
            k = np.where(np.isfinite(k_here), np.minimum(k_here, K), K)
        return np.asarray(margin(jnp.asarray(a), jnp.asarray(b), jnp.asarray(thr),
                                 jnp.asarray(k)))

    R_n, s_top, a2R = decrease_radius(
        problem, excess, r + nu, V_bar, cells, "noise",
        "a noise bound for which the measured trigger still makes V decrease from some "
        "radius on (alpha3(s) > beta(s) (sigma alpha3(s_m) / beta(s_m) + L^T n_max))",
        noise.bound.tolist())
    return MeasuredData(noise, delay, nu, K, R_n, s_top, a2R, L0)


def _window_max(values: np.ndarray, first: np.ndarray, last: np.ndarray) -> np.ndarray:
    """``max(values[first_k : last_k + 1])`` for each ``k`` (a sparse table of maxima over
    power-of-two windows)."""
    table = [values]
    while (1 << len(table)) <= len(values):
        half = 1 << (len(table) - 1)
        prev = table[-1]
        table.append(np.maximum(prev[:-half], prev[half:]))
    length = last - first + 1
    level = np.floor(np.log2(length)).astype(int)
    out = np.empty(len(first))
    for j in np.unique(level):
        k = level == j
        row = table[j]
        out[k] = np.maximum(row[first[k]], row[last[k] - (1 << j) + 1])
    return out


def carried_jumps(problem, reference, md: MeasuredData) -> float:
    """What a jump adds to ``L_{i-1}^T |e|`` at an event (a delay's ``C``): ``2 L^T n_max``
    for noise that may jump, ``L_v^T J_v`` for an input with jumps; ``L_0``'s cap bounds
    ``L_{i-1}``."""
    n = problem.n
    total = 0.0
    if md.noise is not None and math.isinf(md.noise.rate):
        total += float(np.sum(md.L0_cap[:n] * 2.0 * md.noise.bound))
    if reference.has_jumps:
        total += float(np.sum(md.L0_cap[2 * n:])) * float(reference.jump_size)
    return _up(total * (1.0 + 1e-12)) if total > 0 else 0.0


def measured_terms(md: MeasuredData, V_bar: float, T_certified: float, covers: str,
                   premises: tuple, notes: list, premise_verdicts: tuple, guarantee: str):
    """The certificate's ``(covers, premises, notes, premise verdicts, guarantee)`` under
    noise and delay: the perturbed decrease (noise) and the event set (delay) are added as
    UNKNOWN premises (assumed), so the guarantee is at best ``"conditional"``; with a delay
    and ``T_certified <= Delta_max`` an event at an arrival is not excluded and the guarantee
    is ``"none"``."""
    from etverify.verdicts import UNKNOWN, Verdict

    parts, extra_premises, verdicts, extra_notes = [], [], [], []
    if md.noise is not None:
        b = ", ".join(f"{v:g}" for v in md.noise.bound)
        rate = ("any signal within the bound, jumps included" if math.isinf(md.noise.rate)
                else f"rate |n'| <= {md.noise.rate:g}")
        parts.append(f"measurement noise |n_j| <= [{b}] on the measured plant state ({rate})")
        extra_premises.append(
            f"and under the noise V does not increase wherever ||xt|| >= R_n = {md.R_n:.6g} "
            f"(V' <= -alpha3(s) + beta(s) (sigma alpha3(s_m) / beta(s_m) + K), K = L^T n_max "
            f"= {md.K:.6g}, |s_m - s| <= {md.nu:.3g}), so event states have V(xt) <= "
            f"{V_bar:.6g}")
        verdicts.append(Verdict(UNKNOWN, "decrease under the noise", {
            "assumed": "the decrease premise checked is the nominal one; its form under the "
                       "noise (the control error L^T |xi_m(t_i) - xi| < threshold(s_m) + K) "
                       "is assumed",
            "R_n": md.R_n, "K": md.K,
            "proved": f"alpha3(s) >= beta(s) (threshold(s +- nu) + K) on [{md.R_n:.6g}, "
                      f"{md.s_top:.6g}] (interval cells)"}))
    if md.delay > 0:
        parts.append(f"a transmission delay in [0, {md.delay:g}] s (the trigger muted while an "
                     "update is in flight)")
        extra_premises.append(
            f"and under the delay the event states stay in V(xt) <= {V_bar:.6g} (assumed: "
            "while an update is in flight the control's error is not watched, and no decrease "
            "of V is derived for it)")
        verdicts.append(Verdict(UNKNOWN, "event set under the delay", {
            "assumed": f"every event state has V(xt) <= {V_bar:.6g}: observed on simulations "
                       "of the delayed loop (V at the events), not proved"}))
        if not T_certified > md.delay:
            guarantee = "none"
            extra_notes.append(
                f"T = {T_certified:.6g} s is not above Delta_max = {md.delay:g} s: the bound "
                "rests on every event after the first ending a crossing of the threshold, "
                "and an event where an update lands is not excluded; no certificate")
        else:
            extra_notes.append(
                f"no event fires where an update lands: every box's bound exceeds Delta_max = "
                f"{md.delay:g} s, so the condition does not hold at an arrival (induction "
                "over the events)")
    covers = f"{covers}; under {' and '.join(parts)}"
    premises = (*premises[:2], *extra_premises) if extra_premises else premises
    if guarantee != "none":
        guarantee = "conditional"
    how = ("; the boxes hold true event states, the control and L_i are of the measured "
           "state, the trigger's error includes n(t_i) - n(t)" if md.noise is not None else "")
    if md.delay > 0:
        how += ("; the control in force anywhere in hull(gamma(xi_m(t_i)) +- C, 0) over the "
                "window (the previous update, or none yet), first-order bound of e")
    notes = [f"under {' and '.join(parts)}: the bound is CONDITIONAL on the assumed premises "
             f"(UNKNOWN verdicts){how}", *extra_notes, *notes]
    return covers, premises, notes, (*premise_verdicts, *verdicts), guarantee
