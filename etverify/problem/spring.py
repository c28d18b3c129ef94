"""The paper's example (section sec:sim, eqn:nonlin_spring): a nonlinear spring tracking xd.

``f(x, u) = A x + [0; -x1^3] + B u``, reference ``xd1' = xd2, xd2' = v``, controller
``gamma(xi) = K xt + v + (xt1 + xd1)^3 + xd2``. Two references (docs/theory.md section 6):

- ``case1``: ``v(t) = -sin(t)``, ``[xd1, xd2](0) = [pi/3, 1]`` (Theorem thm:vdot_bound);
- ``case2``: ``v(t) = -sin(t)`` rounded to the nearest multiple of 0.1, ties to the higher value
  while ``-sin`` rises and the lower while it falls, ``[xd1, xd2](0) = [1, 1.003]``
  (Theorem thm:v_jump_dwell, ``c = 0``, ``J_v = 0.1``).

Both generate ``v`` from the harmonic oscillator ``w = [-sin(t + phi), -cos(t + phi)]``,
``w' = [w2, -w1]``, so the hot loop never calls a trigonometric function; Case II's jumps are
the crossings of ``w1`` through odd multiples of 0.05.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from etverify.errors import InputError
from etverify.problem._lyapunov import quadratic_lyapunov, trigger_weight_scale
from etverify.problem._sums import ordered_sum, small_matvec
from etverify.problem._types import Problem, Reference

A = np.array([[0.0, 1.0], [0.0, -1.0]])
B = np.array([0.0, 1.0])
QUANTUM = 0.1  # Case II: v takes values in {0, +-0.1, +-0.2, ...}


def reference_dynamics(xd, v):
    """``xd1' = xd2``, ``xd2' = v``."""
    return jnp.stack([xd[1], v[0]])


def oscillator(w):
    """``w = [-sin(t+phi), -cos(t+phi)]`` solves ``w' = [w2, -w1]``."""
    return jnp.stack([w[1], -w[0]])


def oscillator_initial(phase):
    return jnp.stack([-jnp.sin(phase), -jnp.cos(phase)])


# ---------------------------------------------------------------- Case I: smooth v = -sin t


def _case1_initial(phase):
    phase = jnp.asarray(phase, dtype=jnp.float64)
    # xd2 = cos t, xd1 = pi/3 + sin t solve the reference with v = -sin t from [pi/3, 1].
    xd0 = jnp.stack([math.pi / 3 + jnp.sin(phase), jnp.cos(phase)])
    return xd0, oscillator_initial(phase), jnp.zeros((), jnp.float64)


CASE1 = Reference(
    name="case1",
    description="v(t) = -sin(t), [xd1, xd2](0) = [pi/3, 1] (smooth input, Theorem 1)",
    dynamics=reference_dynamics,
    exo_dynamics=oscillator,
    exo_output=lambda w, mode: w[:1],
    initial=_case1_initial,
    bounds=(np.array([math.pi / 3 - 1, -1.0, -1.0]), np.array([math.pi / 3 + 1, 1.0, 1.0])),
    exo_bounds=(np.array([-1.0, -1.0]), np.array([1.0, 1.0])),
)


# ----------------------------------------------------- Case II: v = -sin t quantized to 0.1


def quantized_level(w1, w2):
    """Index ``k`` of the nearest multiple of 0.1 to ``w1 = -sin t``; ties by direction.

    At an odd multiple of 0.05 the higher value is taken while ``-sin t`` rises
    (``w1' = w2 >= 0``) and the lower while it falls.
    """
    x = w1 / QUANTUM
    return jnp.where(w2 >= 0, jnp.floor(x + 0.5), jnp.ceil(x - 0.5))


def _case2_switch(w, mode):
    # Negative strictly inside the current level's interval ((k-1/2) q, (k+1/2) q).
    upper = (mode + 0.5) * QUANTUM
    lower = (mode - 0.5) * QUANTUM
    return jnp.maximum(w[0] - upper, lower - w[0])


def _case2_next_mode(w, mode):
    return jnp.where(w[0] >= (mode + 0.5) * QUANTUM, mode + 1.0, mode - 1.0)


CASE2_XD0 = np.array([1.0, 1.003])


def _case2_schedule():
    """Breakpoints of the quantized input over one period and the exact reference state there.

    Between jumps ``v`` is constant, so ``xd2`` is linear and ``xd1`` quadratic: the reference
    at any time is a closed-form function of the time since the last breakpoint.
    """
    period = 2 * math.pi
    times = [0.0, period]
    for j in range(-10, 10):  # thresholds (j + 1/2) * 0.1 strictly inside (-1, 1)
        level = (j + 0.5) * QUANTUM
        t1 = math.asin(-level) % period  # -sin t = level
        t2 = (math.pi - math.asin(-level)) % period
        times += [t1, t2]
    times = np.unique(np.array(times))
    mids = 0.5 * (times[:-1] + times[1:])
    values = QUANTUM * np.round(-np.sin(mids) / QUANTUM)
    start = times[:-1]
    lengths = np.diff(times)
    xd2 = np.empty_like(start)
    xd1 = np.empty_like(start)
    x1, x2 = CASE2_XD0
    for i, (dt, v) in enumerate(zip(lengths, values)):
        xd1[i], xd2[i] = x1, x2
        x1, x2 = x1 + x2 * dt + 0.5 * v * dt * dt, x2 + v * dt
    drift_xd2 = x2 - CASE2_XD0[1]
    drift_xd1 = x1 - CASE2_XD0[0]
    return start, values, xd1, xd2, drift_xd1, drift_xd2


_C2_START, _C2_VALUES, _C2_XD1, _C2_XD2, _C2_DRIFT1, _C2_DRIFT2 = _case2_schedule()
# The quantizer is odd-symmetric over a period, so xd2 is periodic and xd1 drifts linearly.
assert abs(_C2_DRIFT2) < 1e-12


def _case2_initial(phase):
    phase = jnp.asarray(phase, dtype=jnp.float64)
    period = 2 * math.pi
    periods = jnp.floor(phase / period)
    rem = phase - periods * period
    idx = jnp.clip(jnp.searchsorted(jnp.asarray(_C2_START), rem, side="right") - 1,
                   0, len(_C2_START) - 1)
    dt = rem - jnp.asarray(_C2_START)[idx]
    v = jnp.asarray(_C2_VALUES)[idx]
    x2 = jnp.asarray(_C2_XD2)[idx]
    x1 = jnp.asarray(_C2_XD1)[idx] + periods * _C2_DRIFT1
    xd0 = jnp.stack([x1 + x2 * dt + 0.5 * v * dt * dt, x2 + v * dt])
    w0 = oscillator_initial(phase)
    return xd0, w0, quantized_level(w0[0], w0[1])


def _case2_dwell_time() -> float:
    """Smallest gap between consecutive jumps of the quantized input (T_v of (A5))."""
    jumps = _C2_START[1:]  # breakpoints other than t = 0, one period
    gaps = np.diff(np.concatenate([jumps, [jumps[0] + 2 * math.pi]]))
    return float(gaps.min())


def _case2_bounds(horizon: float = 2 * math.pi + 20.0, spacing: float = 1e-4):
    """A box for ``[xd; v]`` over ``t`` in ``[0, horizon]`` (phases in [0, 2 pi) and a 20 s run).

    Sampled at ``spacing``; since ``|xd'| <= 1.1`` between samples, widening by 1e-3 > 1.1 *
    spacing makes the box contain every point, not only the samples.
    """
    t = np.arange(0.0, horizon + spacing, spacing)
    xd = np.asarray(_case2_initial_np(t))
    margin = 1e-3
    lo = np.array([xd[0].min() - margin, xd[1].min() - margin, -1.0])
    hi = np.array([xd[0].max() + margin, xd[1].max() + margin, 1.0])
    return lo, hi


def _case2_initial_np(t):
    period = 2 * math.pi
    periods = np.floor(t / period)
    rem = t - periods * period
    idx = np.clip(np.searchsorted(_C2_START, rem, side="right") - 1, 0, len(_C2_START) - 1)
    dt = rem - _C2_START[idx]
    v = _C2_VALUES[idx]
    x2 = _C2_XD2[idx]
    x1 = _C2_XD1[idx] + periods * _C2_DRIFT1
    return x1 + x2 * dt + 0.5 * v * dt * dt, x2 + v * dt


CASE2 = Reference(
    name="case2",
    description="v(t) = -sin(t) quantized to multiples of 0.1, [xd1, xd2](0) = [1, 1.003] "
    "(piecewise-constant input, Theorem 3)",
    dynamics=reference_dynamics,
    exo_dynamics=oscillator,
    exo_output=lambda w, mode: jnp.reshape(QUANTUM * mode, (1,)),
    initial=_case2_initial,
    bounds=_case2_bounds(),
    exo_bounds=(np.array([-1.0, -1.0]), np.array([1.0, 1.0])),
    switch=_case2_switch,
    next_mode=_case2_next_mode,
    jump_size=QUANTUM,
    # The closest jumps are the crossings of 0.05 and 0.15 where -sin t is steepest.
    dwell_time=_case2_dwell_time(),
)


# ------------------------------------------------------------------------------ the problem


def make_spring(
    K=(-20.0, -20.0),
    H=((1.0, 0.0), (0.0, 1.0)),
    sigma: float = 0.95,
    r: float = 0.0154,
    d1: float = 2.5,
    x0=(5.0, -1.0),
    name: str = "spring",
) -> Problem:
    """The paper's spring example with its claimed ``L(R)`` (eqn:lip_gamma, section sec:sim).

    ``L(R) = [3 (mu + d1)^2 + |k1|; |k2|; 3 (mu + d1)^2; 1; 1]`` with ``mu = mu(R)``; the
    trigger is then ``W_i^T |e| >= ||xt||`` with ``W_i = 2 ||P B|| L_i / (sigma a)``.
    """
    K = np.asarray(K, dtype=np.float64).reshape(-1)
    if K.shape != (2,) or not np.all(np.isfinite(K)):
        raise InputError("K", "2 finite gains k1,k2", K.tolist())
    A_tilde = A + np.outer(B, K)
    lyap = quadratic_lyapunov(A_tilde, np.asarray(H, dtype=np.float64), B, field_name="K")
    k1, k2 = float(K[0]), float(K[1])
    # numpy constants: defining a problem creates no JAX array (JAX may not be set up yet)
    K_j, A_j, B_j = K, A, B

    def plant(x, u):
        return small_matvec(A_j, x) + jnp.stack([0.0 * x[0], -x[0] ** 3]) + B_j * u[0]

    def controller(xi):
        xt, xd, v = xi[0:2], xi[2:4], xi[4:5]
        return jnp.reshape(ordered_sum(K_j * xt) + v[0] + (xt[0] + xd[0]) ** 3 + xd[1], (1,))

    def lipschitz(R):
        mu = lyap.mu(R)
        cubic = 3.0 * (mu + d1) ** 2
        one = jnp.ones_like(cubic)
        return jnp.stack([cubic + abs(k1), abs(k2) * one, cubic, one, one])

    return Problem(
        name=name,
        n=2,
        m=1,
        q=1,
        plant=plant,
        controller=controller,
        lyapunov=lyap,
        lipschitz=lipschitz,
        sigma=float(sigma),
        r=float(r),
        x0=np.asarray(x0, dtype=np.float64),
        references={"case1": CASE1, "case2": CASE2},
        description="nonlinear spring x'' = -x' - x^3 + u tracking xd'' = v (section sec:sim)",
        trigger_weight_scale=trigger_weight_scale(lyap, float(sigma)),
        # a force on the mass (docs/perturbation.md): x2' = ... + u + w
        disturbance_matrix=np.array([[0.0], [1.0]]),
    )


SPRING = make_spring()
