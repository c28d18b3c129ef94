"""Enclosures of elementary functions (exp, log, tanh, sin, ...) and of reductions (sums, dots,
norms) over intervals.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from etverify.bounds._interval_ops import Interval, as_interval, hi, integer_pow, lo, mul, sqrt
from etverify.bounds._rounding import (
    EPS,
    HALF_PI_HI,
    HALF_PI_LO,
    LN2_HI,
    LN2_LO,
    PAD_ULPS,
    PI_HI,
    PI_LO,
    TINY,
    TRIG_MAX_ARG,
    TWO_PI_LO,
    _is_float,
    add_down,
    add_up,
    pad_down,
    pad_up,
    round_down,
    round_up,
)

# --------------------------------------------------------------------- transcendentals


def _monotone_increasing(fn, a, low_clamp=None, high_clamp=None, absolute=0.0) -> Interval:
    a = as_interval(a)
    low = pad_down(fn(a.lower), absolute=absolute)
    high = pad_up(fn(a.upper), absolute=absolute)
    if low_clamp is not None:
        low = jnp.maximum(low, low_clamp)
        high = jnp.maximum(high, low_clamp)
    if high_clamp is not None:
        low = jnp.minimum(low, high_clamp)
        high = jnp.minimum(high, high_clamp)
    return Interval._raw(low, high)


def exp(a) -> Interval:
    return _monotone_increasing(jnp.exp, a, low_clamp=0.0)


def exp2(a) -> Interval:
    """``2**a = exp(a ln 2)``, with ``ln 2`` enclosed by two floats (``[LN2_LO, LN2_HI]``)."""
    return exp(mul(a, Interval(LN2_LO, LN2_HI)))


def expm1(a) -> Interval:
    return _monotone_increasing(jnp.expm1, a, low_clamp=-1.0)


# log x >= log(2^-1074) = -744.44... for every positive float x (subnormals included).
_LOG_MIN_POSITIVE_LO = -745.0


def log(a) -> Interval:
    """``log`` on the positive part; ``-inf`` lower end when ``a`` reaches 0.

    A positive lower end below the smallest normal number (a subnormal, which the CPU may read
    as 0) gets the bound ``log(2^-1074) > -745`` of every positive float.
    """
    a = as_interval(a)
    low = jnp.where(a.lower >= TINY, pad_down(jnp.log(jnp.maximum(a.lower, TINY))),
                    jnp.where(a.lower > 0, _LOG_MIN_POSITIVE_LO, -jnp.inf))
    high = jnp.where(a.upper > 0, pad_up(jnp.log(jnp.maximum(a.upper, TINY))), -jnp.inf)
    return Interval._raw(low, high)


# The float just above -1 is -(1 - 2^-53) = -1 + EPS/2 (exact): the smallest argument > -1.
_ABOVE_MINUS_ONE = -1.0 + EPS / 2


# XLA's log1p on the CPU is off by up to 129 ulps for arguments in about (-0.5, -0.3) (at
# -0.41421356, where 1 + a = 1/sqrt(2); measured against numpy's and mpmath's), more than the
# pad. Away from 0 the ends go through log(1 + a) with 1 + a rounded outward, log's own
# enclosure; on |a| <= 1/4, where 1 + a would drop a's digits, log1p itself is used (measured
# within 1 ulp there on 2e7 points, inside the pad).
_LOG1P_DIRECT = 0.25


def _log1p_lower(x):
    x = jnp.maximum(x, _ABOVE_MINUS_ONE)
    direct = pad_down(jnp.log1p(x))
    via_log = pad_down(jnp.log(jnp.maximum(round_down(1.0 + x), TINY)))
    return jnp.where(jnp.abs(x) <= _LOG1P_DIRECT, direct, via_log)


def _log1p_upper(x):
    x = jnp.maximum(x, _ABOVE_MINUS_ONE)
    direct = pad_up(jnp.log1p(x))
    via_log = pad_up(jnp.log(round_up(1.0 + x)))
    return jnp.where(jnp.abs(x) <= _LOG1P_DIRECT, direct, via_log)


def log1p(a) -> Interval:
    """``log(1 + a)`` on ``a > -1``; ``-inf`` lower end when ``a`` reaches -1."""
    a = as_interval(a)
    low = jnp.where(a.lower > -1, _log1p_lower(a.lower), -jnp.inf)
    high = jnp.where(a.upper > -1, _log1p_upper(a.upper), -jnp.inf)
    return Interval._raw(low, high)


def tanh(a) -> Interval:
    return _monotone_increasing(jnp.tanh, a, low_clamp=-1.0, high_clamp=1.0,
                                absolute=PAD_ULPS * TINY)


def arctan(a) -> Interval:
    """``arctan``, clamped to ``[-HALF_PI_HI, HALF_PI_HI]``, a float range that holds
    ``(-pi/2, pi/2)``."""
    return _monotone_increasing(jnp.arctan, a, low_clamp=-HALF_PI_HI, high_clamp=HALF_PI_HI)


def arctan2(y, x) -> Interval:
    """``atan2(y, x)`` over the box ``y x x``. Where the box avoids the branch cut
    ``{y = 0, x <= 0}`` (the origin included) the function is continuous there and monotone
    along every axis-parallel segment (``d/dy = x / (x^2 + y^2)``, ``d/dx = -y / (x^2 + y^2)``,
    each of one sign on such a segment), so its range is spanned by the four corners (each
    padded by ``PAD_ULPS``); a box meeting the cut gets ``[-pi, pi]`` (the jump from ``pi`` to
    ``-pi``). Clamped to ``[-PI_HI, PI_HI]``."""
    y, x = as_interval(y), as_interval(x)
    shape = jnp.broadcast_shapes(jnp.shape(y.lower), jnp.shape(x.lower))
    yl, yh = (jnp.broadcast_to(v, shape) for v in (y.lower, y.upper))
    xl, xh = (jnp.broadcast_to(v, shape) for v in (x.lower, x.upper))
    corners = jnp.stack([jnp.arctan2(yl, xl), jnp.arctan2(yl, xh),
                         jnp.arctan2(yh, xl), jnp.arctan2(yh, xh)])
    low = pad_down(jnp.min(corners, axis=0))
    high = pad_up(jnp.max(corners, axis=0))
    cut = (xl <= 0) & (yl <= 0) & (yh >= 0)
    bad = jnp.isnan(low) | jnp.isnan(high)  # a NaN end: nothing known but the range
    low = jnp.where(cut | bad, -PI_HI, jnp.maximum(low, -PI_HI))
    high = jnp.where(cut | bad, PI_HI, jnp.minimum(high, PI_HI))
    return Interval._raw(low, high)


def logistic(a) -> Interval:
    return _monotone_increasing(jax.nn.sigmoid, a, low_clamp=0.0, high_clamp=1.0,
                                absolute=PAD_ULPS * TINY)


def _contains_phase(lower, upper, offset):
    """Whether ``[lower, upper]`` may contain ``offset + 2 k pi`` for an integer ``k``.

    Decided with a relative margin, so that rounding can only make the answer "yes".

    Why the margin covers the rounding (``u = 2^-53``, ``|lower|, |upper| <= TRIG_MAX_ARG``, as
    :func:`_trig` ensures before trusting the answer): ``offset`` is the float ``o_f`` of an
    exact phase ``o`` in ``{0, +-pi/2, pi}`` with ``|o_f - o| <= 1.3e-16``, and
    ``TWO_PI_LO = 2 pi (1 + d2)``, ``|d2| <= u``. The computed ``t = fl(fl(x - o_f) / TWO_PI_LO)``
    of the exact ``t* = (x - o) / (2 pi)`` is ``(x - o_f)(1 + d1)(1 + d3) / (2 pi (1 + d2))``,
    so ``|t - t*| <= 2.1e-17 + 3.1 u |t*| < 1e-15 (1 + |t|)``. The margin, computed as
    ``>= 0.99e-9 (1 + |tl| + |tu|)``, exceeds both ends' errors by a factor of 10^5, and the
    additions ``tu + margin``, ``tl - margin`` lose at most ``u (|t| + margin)``. So if
    ``o + 2 k pi`` lies in ``[lower, upper]`` (``tl* <= k <= tu*``), then ``floor(tu + margin)
    >= k >= ceil(tl - margin)``: the answer is "yes". (floor and ceil are exact.)
    """
    two_pi = TWO_PI_LO
    tl = (lower - offset) / two_pi
    tu = (upper - offset) / two_pi
    margin = 1e-9 * (1.0 + jnp.abs(tl) + jnp.abs(tu))
    return jnp.floor(tu + margin) >= jnp.ceil(tl - margin)


def _trig(fn, a, max_offset, min_offset) -> Interval:
    a = as_interval(a)
    al, ah = a.lower, a.upper
    mag = jnp.maximum(jnp.abs(al), jnp.abs(ah))
    # absolute error of sin/cos after range reduction grows like |x| ulp
    absolute = PAD_ULPS * EPS * (1.0 + mag)
    yl, yh = fn(al), fn(ah)
    low = pad_down(jnp.minimum(yl, yh), absolute=absolute)
    high = pad_up(jnp.maximum(yl, yh), absolute=absolute)
    has_max = _contains_phase(al, ah, max_offset)
    has_min = _contains_phase(al, ah, min_offset)
    # a width >= 2 pi holds a full period (a float width >= TWO_PI_LO only widens more boxes)
    wide = ((ah - al) >= TWO_PI_LO) | (mag > TRIG_MAX_ARG) | ~jnp.isfinite(mag)
    high = jnp.where(has_max | wide, 1.0, jnp.minimum(high, 1.0))
    low = jnp.where(has_min | wide, -1.0, jnp.maximum(low, -1.0))
    return Interval._raw(low, high)


def sin(a) -> Interval:
    """``sin``: endpoint values padded, extrema included where ``pi/2 + 2k pi`` etc. may lie."""
    return _trig(jnp.sin, a, HALF_PI_LO, -HALF_PI_LO)


def cos(a) -> Interval:
    return _trig(jnp.cos, a, 0.0, PI_LO)


def power(a, b) -> Interval:
    """``a ** b``: integer-valued constant ``b`` exactly; otherwise ``exp(b log a)`` (a > 0)."""
    if not isinstance(b, Interval):
        bv = np.asarray(b)
        if bv.ndim == 0 and float(bv) == int(bv):
            return integer_pow(a, int(bv))
    return exp(mul(b, log(a)))


# ----------------------------------------------------------------------------- reductions


def sum_error_factor(n: int) -> float:
    """A float ``>= gamma_{n-1} (1 + gamma)`` with ``gamma_k = k u / (1 - k u)``, ``u = 2^-53``.

    Bounds ``|fl(sum) - sum| / sum |a_i|`` for any summation order of ``n`` terms, including
    the rounding of the bound's own computation.
    """
    return (n + 2) * EPS


def reduce_sum(a, axes) -> Interval:
    """Sum over ``axes`` with the a-priori rounding-error bound (any summation order)."""
    a = as_interval(a)
    axes = tuple(int(ax) for ax in axes)
    if not _is_float(a.lower):
        return Interval._raw(jnp.sum(a.lower, axis=axes), jnp.sum(a.upper, axis=axes))
    n = int(np.prod([a.lower.shape[ax] for ax in axes])) if axes else 1
    if n <= 1:
        return Interval._raw(jnp.sum(a.lower, axis=axes), jnp.sum(a.upper, axis=axes))
    if n <= 64:
        return _sum_sequential(a, axes)
    factor = sum_error_factor(n)
    floor_loss = n * 2.0 * TINY  # flushed subnormal partial sums
    s_lo = jnp.sum(a.lower, axis=axes)
    s_hi = jnp.sum(a.upper, axis=axes)
    e_lo = factor * jnp.sum(jnp.abs(a.lower), axis=axes) + floor_loss
    e_hi = factor * jnp.sum(jnp.abs(a.upper), axis=axes) + floor_loss
    return Interval._raw(round_down(s_lo - e_lo), round_up(s_hi + e_hi))


def _sum_sequential(a: Interval, axes) -> Interval:
    """Short sums term by term with outward-stepped additions (a zero term adds exactly)."""
    nd = a.ndim
    keep = [ax for ax in range(nd) if ax not in axes]
    perm = keep + list(axes)
    out_shape = tuple(a.shape[ax] for ax in keep)
    low = jnp.transpose(a.lower, perm).reshape(out_shape + (-1,))
    high = jnp.transpose(a.upper, perm).reshape(out_shape + (-1,))
    s_lo, s_hi = low[..., 0], high[..., 0]
    for i in range(1, low.shape[-1]):
        s_lo = add_down(s_lo, low[..., i])
        s_hi = add_up(s_hi, high[..., i])
    return Interval._raw(s_lo, s_hi)


def dot(a, b) -> Interval:
    """Inner product over the last axis of ``a`` and ``b``."""
    products = mul(a, b)
    return reduce_sum(products, (products.ndim - 1,))


def norm2_squared(a, axis=-1) -> Interval:
    """``sum a_i^2`` over ``axis``."""
    sq = integer_pow(a, 2)
    ax = axis % sq.ndim
    return reduce_sum(sq, (ax,))


def norm2(a, axis=-1) -> Interval:
    """Euclidean norm over ``axis``."""
    return sqrt(norm2_squared(a, axis))


# ----------------------------------------------------------------------- comparisons (3-valued)


def less(a, b) -> Interval:
    """Boolean interval of ``a < b``."""
    return Interval._raw(hi(a) < lo(b), lo(a) < hi(b))


def less_equal(a, b) -> Interval:
    return Interval._raw(hi(a) <= lo(b), lo(a) <= hi(b))


def equal(a, b) -> Interval:
    definitely = (lo(a) == hi(a)) & (lo(b) == hi(b)) & (lo(a) == lo(b))
    possibly = (lo(a) <= hi(b)) & (lo(b) <= hi(a))
    return Interval._raw(definitely, possibly)


# ------------------------------------------------------------ host scalars (Python floats)
#
# Scalar bookkeeping (P0, T, margins) in Python floats: IEEE double, correctly rounded, no
# flush-to-zero, so one ``math.nextafter`` step after each operation bounds it.


def up(x: float) -> float:
    return math.nextafter(float(x), math.inf)


def dn(x: float) -> float:
    return math.nextafter(float(x), -math.inf)


def add_up_f(*xs: float) -> float:
    s = 0.0
    for x in xs:
        s = up(s + float(x))
    return s


def sub_dn_f(a: float, b: float) -> float:
    return dn(float(a) - float(b))


def mul_up_f(a: float, b: float) -> float:
    """Upper bound of ``a * b`` for ``a, b >= 0``."""
    return up(float(a) * float(b))


def mul_dn_f(a: float, b: float) -> float:
    """Lower bound of ``a * b`` for ``a, b >= 0``."""
    return dn(float(a) * float(b))


def div_up_f(a: float, b: float) -> float:
    return up(float(a) / float(b))


def div_dn_f(a: float, b: float) -> float:
    return dn(float(a) / float(b))


def norm_up_f(v) -> float:
    """Upper bound of the Euclidean norm of a float vector."""
    s = 0.0
    for x in np.asarray(v, np.float64).reshape(-1):
        s = up(s + up(float(x) * float(x)))
    return up(up(math.sqrt(s)))


def log1p_dn_f(x: float) -> float:
    """Lower bound of ``log(1 + x)`` for ``x >= 0`` (libm padded by PAD_ULPS ulp)."""
    y = math.log1p(float(x))
    for _ in range(int(PAD_ULPS)):
        y = dn(y)
    return max(y, 0.0)
