"""The event function ``c = max(min(h1, h2), s)``, its rate, and the step's cubic Hermite
interpolant (the in-step probe and the locator's first trial).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _event_value(comp):
    """``c = max(min(h1, h2), s)``: >= 0 when the trigger holds or the input switches."""
    return jnp.maximum(jnp.minimum(comp[0], comp[1]), comp[2])


def _event_rate(comp, dcomp):
    """Time derivative of ``c = max(min(h1, h2), s)`` along its active branch."""
    m = jnp.minimum(comp[0], comp[1])
    dm = jnp.where(comp[0] <= comp[1], dcomp[0], dcomp[1])
    return jnp.where(comp[2] >= m, dcomp[2], dm)


def _hermite_cubic(c0, d0, c1, d1, tau):
    """Coefficients ``(a, b, m0)`` of the cubic Hermite interpolant over a step as a function
    of ``theta`` in [0, 1]: ``((a theta + b) theta + m0) theta + c0`` (``m0 = tau d0``)."""
    m0, m1 = tau * d0, tau * d1
    return 2.0 * (c0 - c1) + m0 + m1, 3.0 * (c1 - c0) - 2.0 * m0 - m1, m0


def _cubic_newton(a, b, m0, c0, theta, steps: int):
    """``steps`` Newton steps towards a root of the cubic from ``theta``, kept in [0, 1]."""
    for _ in range(steps):
        p = ((a * theta + b) * theta + m0) * theta + c0
        dp = (3.0 * a * theta + 2.0 * b) * theta + m0
        theta = jnp.clip(theta - p / jnp.where(dp == 0, 1.0, dp), 0.0, 1.0)
    return theta


def _hermite_root(c0, d0, c1, d1, tau):
    """Where, as a fraction of the step, the cubic Hermite interpolant of
    ``c = max(min(h1, h2), s)`` first reaches 0 over a step whose end has ``c >= 0``.

    ``c0, c1``: the components ``(h1, h2, s)`` at the step's ends; ``d0, d1``: their time
    derivatives. Each component's crossing is its cubic's root from the linear guess and three
    Newton steps (0 if it is already >= 0 at the start, 1 if it never crosses); ``min(h1, h2)``
    reaches 0 at the later crossing of the two, ``c`` at the earlier of that and ``s``'s.
    """
    a, b, m0 = _hermite_cubic(c0, d0, c1, d1, tau)
    rises = (c0 < 0.0) & (c1 >= 0.0)
    theta = _cubic_newton(a, b, m0, c0, jnp.where(rises, c0 / jnp.where(rises, c0 - c1, 1.0),
                                                  0.5), 3)
    crossing = jnp.where(c0 >= 0.0, 0.0, jnp.where(rises, theta, 1.0))
    return jnp.clip(jnp.minimum(jnp.maximum(crossing[0], crossing[1]), crossing[2]), 0.0, 1.0)


def _hermite_suspect(c0, d0, c1, d1, tau, side=None):
    """Where the cubic Hermite interpolants of (h1, h2, s) over a step suggest ``c >= 0``.

    ``c0, c1``: component values at the step's ends; ``d0, d1``: their time derivatives.
    Returns ``(suspect, theta)`` with ``theta`` in (0, 1) the candidate point of largest
    interpolated ``c``. Candidates: the interior critical points of each cubic (where a graze
    peaks), the middle of the window between the roots of the ``h1`` and ``h2`` cubics (where
    one rises through 0 as the other falls) and the midpoint. ``side`` (rules with state: the
    sign of ``||xt|| - r`` at the step's start, 0 if not watched): also where ``h2 = ||xt|| -
    r`` changes sign and back within the step (a grazing exit from or entry into the r-ball,
    a kink of the rule's rate that the end values of the kink component cannot show).
    """
    a, b, m0 = _hermite_cubic(c0, d0, c1, d1, tau)

    def crit(a, b, c):
        # roots of 3 a t^2 + 2 b t + c
        disc = b * b - 3.0 * a * c
        sq = jnp.sqrt(jnp.maximum(disc, 0.0))
        small = jnp.abs(a) < 1e-300
        a_safe = jnp.where(small, 1.0, a)
        r1 = jnp.where(small, -c / jnp.where(b == 0, 1.0, 2.0 * b), (-b + sq) / (3.0 * a_safe))
        r2 = jnp.where(small, 0.5, (-b - sq) / (3.0 * a_safe))
        ok = disc >= 0
        r1 = jnp.where(ok & (r1 > 0) & (r1 < 1), r1, 0.5)
        r2 = jnp.where(ok & (r2 > 0) & (r2 < 1), r2, 0.5)
        return jnp.stack([r1, r2])

    # The window where both h1 >= 0 and h2 >= 0 when one rises through 0 as the other falls
    # (the trigger reaching ||xt|| just as ||xt|| falls to r): neither cubic need have a
    # critical point there, and the two may differ in scale by orders of magnitude, so the
    # candidate is the middle of the window between their roots (linear guess + 2 Newton steps).
    def nonneg_interval(j):
        p_end = a[j] + b[j] + m0[j] + c0[j]
        change = (c0[j] < 0) != (p_end < 0)
        root = _cubic_newton(a[j], b[j], m0[j], c0[j], jnp.where(
            change, c0[j] / jnp.where(change, c0[j] - p_end, 1.0), 0.5), 2)
        lo = jnp.where(c0[j] >= 0, 0.0, jnp.where(p_end >= 0, root, 1.0))
        hi = jnp.where(c0[j] >= 0, jnp.where(p_end >= 0, 1.0, root), 1.0)
        return lo, hi

    (lo1, hi1), (lo2, hi2) = nonneg_interval(0), nonneg_interval(1)
    cross = 0.5 * (jnp.maximum(lo1, lo2) + jnp.minimum(hi1, hi2))
    cross = jnp.clip(cross, 1e-6, 1.0 - 1e-6)
    thetas = jnp.concatenate([crit(a, b, m0).reshape(-1), jnp.stack([cross, 0.5])])

    def interp(th):
        return ((a * th + b) * th + m0) * th + c0

    vals = jax.vmap(interp)(thetas)  # (n_candidates, 3)
    cval = jnp.maximum(jnp.minimum(vals[:, 0], vals[:, 1]), vals[:, 2])
    if side is not None:
        cval = jnp.maximum(cval, jnp.where(side != 0, -side * vals[:, 1], -1.0))
    best = jnp.argmax(cval)
    return cval[best] >= 0.0, thetas[best]
