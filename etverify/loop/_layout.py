"""The layout of ``xi = [xt; xd; v]`` (eqn:u) and of the states the closed loop integrates."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp


class Layout(NamedTuple):
    """Where each part of ``xi`` and of an integrated state sits.

    ``xi = [xt; xd; v]`` has length ``dim = 2 n + q`` (eqn:u); the error
    ``e = xi(t_i) - xi`` (eqn:edef) and the Lipschitz vector ``L`` of eqn:lip_gamma use the
    same order. The closed loop is
    integrated in one of two coordinates, both ``[a; xd; w]`` followed by ``extra`` entries of
    trigger state (0 for the static rule of eqn:trig_con):

    - the engine's ``y = [x; xd; w]`` (``a`` the plant state);
    - certify's ``z = [xt; xd; w]`` (``a`` the tracking error ``xt = x - xd``).

    ``w`` is the exosystem's state, ``v = exo_output(w, mode)``. A perturbed loop
    (docs/perturbation.md) has ``clock = 1``: one more entry, the time ``t`` (``t' = 1``),
    after everything else, since its signals are functions of time.
    """

    n: int
    q: int
    extra: int = 0
    clock: int = 0

    @property
    def dim(self) -> int:
        """Length of ``xi``, ``e`` and ``L``: ``2 n + q``."""
        return 2 * self.n + self.q

    def split(self, xi):
        """``xi -> (xt, xd, v)``."""
        n = self.n
        return xi[:n], xi[n:2 * n], xi[2 * n:]

    def join(self, xt, xd, v):
        """``(xt, xd, v) -> xi``."""
        return jnp.concatenate([xt, xd, v])

    def split_state(self, y):
        """An integrated state ``[a; xd; w; eta] -> (a, xd, w)`` (``eta``: see
        :meth:`trigger_state`)."""
        n = self.n
        if self.clock:
            return y[:n], y[n:2 * n], y[2 * n:y.shape[-1] - self.extra - self.clock]
        if self.extra == 0:
            return y[:n], y[n:2 * n], y[2 * n:]
        return y[:n], y[n:2 * n], y[2 * n:-self.extra]

    def trigger_state(self, y):
        """The trigger's state ``eta``: the last ``extra`` entries before the clock (empty for
        ``extra = 0``)."""
        if self.clock:
            end = y.shape[-1] - self.clock
            return y[end - self.extra:end]
        return y[y.shape[-1] - self.extra:]

    def time(self, y):
        """The clock entry ``t`` of a perturbed loop's state."""
        return y[y.shape[-1] - 1]

    def join_state(self, a, xd, w, eta=None):
        """``(a, xd, w[, eta]) -> [a; xd; w; eta]`` (``eta`` only with ``extra > 0``; a clock
        starting at 0 with ``clock = 1``)."""
        parts = [a, xd, w] + ([eta] if self.extra else [])
        if self.clock:
            parts.append(jnp.zeros((1,), jnp.float64))
        if len(parts) == 3:
            return jnp.concatenate([a, xd, w])
        return jnp.concatenate(parts)
