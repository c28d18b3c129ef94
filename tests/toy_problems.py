"""Small problems with closed-form behaviour, for testing the engine against exact answers."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from etverify.problem import Lyapunov, Problem, Reference

A_SCALE = 1.0  # alpha3(s) = s^2
B_SCALE = 2.0  # beta(s) = 2 s


def _scalar_lyapunov() -> Lyapunov:
    return Lyapunov(
        V=lambda xt: jnp.sum(xt ** 2),
        alpha1=lambda s: s ** 2,
        alpha2=lambda s: s ** 2,
        alpha3=lambda s: A_SCALE * s ** 2,
        beta=lambda s: B_SCALE * s,
        alpha1_inv=jnp.sqrt,
        alpha2_inv=jnp.sqrt,
    )


# A still reference: xd' = 0, v = 0 from a constant one-state exosystem.
STILL = Reference(
    name="still",
    description="xd' = 0, v = 0",
    dynamics=lambda xd, v: 0.0 * xd,
    exo_dynamics=lambda w: 0.0 * w,
    exo_output=lambda w, mode: w[:1] * 0.0,
    initial=lambda phase: (jnp.zeros(1), jnp.zeros(1), jnp.zeros(())),
    bounds=(np.zeros(2), np.zeros(2)),
    exo_bounds=(np.zeros(1), np.zeros(1)),
)


def integrator_problem(k: float = 2.0, L1: float = 3.0, sigma: float = 0.5, r: float = 0.05,
                       x0: float = 1.0) -> Problem:
    """``x' = u``, ``u = -k xt`` held between events, ``xd = 0``: straight-line segments.

    With ``e = k xt_i tau`` the trigger ``L1 |e| >= sigma alpha3 / beta = (sigma/2) |xt|``
    fires after ``tau* = c / (k (L1 + c))``, ``c = sigma / 2``, every time, and
    ``|xt|`` shrinks by ``1 - k tau*`` per event (RK4 is exact on these segments).
    """
    return Problem(
        name="integrator", n=1, m=1, q=1,
        plant=lambda x, u: u,
        controller=lambda xi: -k * xi[:1],
        lyapunov=_scalar_lyapunov(),
        lipschitz=lambda R: jnp.stack([L1 + 0.0 * R, 1.0 + 0.0 * R, 1.0 + 0.0 * R]),
        sigma=sigma, r=r, x0=np.array([x0]),
        references={"still": STILL},
    )


def graze_problem(r: float = 0.1, depth: float = 1e-9) -> Problem:
    """No control and ``xd = A sin t``: ``||xt|| = A |sin t|`` with ``A = r + depth``.

    ``||xt||`` exceeds ``r`` only in a window of width ~``2 sqrt(2 depth / r)`` around
    ``t = pi/2``, far shorter than one step for a small ``depth``: t_0 is ``asin(r / A)``.
    """
    amplitude = r + depth
    sine = Reference(
        name="sine",
        description="xd = A sin t",
        dynamics=lambda xd, v: amplitude * v,
        exo_dynamics=lambda w: jnp.stack([w[1], -w[0]]),  # w = [sin t, cos t]
        exo_output=lambda w, mode: w[1:2],
        initial=lambda phase: (amplitude * jnp.sin(jnp.reshape(phase, (1,))),
                               jnp.stack([jnp.sin(phase), jnp.cos(phase)]), jnp.zeros(())),
        bounds=(np.array([-amplitude, -1.0]), np.array([amplitude, 1.0])),
        exo_bounds=(-np.ones(2), np.ones(2)),
    )
    return Problem(
        name="graze", n=1, m=1, q=1,
        plant=lambda x, u: 0.0 * u,
        controller=lambda xi: 0.0 * xi[:1],
        lyapunov=_scalar_lyapunov(),
        lipschitz=lambda R: jnp.stack([1.0 + 0.0 * R, 1.0 + 0.0 * R, 1.0 + 0.0 * R]),
        sigma=0.5, r=r, x0=np.array([0.0]),
        references={"sine": sine},
    )


def blowup_problem() -> Problem:
    """``x' = x^2`` from ``x(0) = 1``: finite escape at ``t = 1`` (for the divergence flag)."""
    return integrator_problem().replace(name="blowup", plant=lambda x, u: x ** 2 + 0.0 * u)
