"""Fixed-step integrators used by the rollout engine."""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp


def rk4_step(rhs: Callable[[jnp.ndarray], jnp.ndarray], y, tau, k1=None):
    """One classical Runge-Kutta step of size ``tau`` from ``y`` (``k1 = rhs(y)`` may be given).

    Partial steps (event location) re-integrate from the step's start with a smaller ``tau``,
    so every state the engine reports is an RK4 solution, never an interpolation.
    """
    if k1 is None:
        k1 = rhs(y)
    k2 = rhs(y + (0.5 * tau) * k1)
    k3 = rhs(y + (0.5 * tau) * k2)
    k4 = rhs(y + tau * k3)
    return y + (tau / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
