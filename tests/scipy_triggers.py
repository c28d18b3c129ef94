"""Independent scipy simulations of two triggering rules beyond the paper's, on its spring.

Written from the rules' definitions (the issue on triggering rules; docs/theory.md section 1
for the rest of the loop), in plain numpy/scipy on the model of ``tests/scipy_reference.py``
(which is itself independent of etverify's engine): nothing here reads the engine.

With ``s = ||xt||``, ``e = xi(t_i) - xi`` and the paper's static condition (eqn:trig_con)
written as ``g <= 0``::

    g = sigma alpha3(s) - beta(s) L_i^T |e| = sigma a s^2 - 2 ||P B|| s L_i^T |e|

- **dynamic** (after Girard's dynamic triggering): ``eta(0) = 0``; ``eta`` stays 0 before
  ``t_0``; after it ``eta' = -lambda eta + g`` while ``s >= r`` and ``eta' = -lambda eta``
  while ``s < r``; an event when ``s >= r`` and ``eta + theta g <= 0``. ``eta`` is not reset
  at events. ``eta`` is integrated with the plant (state ``[xt1, xt2, xd1, xd2, eta]``); the
  switch of its right side at ``s = r`` is a segment end, so the integrator never steps over
  a kink.
- **petc** (periodic event-triggered): the static condition is evaluated only at ``t = k h``
  (``k = 0, 1, ...``); ``t_0`` is the first sample with ``s >= r``, and then the control is
  updated at every sample with ``s >= r`` and ``g <= 0``; with ``sigma_check``, ``g`` at the
  samples uses it in place of ``sigma``. It also reports the largest ``L_i^T |e| / (sigma
  alpha3(s) / beta(s))`` at the solver's points with ``s >= r`` (eqn:trig_con's sufficient
  condition for eqn:Vdot_neg holds where it is below 1) and of the decrease margin
  ``Vdot + (1 - sigma) alpha3(s)`` there, separately over the sample intervals that start
  with ``s >= r`` after ``t_0`` and the others.

Everything else as the paper: ``u = 0`` before ``t_0``; ``L_0 = L(||xt(t_0)||)``; adaptive
``L_i = min(L_{i-1}, L(||xt(t_i)||))`` componentwise, or constant ``L_i = L_0``. Case II's
jumps of ``v`` are segment ends; at a jump (``v`` already new) the dynamic rule fires if its
condition holds there; PETC looks only at the samples.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from tests.scipy_reference import (
    A_COEF,
    ATOL,
    DEFAULT_X0,
    MAX_STEP,
    NORM_PB,
    R_TRIG,
    RTOL,
    SIGMA,
    W_FACTOR,
    P,
    _case_name,
    case2_segments,
    gamma,
    lipschitz_L,
    reference_state,
)


def _pieces(case: str, phi: float, T: float):
    """[(t_a, t_b, v(t))] on which the input is one smooth function of simulation time."""
    if case == "case1":
        return [(0.0, T, lambda t: -math.sin(t + phi))]
    segs = [(a - phi, b - phi, v) for a, b, v in case2_segments(phi, phi + T)]
    segs[0] = (0.0,) + segs[0][1:]
    segs[-1] = (segs[-1][0], T, segs[-1][2])
    return [(a, b, (lambda t, v=v: v)) for a, b, v in segs]


def _plant_rhs(y, u, v):
    xt1, xt2, xd1, xd2 = y[:4]
    x1 = xt1 + xd1
    return [xt2, -(xt2 + xd2) - x1 * x1 * x1 + u - v, xd2, v]


class _Loop:
    """Events and the held control (shared by both rules; the rules differ in when)."""

    def __init__(self, constant_L: bool):
        self.constant_L = constant_L
        self.L = None
        self.xi_hold = None
        self.u = 0.0
        self.times: list[float] = []

    def fire(self, t, y, v):
        s = math.hypot(y[0], y[1])
        Lr = lipschitz_L(s)
        if self.L is None:
            self.L = Lr
        elif not self.constant_L:
            self.L = np.minimum(self.L, Lr)
        self.xi_hold = np.array([y[0], y[1], y[2], y[3], v])
        self.u = gamma(self.xi_hold)
        self.times.append(float(t))

    def weighted_error(self, y, v):
        """``L_i^T |e|``."""
        e = self.xi_hold - np.array([y[0], y[1], y[2], y[3], v])
        return float(np.dot(self.L, np.abs(e)))

    def g(self, y, v):
        s = math.hypot(y[0], y[1])
        return SIGMA * A_COEF * s * s - 2.0 * NORM_PB * s * self.weighted_error(y, v)

    def result(self, T):
        et = np.array(self.times)
        return dict(event_times=et, n_events=len(et),
                    min_inter_event=float(np.diff(et).min()) if len(et) > 1 else math.nan,
                    rate_overall=len(et) / T, L_final=self.L)


def simulate_dynamic(case: str, x0=DEFAULT_X0, phase: float = 0.0, horizon: float = 10.0,
                     eta_rate: float = 1.0, theta: float = 1.0, constant_L: bool = False,
                     *, rtol: float = RTOL, atol: float = ATOL,
                     max_step: float = MAX_STEP) -> dict:
    """The dynamic rule on ``[0, horizon]``; the result of :func:`_Loop.result` plus
    ``eta_at_events``."""
    case, phi, T = _case_name(case), float(phase), float(horizon)
    x0 = np.asarray(x0, float).reshape(2)
    xd0 = reference_state(case, phi)
    y = np.concatenate([x0 - xd0, xd0, [0.0]])
    loop = _Loop(constant_L)
    eta_at: list[float] = []
    kw = dict(method="DOP853", rtol=rtol, atol=atol, max_step=max_step)

    def s_of(y_):
        return math.hypot(y_[0], y_[1])

    def fire(t_, y_, v_):
        loop.fire(t_, y_, v_)
        eta_at.append(float(y_[4]))

    def heads_out(t_, y_, vfun):
        gap = s_of(y_) - R_TRIG
        if abs(gap) > 1e-12 * R_TRIG:
            return gap > 0
        d = _plant_rhs(y_, loop.u, vfun(t_))
        return y_[0] * d[0] + y_[1] * d[1] >= 0.0  # (||xt||^2 / 2)' = xt . xt'

    pieces = _pieces(case, phi, T)
    if s_of(y) >= R_TRIG:
        fire(0.0, y, pieces[0][2](0.0))
    outside = s_of(y) >= R_TRIG  # the side of the r-sphere the current segment is on
    t = 0.0
    for ip, (_, t_end, vfun) in enumerate(pieces):
        if ip > 0 and loop.L is not None:  # a jump of v: the rule looks at the new value
            v_new = vfun(t)
            if s_of(y) >= R_TRIG and y[4] + theta * loop.g(y, v_new) <= 0.0:
                fire(t, y, v_new)
        while t < t_end:
            started = loop.L is not None

            def rhs(t_, y_, vfun=vfun, started=started, outside=outside):
                v = vfun(t_)
                d = _plant_rhs(y_, loop.u, v)
                if not started:
                    return d + [0.0]
                g = loop.g(y_, v) if outside else 0.0
                return d + [-eta_rate * y_[4] + g]

            def ev_switch(t_, y_):  # the r-sphere: the right side of eta (or t_0) changes
                return s_of(y_) - R_TRIG
            ev_switch.terminal = True
            ev_switch.direction = -1.0 if outside else 1.0
            events = [ev_switch]
            if started and outside:
                def ev_fire(t_, y_, vfun=vfun):
                    return -(y_[4] + theta * loop.g(y_, vfun(t_)))
                ev_fire.terminal = True
                ev_fire.direction = 1.0
                events.append(ev_fire)
            sol = solve_ivp(rhs, (t, t_end), y, events=events, **kw)
            if not sol.success:
                raise RuntimeError(f"solve_ivp failed at t={t}: {sol.message}")
            if sol.status != 1:
                t, y = float(sol.t[-1]), sol.y[:, -1].copy()
                break
            hits = [(float(te[0]), k) for k, te in enumerate(sol.t_events) if len(te)]
            te, k = min(hits)
            y = sol.y_events[k][0].copy()
            t = te
            if k == 1:  # the dynamic condition holds
                fire(t, y, vfun(t))
            elif not started:  # first reach of the r-sphere: t_0
                fire(t, y, vfun(t))
            elif not outside and y[4] + theta * loop.g(y, vfun(t)) <= 0.0:
                fire(t, y, vfun(t))  # exit with the condition already holding
            # the side of the sphere the next segment is on: at the sphere (an entry, an exit,
            # a graze) the sign of d||xt||/dt decides, with the control now held
            outside = heads_out(t, y, vfun)
    out = loop.result(T)
    out["eta_at_events"] = np.array(eta_at)
    return out


def simulate_petc(case: str, x0=DEFAULT_X0, phase: float = 0.0, horizon: float = 10.0,
                  period: float = 1e-3, constant_L: bool = False, *, rtol: float = RTOL,
                  atol: float = ATOL, max_step: float = MAX_STEP,
                  sigma_check: float | None = None) -> dict:
    """The periodic event-triggered rule on ``[0, horizon]`` with samples at ``k * period``;
    the result also has ``ratio_max_covered`` and ``ratio_max_other`` (module docstring)."""
    case, phi, T, h = _case_name(case), float(phase), float(horizon), float(period)
    w_check = W_FACTOR * SIGMA / (SIGMA if sigma_check is None else float(sigma_check))
    ratio = {True: 0.0, False: 0.0}  # by "the interval started with s >= r after t_0"
    margin = {True: -math.inf, False: -math.inf}
    covered = False
    x0 = np.asarray(x0, float).reshape(2)
    xd0 = reference_state(case, phi)
    y = np.concatenate([x0 - xd0, xd0])
    loop = _Loop(constant_L)
    kw = dict(method="DOP853", rtol=rtol, atol=atol, max_step=max_step)
    pieces = _pieces(case, phi, T)
    n_samples = int(math.floor(T / h + 1e-9)) + 1
    ends = sorted({k * h for k in range(n_samples)} | {b for _, b, _ in pieces} | {T})
    t = 0.0
    for t_next in ends:
        if t_next > t:
            vfun = next(f for a, b, f in pieces if a <= 0.5 * (t + t_next) <= b)
            sol = solve_ivp(lambda t_, y_, vfun=vfun: _plant_rhs(y_, loop.u, vfun(t_)),
                            (t, t_next), y, **kw)
            if not sol.success:
                raise RuntimeError(f"solve_ivp failed at t={t}: {sol.message}")
            if loop.L is not None:
                for tt, yy in zip(sol.t[1:], sol.y.T[1:]):
                    ss = math.hypot(yy[0], yy[1])
                    if ss >= R_TRIG:
                        q = W_FACTOR * loop.weighted_error(yy, vfun(tt)) / ss
                        ratio[covered] = max(ratio[covered], q)
                        xt_dot = np.asarray(_plant_rhs(yy, loop.u, vfun(tt))[:2])
                        vdot = 2.0 * float(yy[:2] @ P @ xt_dot)
                        m = vdot + (1.0 - SIGMA) * A_COEF * ss * ss
                        margin[covered] = max(margin[covered], m)
            t, y = t_next, sol.y[:, -1].copy()
        k = round(t / h)
        if abs(t - k * h) > 1e-12 or t > T:  # a jump of v or the horizon, not a sample
            continue
        vfun = next(f for a, b, f in pieces if a <= t < b) if t < T else pieces[-1][2]
        v = vfun(t)
        s = math.hypot(y[0], y[1])
        covered = s >= R_TRIG and loop.L is not None
        if s < R_TRIG:
            continue
        if loop.L is None or w_check * loop.weighted_error(y, v) >= s:
            loop.fire(t, y, v)
            covered = True
    return {**loop.result(T), "ratio_max_covered": ratio[True], "ratio_max_other": ratio[False],
            "margin_max_covered": margin[True], "margin_max_other": margin[False]}
