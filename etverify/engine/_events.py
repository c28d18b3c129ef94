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


def _quadratic_roots(A, B, C):
    """The two roots of ``A t^2 + B t + C`` (the stable pair of formulas), each replaced by 0.5
    where it is not a real number in (0, 1); a linear or constant polynomial included."""
    disc = B * B - 4.0 * A * C
    sq = jnp.sqrt(jnp.maximum(disc, 0.0))
    big = -0.5 * (B + jnp.where(B >= 0, sq, -sq))  # no cancellation
    quadratic = jnp.abs(A) > 1e-300
    r1 = jnp.where(quadratic, big / jnp.where(quadratic, A, 1.0),
                   -C / jnp.where(B == 0, 1.0, B))
    r2 = jnp.where(quadratic & (big != 0), C / jnp.where(big == 0, 1.0, big), 0.5)
    real = (disc >= 0) | ~quadratic

    def inside(r):
        return jnp.where(real & jnp.isfinite(r) & (r > 0) & (r < 1), r, 0.5)

    return inside(r1), inside(r2)


# Iterations of the root search on a monotone piece of a cubic: bisections first (the bracket
# shrinks to 1/16 of the piece whatever the cubic), then Newton steps kept in the bracket
# (quadratic convergence to a simple root: ~1e-16 of the step from there).
_ROOT_BISECTIONS = 4
_ROOT_NEWTON = 6


def _cubic_roots(a, b, m0, c0):
    """The real roots in (0, 1) of ``((a t + b) t + m0) t + c0``, one per monotone piece
    (between 0, its critical points and 1), 0.5 on a piece without a sign change."""
    k1, k2 = _quadratic_roots(3.0 * a, 2.0 * b, m0)
    k1 = jnp.where(k1 == 0.5, 1.0, k1)  # a missing critical point: the piece is empty
    k2 = jnp.where(k2 == 0.5, 1.0, k2)
    ends = [jnp.zeros_like(a), jnp.minimum(k1, k2), jnp.maximum(k1, k2), jnp.ones_like(a)]

    def p(t):
        return ((a * t + b) * t + m0) * t + c0

    roots = []
    for lo, hi in zip(ends[:-1], ends[1:]):
        f_lo, f_hi = p(lo), p(hi)
        change = (f_lo < 0) != (f_hi < 0)
        rising = f_lo < 0  # on a monotone piece: the sign of f below the root
        for _ in range(_ROOT_BISECTIONS):
            mid = 0.5 * (lo + hi)
            below = (p(mid) < 0) == rising
            lo, hi = jnp.where(below, mid, lo), jnp.where(below, hi, mid)
        t = 0.5 * (lo + hi)
        for _ in range(_ROOT_NEWTON):
            f = p(t)
            below = (f < 0) == rising
            lo, hi = jnp.where(below, t, lo), jnp.where(below, hi, t)
            df = (3.0 * a * t + 2.0 * b) * t + m0
            step = t - f / jnp.where(df == 0, 1.0, df)
            t = jnp.where(f == 0, t, jnp.where((step >= lo) & (step <= hi), step,
                                               0.5 * (lo + hi)))
        roots.append(jnp.where(change & (t > 0) & (t < 1), t, 0.5))
    return jnp.stack(roots)


def _hermite_suspect(c0, d0, c1, d1, tau, side=None, second: bool = False):
    """Where the cubic Hermite interpolants of (h1, h2, s) over a step suggest ``c >= 0``.

    ``c0, c1``: component values at the step's ends; ``d0, d1``: their time derivatives.
    Returns ``(suspect, theta)`` with ``theta`` in (0, 1) a candidate point of interpolated
    ``c = max(min(h1, h2), s) >= 0`` if there is one.

    The candidates hold a maximiser of the interpolated ``c`` over the open step: a local
    maximum of ``max(min(p1, p2), p3)`` (``p`` the components' cubics) is a local maximum of
    ``p3``, of ``p1`` or of ``p2`` (their critical points) or a point where ``p1 = p2`` (the
    roots of the cubic ``p1 - p2``: a window where the trigger rises through 0 just as
    ``||xt|| - r`` falls through it peaks there, however short it is). So ``suspect`` is
    whether the interpolated ``c`` reaches 0 inside the step, up to the roots' accuracy
    (:func:`_cubic_roots`, ~1e-16 of the step). The first candidates, tried first (the probe
    point where they suffice), are the critical points (the textbook formula), the middle of
    the window between the roots of the ``h1`` and ``h2`` cubics (a linear guess and 2 Newton
    steps each) and the midpoint; the roots of ``p1 - p2`` and the critical points from the
    stable formulas (:func:`_quadratic_roots`) follow. ``side`` (rules with state: the sign of
    ``||xt|| - r`` at the step's start, 0 if not watched): also where ``h2 = ||xt|| - r``
    changes sign and back within the step (a grazing exit from or entry into the r-ball, a
    kink of the rule's rate that the end values of the kink component cannot show; the
    critical points of its cubic are candidates).

    ``second``: also return ``theta2``, the candidate whose interpolated components clear 0 by
    the largest margin relative to each component's size over the step (``|c0| + |c1| +
    tau (|d0| + |d1|)``), where that one has ``c >= 0`` too, else ``theta``. ``theta`` is the
    point of largest interpolated ``c``, which can lie where one component only just crosses
    0 and the interpolant's error (~1e-3 of the component over a step) decides the sign; the
    engine probes ``theta2`` after a false alarm at ``theta``.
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
    first = jnp.concatenate([crit(a, b, m0).reshape(-1), jnp.stack([cross, 0.5])])
    # then: the roots of p1 - p2, and the critical points again from the stable formulas
    # (the ones above lose digits where a cubic is nearly a parabola, as over a graze)
    equal = jnp.concatenate([
        _cubic_roots(a[0] - a[1], b[0] - b[1], m0[0] - m0[1], c0[0] - c0[1]),
        jnp.stack(_quadratic_roots(3.0 * a, 2.0 * b, m0)).reshape(-1)])

    def interp(th):
        return ((a * th + b) * th + m0) * th + c0

    def value(vals):
        cval = jnp.maximum(jnp.minimum(vals[:, 0], vals[:, 1]), vals[:, 2])
        if side is not None:
            cval = jnp.maximum(cval, jnp.where(side != 0, -side * vals[:, 1], -1.0))
        return cval

    def best_of(thetas, cval):
        best = jnp.argmax(cval)
        return cval[best] >= 0.0, thetas[best]

    # the interpolants at every candidate, once: the second point reads the same values
    vals_first, vals_equal = jax.vmap(interp)(first), jax.vmap(interp)(equal)  # (k, 3)
    cval_first, cval_equal = value(vals_first), value(vals_equal)
    (hit_first, theta_first) = best_of(first, cval_first)
    (hit_equal, theta_equal) = best_of(equal, cval_equal)
    suspect = hit_first | hit_equal
    theta = jnp.where(hit_first, theta_first, theta_equal)
    if not second:
        return suspect, theta
    thetas = jnp.concatenate([first, equal])
    vals = jnp.concatenate([vals_first, vals_equal])
    size = jnp.abs(c0) + jnp.abs(c1) + tau * (jnp.abs(d0) + jnp.abs(d1))
    rel = value(vals / jnp.where(size > 0, size, 1.0))
    rel = jnp.where(jnp.concatenate([cval_first, cval_equal]) >= 0.0, rel, -jnp.inf)
    theta2 = thetas[jnp.argmax(rel)]
    return suspect, theta, jnp.where(suspect & (jnp.max(rel) >= 0.0), theta2, theta)
