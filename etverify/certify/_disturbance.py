"""Certify under an additive bounded disturbance ``x' = f(x, u) + E w``, ``|w_j| <= w_max,j``
(docs/certify.md, "Under an additive disturbance"; docs/theory.md section 11).

What changes against the nominal certificate:

- **Event set.** Between events ``V' <= -(1 - sigma) alpha3(s) + gamma(xt)`` with
  ``gamma(xt) = sum_j |(E^T dV/dxt)_j| w_max,j`` (the ISS decrease). For quadratic data
  ``V = xt^T P xt``, ``gamma(xt) <= c_E ||xt||`` with ``c_E = 2 sum_j ||P E_j|| w_max,j``.
  :func:`disturbance_data` finds, soundly, a radius ``R_w >= r`` with
  ``(1 - sigma) alpha3(s) >= c_E s`` on all of ``[R_w, s_top]`` (natural inclusions over
  geometric cells of ``s``, ``c_E`` rounded up, ``1 - sigma`` rounded down), ``s_top`` at least
  twice the radius of the sublevel set used. Then ``V`` does not increase while
  ``||xt|| >= R_w`` (there ``s >= r``: the trigger is active), and every event state has
  ``V(xt) <= V_bar_w = max(sup V(xt(0)), alpha2(R_w))``.
- **Per box.** The held-control flow's enclosure gets ``+ E [-w_max, w_max]`` on ``xt'`` in
  the Picard iteration and in the rate of ``xi`` of the mean-value bound. The second-order
  bound expands only the nominal part ``F(z, u)`` of ``xi' = F(z, u) + [E w; 0]``:
  ``|e(tau)| <= tau |F(z(0))| + tau^2 / 2 sup_Z |(dF/dz)(F + [E w; 0])| + tau |E| w_max``
  (``z`` is absolutely continuous whatever ``w`` does, so a ``w`` with jumps is covered).

Only the bound of ``w`` is used, so any disturbance signal within it is covered (continuous
or piecewise constant with jumps). Quadratic Lyapunov data only (``lyapunov.P`` given, and
``V(xt) = xt^T P xt`` at sampled points): for other ``V`` the gain ``gamma`` has no closed
form here and :class:`InputError` says so.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import numpy as np

from etverify.bounds import Interval, natural_inclusion
from etverify.errors import InputError

# The ISS decrease premise, which certify under a disturbance assumes (not checked).
ISS_DECREASE = ("ISS decrease: dV/dxt G + sigma alpha3 + gamma(xt) <= 0 where V <= V_bar_w, "
                "||xt|| >= R_w (docs/theory.md section 11; implied by (A1), "
                "dV/dxt G <= -alpha3, and (1 - sigma) alpha3(s) >= c_E s for s >= R_w)")


class DisturbanceData(NamedTuple):
    """The certified data of an additive disturbance: ``w_max`` (per component of ``w``),
    ``E``, ``d = |E| w_max`` rounded up (the half-widths added to ``xt'``), ``c_E``
    (rounded up), ``R_w`` (``>= r``, with ``(1 - sigma) alpha3(s) >= c_E s`` on
    ``[R_w, s_top]``), ``s_top`` and ``alpha2(R_w)`` (rounded up)."""

    w_max: np.ndarray
    E: np.ndarray
    d: np.ndarray
    c_E: float
    R_w: float
    s_top: float
    alpha2_R_w: float

    def to_dict(self, V_bar_w: float) -> dict:
        return {"w_max": self.w_max.tolist(), "c_E": self.c_E, "R_w": self.R_w,
                "V_bar_w": V_bar_w, "s_checked": [self.R_w, self.s_top],
                "xt_rate_widening": self.d.tolist()}


def _up(x: float, ulps: int = 1) -> float:
    for _ in range(ulps):
        x = math.nextafter(float(x), math.inf)
    return x


def disturbance_matrix(problem) -> np.ndarray:
    """The problem's ``E`` (``I`` where none is given); :class:`InputError` for a
    ``disturbed_plant`` (not additive)."""
    if problem.disturbed_plant is not None:
        raise InputError("disturbance", "an additive disturbance (the problem's "
                         "disturbance_matrix E): certify does not enclose a disturbed_plant "
                         "(x, u, w)", "disturbed_plant")
    return (np.eye(problem.n) if problem.disturbance_matrix is None
            else np.asarray(problem.disturbance_matrix, np.float64))


def quadratic_P(problem) -> np.ndarray:
    """``P`` of quadratic Lyapunov data ``V = xt^T P xt`` (checked at a few points);
    :class:`InputError` otherwise."""
    P = problem.lyapunov.P
    if P is None:
        raise InputError("disturbance", "quadratic Lyapunov data V = xt^T P xt (lyapunov.P): "
                         "the disturbance gain gamma is bounded in closed form only for them",
                         "no P")
    P = np.asarray(P, np.float64)
    rng = np.random.default_rng(0)
    with jax.ensure_compile_time_eval():
        for x in rng.standard_normal((8, problem.n)):
            v = float(problem.lyapunov.V(jax.numpy.asarray(x)))
            q = float(x @ P @ x)
            if not abs(v - q) <= 1e-9 * (abs(q) + 1e-300):
                raise InputError("disturbance", "quadratic Lyapunov data with V(xt) = "
                                 "xt^T P xt (lyapunov.P)", f"V({x.tolist()}) = {v} != {q}")
    return P


def disturbance_data(problem, w_max, V_bar: float, cells: int = 4096) -> DisturbanceData:
    """The certified :class:`DisturbanceData` for ``|w_j| <= w_max[j]`` given the nominal
    ``V_bar`` (``>= sup V(xt(0))``): see the module docstring. :class:`InputError` for a
    non-additive disturbance, non-quadratic data, or a ``w_max`` of the wrong shape."""
    E = disturbance_matrix(problem)
    w = np.abs(np.asarray(w_max, np.float64).reshape(-1))
    if w.shape != (E.shape[1],) or not np.all(np.isfinite(w)):
        raise InputError("disturbance", f"{E.shape[1]} finite bounds (the columns of E)",
                         w.tolist())
    P = quadratic_P(problem)
    # |E| w_max per state, and c_E = 2 sum_j ||P E_j|| w_j: float sums of nonnegative terms,
    # a relative (p + 2) u at most; a relative 1e-12 and an ulp on top cover them.
    d = np.array([_up((np.abs(E[i]) @ w) * (1.0 + 1e-12)) if np.any(E[i] * w) else 0.0
                  for i in range(problem.n)])
    cols = np.linalg.norm(P @ E, axis=0)  # 2-norms: a few ulps of error, inside 1e-10
    c_E = (_up(2.0 * float(np.sum(cols * (1.0 + 1e-10) * w)) * (1.0 + 1e-12))
           if np.any(cols * w) else 0.0)
    lyap = problem.lyapunov
    one_minus = math.nextafter(math.nextafter(1.0 - float(problem.sigma), 0.0), 0.0)
    excess_I = natural_inclusion(lambda s: one_minus * lyap.alpha3(s) - c_E * s)
    excess = jax.jit(lambda a, b: excess_I(Interval(a, b)).lower)
    R_w, s_top, a2R = decrease_radius(problem, None if c_E == 0.0 else excess,
                                      float(problem.r), V_bar, cells, "disturbance",
                                      "a disturbance bound for which (1 - sigma) alpha3(s) "
                                      ">= c_E s from some radius on", w.tolist())
    return DisturbanceData(w, E, d, c_E, float(R_w), float(s_top), a2R)


def decrease_radius(problem, excess, R_min: float, V_bar: float, cells: int, field: str,
                    expected: str, got) -> tuple[float, float, float]:
    """``(R, s_top, alpha2(R))``: a radius ``R >= R_min`` with ``excess >= 0`` on all of
    ``[R, s_top]`` (``excess(a, b)``: lower bounds over the cells ``[a_k, b_k]``, geometric
    cells of ``[R_min, s_top]``; None: ``R = R_min``), ``s_top`` at least twice the radius of
    ``{V <= max(V_bar, alpha2(R))}``; ``alpha2(R)`` rounded up. :class:`InputError` (``field``,
    ``expected``, ``got``) where no passing tail is found."""
    lyap = problem.lyapunov
    a1_inv = natural_inclusion(lyap.alpha1_inv)
    a2 = natural_inclusion(lyap.alpha2)
    r = float(R_min)

    def radius(V):
        return _up(float(a1_inv(Interval(V, V)).upper) * (1.0 + 1e-12))

    if excess is None:
        R, s_top = r, 2.0 * max(radius(V_bar), r)
    else:
        s_top = 2.0 * max(radius(V_bar), 2.0 * r)
        for _ in range(60):
            edges = np.geomspace(r, s_top, cells + 1)
            edges[0], edges[-1] = r, s_top
            low = np.asarray(excess(edges[:-1], edges[1:]))
            bad = np.nonzero(~(low >= 0.0))[0]  # NaN counts as failed
            if bad.size == cells or (bad.size and bad[-1] == cells - 1):
                s_top *= 4.0  # no passing tail yet: the decrease may set in further out
                continue
            R = r if bad.size == 0 else float(edges[bad[-1] + 1])
            a2R = _up(float(a2(Interval(R, R)).upper))
            need = 2.0 * radius(max(V_bar, a2R))
            if need <= s_top:
                break
            s_top = need
        else:
            raise InputError(field, expected, got)
    a2R = _up(float(a2(Interval(R, R)).upper))
    return float(R), float(s_top), a2R


def disturbed_terms(dd: DisturbanceData, V_bar_w: float, covers: str, premises: tuple,
                    notes: list, premise_verdicts: tuple, guarantee: str):
    """The certificate's ``(covers, premises, notes, premise verdicts, guarantee)`` under
    the disturbance ``dd``: the ISS decrease premise is added as UNKNOWN (assumed, not
    checked), so the guarantee is at best ``"conditional"``."""
    from etverify.verdicts import UNKNOWN, Verdict

    w = ", ".join(f"{b:g}" for b in dd.w_max)
    covers = (f"{covers}; under every additive disturbance x' = f(x, u) + E w(t) with "
              f"|w_j(t)| <= w_max = [{w}] (any signal within the bound, continuous or not)")
    premises = (*premises[:2],
                f"and the ISS decrease (docs/theory.md section 11): V does not increase "
                f"wherever ||xt|| >= R_w = {dd.R_w:.6g} (V' <= -(1 - sigma) alpha3 + gamma, "
                f"gamma <= c_E ||xt|| = {dd.c_E:.6g} ||xt||), so event states have "
                f"V(xt) <= V_bar_w = {V_bar_w:.6g}")
    iss = Verdict(UNKNOWN, ISS_DECREASE, {
        "assumed": "not checked: the decrease premise above is the nominal one (w = 0); the "
                   "ISS form with the gamma term is assumed, so the bound is conditional on it",
        "c_E": dd.c_E, "R_w": dd.R_w,
        "proved": f"(1 - sigma) alpha3(s) >= c_E s for s in [{dd.R_w:.6g}, {dd.s_top:.6g}] "
                  "(interval cells)"})
    premise_verdicts = (*premise_verdicts, iss)
    if guarantee != "none":
        guarantee = "conditional"
    notes = [f"under the additive disturbance |w| <= [{w}] (E w on xt'): the bound is "
             f"CONDITIONAL on the ISS decrease premise (V' <= -(1 - sigma) alpha3 + gamma(xt) "
             f"<= 0 where ||xt|| >= R_w = {dd.R_w:.6g}), which is assumed, not checked; "
             f"(1 - sigma) alpha3(s) >= c_E s on [R_w, {dd.s_top:.4g}] is proved; the "
             f"held-control flow is enclosed with E [-w_max, w_max] added (Picard box, the "
             f"rate of xi, the second-order bound's derivative along the flow)", *notes]
    return covers, premises, notes, premise_verdicts, guarantee
