"""How ``L_i`` is chosen at each event: the ``L`` policies (Remark rem:Li)."""

from __future__ import annotations

import jax.numpy as jnp

L_POLICIES = ("adaptive", "constant")


def next_L(policy: str, L_prev, L_here):
    """``L_i`` for ``i >= 1`` from ``L_{i-1}`` and ``L_here = L(||xt(t_i)||)`` (eqn:lip_gamma).

    - ``"adaptive"`` (Remark rem:Li): ``L_i = min(L_{i-1}, L(||xt(t_i)||))`` componentwise;
    - ``"constant"``: ``L_i = L_{i-1} = L_0``.

    At ``t_0`` both policies take ``L_0 = L(||xt(t_0)||)`` (:func:`event_L`). Applied to upper
    bounds (``L_prev >= L_{i-1}``, ``L_here >= L(||xt(t_i)||)``) it returns an upper bound of
    ``L_i``: both rules are monotone in their arguments.
    """
    if policy == "adaptive":
        return jnp.minimum(L_prev, L_here)
    if policy == "constant":
        return L_prev
    raise ValueError(f"L policy must be one of {L_POLICIES}, got {policy!r}")


def event_L(policy: str, started, L_prev, L_here):
    """``L_i`` at an event: ``L_0 = L_here`` at the first (``started`` false), else
    :func:`next_L`."""
    return jnp.where(started, next_L(policy, L_prev, L_here), L_here)
