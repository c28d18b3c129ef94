"""Independent scipy reference simulation of the paper's spring (docs/theory.md sections 1, 6).

Written from docs/theory.md and the paper (section sec:sim) only, in plain numpy/scipy: nothing here
imports or mirrors ``etverify``'s engine, so the JAX rollout engine can be checked against it.

Model (state integrated: ``y = [xt1, xt2, xd1, xd2]``)::

    x' = A x + [0; -x1^3] + B u,  A = [[0, 1], [0, -1]],  B = [0; 1]
    xd1' = xd2,  xd2' = v
    gamma(xi) = K xt + v + (xt1 + xd1)^3 + xd2,  K = [-20, -20],  xi = [xt; xd; v]

so ``xt1' = xt2`` and ``xt2' = -x2 - x1^3 + u - v`` with ``x = xt + xd``.

Event semantics (docs/theory.md section 1):

- ``u = 0`` before ``t_0`` = first ``t >= 0`` with ``||xt|| >= r``;
- ``t_{i+1}`` = first ``t > t_i`` with ``W_i^T |e| >= ||xt||`` AND ``||xt|| >= r``,
  ``e = xi(t_i) - xi(t)``, ``W_i = 2 ||PB|| L_i / (sigma a)``;
- ``L_0 = L(||xt(t_0)||)``; adaptive: ``L_i = min(L_{i-1}, L(||xt(t_i)||))`` component-wise;
  constant: ``L_i = L_0``;
- Case II: at a jump of ``v`` (``v`` takes its new value at the jump) an event occurs at that
  instant if the trigger holds there.

Event location: with ``g = W_i^T|e| - ||xt||`` and ``h = ||xt|| - r`` the fire condition is
``g >= 0 and h >= 0``, i.e. ``min(g, h) >= 0``.  ``min(g, h)`` is continuous between jumps of
``v`` and is ``<= -||xt(t_i)|| < 0`` right after an event, so the next event is its first upward
zero crossing: where ``g`` crosses while outside the r-ball (a "trigger" event) or where ``h``
crosses (xt leaves the r-ball) while ``g >= 0`` already (an "exit" event).  This single terminal
event function is exactly the pair "trigger crossing that counts only if ||xt|| >= r" and
"r-sphere exit that fires if W^T|e| >= ||xt||"; which of the two it was is recorded.  Jumps of
``v`` (Case II) are segment ends: they are computed in closed form from ``asin`` and the
trajectory is integrated piecewise between them.

Integration: ``solve_ivp(method="DOP853", rtol=1e-11, atol=1e-12, max_step=1e-4)``, restarted at
every event.  scipy finds events only from sign changes at step ends, so a window shorter than
one step (<= 1e-4 s) in which the trigger holds could be missed; this is accepted.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp
from scipy.linalg import solve_continuous_lyapunov

# ------------------------------------------------------------------------ constants (paper)

A = np.array([[0.0, 1.0], [0.0, -1.0]])
B = np.array([[0.0], [1.0]])
K = np.array([[-20.0, -20.0]])
SIGMA = 0.95
H = np.eye(2)
A_COEF = float(np.linalg.eigvalsh(H).min())  # a = lambda_min(H) = 1
R_TRIG = 0.0154
D1 = 2.5
QUANTUM = 0.1

A_TILDE = A + B @ K
# P A~ + A~^T P = -H  <=>  (A~^T) P + P (A~^T)^T = -H
P = solve_continuous_lyapunov(A_TILDE.T, -H)
P = 0.5 * (P + P.T)
_EIG = np.linalg.eigvalsh(P)
LMIN_P, LMAX_P = float(_EIG[0]), float(_EIG[-1])
NORM_PB = float(np.linalg.norm(P @ B))
MU_FACTOR = math.sqrt(LMAX_P / LMIN_P)  # mu(R) = alpha1^{-1}(alpha2(R)) = sqrt(lmax/lmin) R
W_FACTOR = 2.0 * NORM_PB / (SIGMA * A_COEF)

CASE1_XD0 = np.array([math.pi / 3, 1.0])
CASE2_XD0 = np.array([1.0, 1.003])
DEFAULT_X0 = np.array([5.0, -1.0])

RTOL = 1e-11
ATOL = 1e-12
MAX_STEP = 1e-4


def mu(R: float) -> float:
    return MU_FACTOR * R


def lipschitz_L(R: float) -> np.ndarray:
    """``L(R) = [3(mu+d1)^2 + |k1|; |k2|; 3(mu+d1)^2; 1; 1]`` (components of e = [xt; xd; v])."""
    m = mu(R)
    c = 3.0 * (m + D1) ** 2
    return np.array([c + abs(K[0, 0]), abs(K[0, 1]), c, 1.0, 1.0])


def gamma(xi: np.ndarray) -> float:
    xt1, xt2, xd1, xd2, v = xi
    return K[0, 0] * xt1 + K[0, 1] * xt2 + v + (xt1 + xd1) ** 3 + xd2


# ------------------------------------------------------------------------ exogenous input


def quantize(w: float, dw: float) -> float:
    """Nearest multiple of 0.1 to ``w``; at an odd multiple of 0.05 the higher value if
    ``dw > 0`` (``w`` rising) and the lower one otherwise (docs/theory.md section 6)."""
    x = w / QUANTUM
    k_lo = math.floor(x)
    frac = x - k_lo
    if abs(frac - 0.5) < 1e-9:  # a tie (up to rounding of w / 0.1)
        k = k_lo + 1 if dw > 0 else k_lo
    else:
        k = round(x)
    return QUANTUM * k


def case2_v(s: float) -> float:
    """Case II input at (reference) time s: -sin s quantized with the tie rule."""
    return quantize(-math.sin(s), -math.cos(s))


def case2_jump_times(s_lo: float, s_hi: float) -> np.ndarray:
    """Times in the open interval (s_lo, s_hi) where -sin s crosses an odd multiple of 0.05.

    -sin s = c  <=>  s = asin(-c) + 2 pi n  or  s = pi - asin(-c) + 2 pi n.
    """
    two_pi = 2.0 * math.pi
    out = []
    n_lo = math.floor(s_lo / two_pi) - 1
    n_hi = math.floor(s_hi / two_pi) + 1
    for j in range(-10, 10):  # thresholds (j + 1/2) * 0.1, all strictly inside (-1, 1)
        c = (j + 0.5) * QUANTUM
        base = math.asin(-c)
        for n in range(n_lo, n_hi + 1):
            for s in (base + two_pi * n, math.pi - base + two_pi * n):
                if s_lo < s < s_hi:
                    out.append(s)
    return np.unique(np.array(out, dtype=float))


def case2_segments(s_lo: float, s_hi: float):
    """[(s_a, s_b, v)] pieces of the Case II input covering [s_lo, s_hi]; v constant on
    [s_a, s_b) (evaluated at the midpoint, away from ties)."""
    edges = np.concatenate([[s_lo], case2_jump_times(s_lo, s_hi), [s_hi]])
    segs = []
    for a, b in zip(edges[:-1], edges[1:]):
        mid = 0.5 * (a + b)
        segs.append((float(a), float(b), QUANTUM * round(-math.sin(mid) / QUANTUM)))
    return segs


# ------------------------------------------------------------------------ reference at phase


def case1_reference_closed_form(phi: float) -> np.ndarray:
    """xd(phi) for Case I: xd1 = pi/3 + sin(phi), xd2 = cos(phi)."""
    return np.array([math.pi / 3 + math.sin(phi), math.cos(phi)])


def reference_state(case: str, phi: float) -> np.ndarray:
    """The reference state xd at time phi, integrated from xd(0) with solve_ivp."""
    case = _case_name(case)
    if phi == 0.0:
        return (CASE1_XD0 if case == "case1" else CASE2_XD0).copy()
    if phi < 0:
        raise ValueError("phase must be >= 0")
    kw = dict(method="DOP853", rtol=1e-13, atol=1e-14)
    if case == "case1":
        sol = solve_ivp(lambda s, z: [z[1], -math.sin(s)], (0.0, phi), CASE1_XD0, **kw)
        return sol.y[:, -1].copy()
    z = CASE2_XD0.copy()
    for a, b, v in case2_segments(0.0, phi):
        sol = solve_ivp(lambda s, z, v=v: [z[1], v], (a, b), z, **kw)
        z = sol.y[:, -1].copy()
    return z


def _case_name(case: str) -> str:
    c = str(case).lower().replace("_", "").replace(" ", "")
    if c in ("case1", "i", "casei", "1"):
        return "case1"
    if c in ("case2", "ii", "caseii", "2"):
        return "case2"
    raise ValueError(f"unknown case {case!r}")


# ------------------------------------------------------------------------ closed-loop sim


@dataclass
class _Held:
    xi: np.ndarray  # xi(t_i) = [xt; xd; v]
    u: float
    W: np.ndarray


def simulate_reference(case: str, x0=DEFAULT_X0, phase: float = 0.0, horizon: float = 10.0,
                       constant_L: bool = False, *, rtol: float = RTOL, atol: float = ATOL,
                       max_step: float = MAX_STEP, max_events: int | None = None) -> dict:
    """Simulate the event-triggered spring example on [0, horizon].

    Returns a dict with
      event_times (np.ndarray, t_0 included), n_events, event_kinds ('t0', 'trigger', 'exit',
      'jump'), t0, t_first_entry (first t > t_0 with ||xt|| < r, nan if none),
      n_events_before_entry, min_inter_event, rate_overall (n_events / horizon),
      rate_before_entry (n_events_before_entry / t_first_entry), xt_norm_at_events,
      L_final, xt_final, xd0, wall_time.
    """
    wall0 = time.perf_counter()
    case = _case_name(case)
    phi = float(phase)
    T = float(horizon)
    x0 = np.asarray(x0, dtype=float).reshape(2)
    xd0 = reference_state(case, phi)
    y = np.concatenate([x0 - xd0, xd0])
    kw = dict(method="DOP853", rtol=rtol, atol=atol, max_step=max_step)

    # Pieces on which v is a fixed smooth function of simulation time t (reference time t+phi).
    if case == "case1":
        pieces = [(0.0, T, lambda t: -math.sin(t + phi), None)]
    else:
        pieces = [(a - phi, b - phi, None, v) for a, b, v in case2_segments(phi, phi + T)]
        # Numerical safety: the first piece starts exactly at 0 and the last ends at T.
        a0, b0, f0, v0 = pieces[0]
        pieces[0] = (0.0, b0, f0, v0)
        a1, b1, f1, v1 = pieces[-1]
        pieces[-1] = (a1, T, f1, v1)

    event_times: list[float] = []
    event_kinds: list[str] = []
    xt_norms: list[float] = []
    t_first_entry = math.nan
    held: _Held | None = None
    L_cur: np.ndarray | None = None

    def vfun_of(piece):
        _, _, f, vc = piece
        if f is not None:
            return f
        return lambda t, vc=vc: vc

    def fire(t: float, y: np.ndarray, v: float, kind: str):
        nonlocal held, L_cur
        xt_norm = math.hypot(y[0], y[1])
        Lr = lipschitz_L(xt_norm)
        if L_cur is None or constant_L:
            if L_cur is None:
                L_cur = Lr
        else:
            L_cur = np.minimum(L_cur, Lr)
        xi = np.array([y[0], y[1], y[2], y[3], v])
        held = _Held(xi=xi, u=gamma(xi), W=W_FACTOR * L_cur)
        event_times.append(t)
        event_kinds.append(kind)
        xt_norms.append(xt_norm)

    def g_trigger(y: np.ndarray, v: float) -> float:
        """W^T |xi(t_i) - xi| - ||xt||."""
        xi, W = held.xi, held.W
        return (W[0] * abs(xi[0] - y[0]) + W[1] * abs(xi[1] - y[1]) + W[2] * abs(xi[2] - y[2])
                + W[3] * abs(xi[3] - y[3]) + W[4] * abs(xi[4] - v)) - math.hypot(y[0], y[1])

    # t_0 at t = 0?
    if math.hypot(y[0], y[1]) >= R_TRIG:
        fire(0.0, y, vfun_of(pieces[0])(0.0), "t0")

    t = 0.0
    for ip, piece in enumerate(pieces):
        t_end = piece[1]
        vfun = vfun_of(piece)
        if ip > 0 and held is not None:
            # Jump of v at t (v already takes its new value): event if the trigger holds.
            v_new = vfun(t)
            if math.hypot(y[0], y[1]) >= R_TRIG and g_trigger(y, v_new) >= 0.0:
                fire(t, y, v_new, "jump")
        while t < t_end:
            if max_events is not None and len(event_times) >= max_events:
                break
            if held is None:
                u = 0.0

                def ev_exit(t_, y_):
                    return math.hypot(y_[0], y_[1]) - R_TRIG
                ev_exit.terminal = True
                ev_exit.direction = 1.0
                events = [ev_exit]
            else:
                u = held.u

                def ev_fire(t_, y_, vfun=vfun):
                    return min(g_trigger(y_, vfun(t_)), math.hypot(y_[0], y_[1]) - R_TRIG)
                ev_fire.terminal = True
                ev_fire.direction = 1.0

                def ev_entry(t_, y_):
                    return math.hypot(y_[0], y_[1]) - R_TRIG
                ev_entry.terminal = False
                ev_entry.direction = -1.0
                events = [ev_fire, ev_entry]

            def rhs(t_, y_, u=u, vfun=vfun):
                xt1, xt2, xd1, xd2 = y_
                v = vfun(t_)
                x1 = xt1 + xd1
                return [xt2, -(xt2 + xd2) - x1 * x1 * x1 + u - v, xd2, v]

            sol = solve_ivp(rhs, (t, t_end), y, events=events, **kw)
            if not sol.success:
                raise RuntimeError(f"solve_ivp failed at t={t}: {sol.message}")
            if held is not None and math.isnan(t_first_entry) and len(sol.t_events[1]):
                t_first_entry = float(sol.t_events[1][0])
            if sol.status == 1 and len(sol.t_events[0]):
                te = float(sol.t_events[0][0])
                ye = sol.y_events[0][0].copy()
                if held is None:
                    fire(te, ye, vfun(te), "t0")
                else:
                    v_e = vfun(te)
                    h_e = math.hypot(ye[0], ye[1]) - R_TRIG
                    g_e = g_trigger(ye, v_e)
                    fire(te, ye, v_e, "trigger" if g_e <= h_e else "exit")
                t, y = te, ye
            else:
                t, y = float(sol.t[-1]), sol.y[:, -1].copy()
                break
        if max_events is not None and len(event_times) >= max_events:
            break

    et = np.array(event_times)
    n = len(et)
    if not math.isnan(t_first_entry):
        n_before = int(np.sum(et < t_first_entry))
        rate_before = n_before / t_first_entry if t_first_entry > 0 else math.nan
    else:
        n_before, rate_before = n, math.nan
    return dict(
        case=case, x0=x0, phase=phi, horizon=T, constant_L=constant_L,
        event_times=et, n_events=n, event_kinds=list(event_kinds),
        t0=float(et[0]) if n else math.nan,
        t_first_entry=t_first_entry, n_events_before_entry=n_before,
        min_inter_event=float(np.diff(et).min()) if n > 1 else math.nan,
        rate_overall=n / T, rate_before_entry=rate_before,
        xt_norm_at_events=np.array(xt_norms), L_final=L_cur, xt_final=y[:2].copy(),
        xd0=xd0, wall_time=time.perf_counter() - wall0,
    )


if __name__ == "__main__":  # quick validation run against the paper's numbers
    import sys

    T = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    for case in ("case1", "case2"):
        for const in (False, True):
            if const and case == "case2":
                continue
            res = simulate_reference(case, DEFAULT_X0, 0.0, T, constant_L=const)
            print(f"{case} constant_L={const}: n={res['n_events']} "
                  f"min_dt={res['min_inter_event']:.5f} rate={res['rate_overall']:.2f} Hz "
                  f"entry={res['t_first_entry']:.4f} n_before={res['n_events_before_entry']} "
                  f"rate_before={res['rate_before_entry']:.2f} Hz "
                  f"kinds={ {k: res['event_kinds'].count(k) for k in set(res['event_kinds'])} } "
                  f"wall={res['wall_time']:.1f}s", flush=True)
