"""Outward-rounded interval arithmetic on float64 arrays (the enclosures behind every VERIFIED).

An :class:`Interval` is a pytree of two float64 arrays of one shape, ``lower <= upper``; it
stands for every real array between them, component-wise. Each function here returns an
interval that contains the exact real result of the operation for every real input inside its
arguments (the *containment* property that the certified bounds of eqn:lip_gamma, eqn:Delta
and eqn:T_case1..3 rest on).

How containment survives floating point:

- IEEE 754 ``+ - * / sqrt`` are correctly rounded, so the exact result lies within one ulp of
  the float result: the lower end is stepped down and the upper end up with ``nextafter``.
- XLA on CPU flushes subnormal results and inputs to zero. ``nextafter`` from (or to) zero
  lands on a subnormal, which would be flushed back to zero, so near zero the step is taken to
  the smallest *normal* number instead (``round_down(0) = -2.2e-308``). A subnormal input
  is read as the normal-ended interval around it, in an :class:`Interval` and in a plain-array
  operand alike (:func:`lo`, :func:`hi`).
- Transcendentals (``exp``, ``log``, ``sin``, ``cos``, ``tanh`` ...) are not correctly rounded:
  their endpoint values are padded by ``PAD_ULPS`` ulp (relative, plus an absolute term for
  ``sin``/``cos`` whose error near a zero grows with the argument) and clamped to the range of
  the function (``exp >= 0``, ``|sin| <= 1``, ``|tanh| <= 1``).
- Sums of many terms (``reduce_sum``, ``dot_general``) use the a-priori bound
  ``|fl(sum) - sum| <= gamma_{N-1} sum |a_i|`` that holds in any summation order.

Integer and boolean intervals (from comparisons and masks) are exact, with no rounding. A
boolean interval ``[lo, hi]`` is "definitely true" when ``lo`` is true, "definitely false" when
``hi`` is false, and undecided otherwise.

The functions are pure and traceable by ``jax.jit`` and ``jax.vmap``.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from etverify.bounds._rounding import (
    TINY,
    Array,
    _clean_lower,
    _clean_upper,
    _div_ends,
    _factor_flags,
    _flush_subnormal_lower,
    _flush_subnormal_upper,
    _is_float,
    _mul_exact,
    _sqrt_ends,
    _stepped,
    add_down,
    add_up,
    mul_down,
    mul_up,
    round_down,
    round_up,
)

# ------------------------------------------------------------------------------ the type


@jax.tree_util.register_pytree_node_class
class Interval:
    """A box ``[lower, upper]`` of real arrays (component-wise), float64 unless integer/boolean.

    **Arguments:** ``lower``, ``upper``: arrays of one shape (``upper`` defaults to ``lower``: a
    point interval). Subnormal endpoints are moved outward to normal numbers, since the CPU
    would read them as zero.
    """

    __slots__ = ("lower", "upper")

    def __init__(self, lower, upper=None):
        lower = jnp.asarray(lower)
        upper = lower if upper is None else jnp.asarray(upper)
        if _is_float(lower) or _is_float(upper):
            lower = jnp.asarray(lower, jnp.float64)
            upper = jnp.asarray(upper, jnp.float64)
        lower, upper = jnp.broadcast_arrays(lower, upper)
        self.lower = _flush_subnormal_lower(lower)
        self.upper = _flush_subnormal_upper(upper)

    # pytree protocol: children are stored as given (they may be tracers or sentinels)
    def tree_flatten(self):
        return (self.lower, self.upper), None

    @classmethod
    def tree_unflatten(cls, aux, children):
        obj = object.__new__(cls)
        obj.lower, obj.upper = children
        return obj

    @classmethod
    def _raw(cls, lower, upper) -> Interval:
        """Build from already-rounded endpoints (no checks, NaNs replaced by infinities)."""
        obj = object.__new__(cls)
        obj.lower = _clean_lower(lower)
        obj.upper = _clean_upper(upper)
        return obj

    @classmethod
    def point(cls, x) -> Interval:
        return cls(x, x)

    @classmethod
    def hull_of(cls, *arrays) -> Interval:
        """Smallest interval holding all the given arrays (component-wise)."""
        stacked = jnp.stack([jnp.asarray(a, jnp.float64) for a in arrays])
        return cls(stacked.min(axis=0), stacked.max(axis=0))

    @property
    def shape(self):
        return jnp.shape(self.lower)

    @property
    def dtype(self):
        return jnp.asarray(self.lower).dtype

    @property
    def ndim(self):
        return len(self.shape)

    def midpoint(self) -> Array:
        """A float between the ends (not rounded: use for splitting and sampling only)."""
        mid = 0.5 * self.lower + 0.5 * self.upper
        both_inf = jnp.isinf(self.lower) & jnp.isinf(self.upper)
        return jnp.where(both_inf, 0.0, jnp.clip(mid, self.lower, self.upper))

    def width(self) -> Array:
        """An upper bound of ``upper - lower``."""
        return round_up(self.upper - self.lower)

    def magnitude(self) -> Array:
        """``max |x|`` over the interval (exact)."""
        return jnp.maximum(jnp.abs(self.lower), jnp.abs(self.upper))

    def mignitude(self) -> Array:
        """``min |x|`` over the interval (exact)."""
        straddles = (self.lower <= 0) & (self.upper >= 0)
        return jnp.where(straddles, 0.0, jnp.minimum(jnp.abs(self.lower), jnp.abs(self.upper)))

    def contains(self, x) -> Array:
        x = jnp.asarray(x)
        return (self.lower <= x) & (x <= self.upper)

    def __getitem__(self, idx) -> Interval:
        return Interval._raw(self.lower[idx], self.upper[idx])

    def reshape(self, *shape) -> Interval:
        return Interval._raw(jnp.reshape(self.lower, *shape), jnp.reshape(self.upper, *shape))

    def __repr__(self):
        return f"Interval(lower={self.lower!r}, upper={self.upper!r})"

    # arithmetic sugar (the functions below are the reference)
    def __add__(self, other):
        return add(self, other)

    __radd__ = __add__

    def __sub__(self, other):
        return sub(self, other)

    def __rsub__(self, other):
        return sub(other, self)

    def __mul__(self, other):
        return mul(self, other)

    __rmul__ = __mul__

    def __truediv__(self, other):
        return div(self, other)

    def __rtruediv__(self, other):
        return div(other, self)

    def __neg__(self):
        return neg(self)

    def __pow__(self, k):
        if isinstance(k, (int, np.integer)):
            return integer_pow(self, int(k))
        from etverify.bounds._elementary import power  # defined on top of this module's ops

        return power(self, k)


def as_interval(x) -> Interval:
    """An :class:`Interval` as is; an array as the point interval holding it."""
    if isinstance(x, Interval):
        return x
    return Interval(x, x)


def _has_subnormal(x) -> bool:
    """Whether an array may hold a subnormal: a traced one may; a concrete one is looked at
    (constants, the common case, then cost no traced operations)."""
    if isinstance(x, jax.core.Tracer):
        return True
    v = np.asarray(x)
    if not np.issubdtype(v.dtype, np.floating):
        return False
    return bool(np.any((v != 0) & (np.abs(v) < np.finfo(v.dtype).tiny)))


def lo(x):
    """The lower end; a plain array is read as the point interval ``Interval(x)`` would make
    of it (a subnormal, which the CPU flushes to zero in arithmetic, widened to a normal
    bound), so that mixed interval/array operations see the same operand."""
    if isinstance(x, Interval):
        return x.lower
    return _flush_subnormal_lower(jnp.asarray(x)) if _has_subnormal(x) else jnp.asarray(x)


def hi(x):
    if isinstance(x, Interval):
        return x.upper
    return _flush_subnormal_upper(jnp.asarray(x)) if _has_subnormal(x) else jnp.asarray(x)


def hull(a, b) -> Interval:
    """The smallest interval containing both ``a`` and ``b``."""
    a, b = as_interval(a), as_interval(b)
    return Interval._raw(jnp.minimum(a.lower, b.lower), jnp.maximum(a.upper, b.upper))


def intersect(a, b) -> Interval:
    """Intersection of two enclosures of the same quantity (both sound, so is this)."""
    a, b = as_interval(a), as_interval(b)
    return Interval._raw(jnp.maximum(a.lower, b.lower), jnp.minimum(a.upper, b.upper))


# ---------------------------------------------------------------- correctly rounded ops


def add(a, b) -> Interval:
    """``a + b``: endpoint sums stepped outward one ulp (unless exact)."""
    al, ah, bl, bh = lo(a), hi(a), lo(b), hi(b)
    if not (_is_float(al) or _is_float(bl)):
        return Interval._raw(al + bl, ah + bh)
    al, ah, bl, bh = (jnp.asarray(v, jnp.float64) for v in (al, ah, bl, bh))
    return Interval._raw(add_down(al, bl), add_up(ah, bh))


def sub(a, b) -> Interval:
    al, ah, bl, bh = lo(a), hi(a), lo(b), hi(b)
    if not (_is_float(al) or _is_float(bl)):
        return Interval._raw(al - bh, ah - bl)
    al, ah, bl, bh = (jnp.asarray(v, jnp.float64) for v in (al, ah, bl, bh))
    return Interval._raw(add_down(al, -bh), add_up(ah, -bl))


def neg(a) -> Interval:
    return Interval._raw(-hi(a), -lo(a))


def mul(a, b) -> Interval:
    """``a * b``: min and max of the four endpoint products, each rounded outward."""
    al, ah, bl, bh = lo(a), hi(a), lo(b), hi(b)
    if not (_is_float(al) or _is_float(bl)):
        ps = [al * bl, al * bh, ah * bl, ah * bh]
        return Interval._raw(jnp.minimum(jnp.minimum(ps[0], ps[1]), jnp.minimum(ps[2], ps[3])),
                             jnp.maximum(jnp.maximum(ps[0], ps[1]), jnp.maximum(ps[2], ps[3])))
    al, ah, bl, bh = (jnp.asarray(v, jnp.float64) for v in (al, ah, bl, bh))
    # a point factor (an array, not an Interval: a constant, a tangent basis) has lo = hi, so
    # two of the four products repeat: the same ends from half the operations. lo < hi only
    # for a subnormal point (read as [0, TINY] or [-TINY, 0]): |product| <= max|x| TINY.
    point = None
    if not isinstance(b, Interval):
        pairs = ((al, bl), (ah, bl))
        point = (al, ah, bl, bh) if _has_subnormal(b) else None
    elif not isinstance(a, Interval):
        pairs = ((al, bl), (al, bh))
        point = (bl, bh, al, ah) if _has_subnormal(a) else None
    else:
        pairs = ((al, bl), (al, bh), (ah, bl), (ah, bh))
    flags = {}  # each end's exactness flags, once (the four products share them)
    for v in {id(v): v for pair in pairs for v in pair}.values():
        flags[id(v)] = _factor_flags(v)
    # The least and the greatest of the rounded products, then one outward step each, not
    # one per product: rounding is monotone, so a product rounded above the least is exactly
    # at or above it, and only where every product rounded to the least is exact may the
    # lower end stay (likewise the upper). Half the operations of stepping all four.
    prods, exact = [], []
    for x, y in pairs:
        p = x * y
        e = _mul_exact(x, y, p, flags[id(x)], flags[id(y)])
        # 0 * inf is NaN; a product of an interval containing 0 with an unbounded one
        # contains 0 and is bounded by the other products, so NaN counts as 0 there.
        nan = jnp.isnan(p)
        prods.append(jnp.where(nan, 0.0, p))
        exact.append(e | nan)
    least = functools.reduce(jnp.minimum, prods)
    greatest = functools.reduce(jnp.maximum, prods)
    stays_lo = functools.reduce(jnp.logical_and, [e | (p != least) for p, e in zip(prods, exact)])
    stays_hi = functools.reduce(jnp.logical_and,
                                [e | (p != greatest) for p, e in zip(prods, exact)])
    lower = _stepped(least, stays_lo, -1)
    upper = _stepped(greatest, stays_hi, 1)
    if point is not None:
        xl, xh, cl, ch = point
        tiny_bound = mul_up(jnp.maximum(jnp.abs(xl), jnp.abs(xh)), TINY)
        lower = jnp.where(cl < ch, -tiny_bound, lower)
        upper = jnp.where(cl < ch, tiny_bound, upper)
    return Interval._raw(lower, upper)


def div(a, b) -> Interval:
    """``a / b``; the whole real line when ``b`` contains 0."""
    al, ah = jnp.asarray(lo(a), jnp.float64), jnp.asarray(hi(a), jnp.float64)
    bl, bh = jnp.asarray(lo(b), jnp.float64), jnp.asarray(hi(b), jnp.float64)
    lows, highs = [], []
    for x, y in ((al, bl), (al, bh), (ah, bl), (ah, bh)):
        l_, h_ = _div_ends(x, y)
        lows.append(jnp.where(jnp.isnan(l_), 0.0, l_))  # inf/inf: only with unbounded a
        highs.append(jnp.where(jnp.isnan(h_), 0.0, h_))
    lower = jnp.minimum(jnp.minimum(lows[0], lows[1]), jnp.minimum(lows[2], lows[3]))
    upper = jnp.maximum(jnp.maximum(highs[0], highs[1]), jnp.maximum(highs[2], highs[3]))
    has_zero = (bl <= 0) & (bh >= 0)
    unbounded_a = jnp.isinf(al) | jnp.isinf(ah)
    unbounded_b = jnp.isinf(bl) | jnp.isinf(bh)
    wild = has_zero | (unbounded_a & unbounded_b)
    lower = jnp.where(wild, -jnp.inf, lower)
    upper = jnp.where(wild, jnp.inf, upper)
    return Interval._raw(lower, upper)


def reciprocal(a) -> Interval:
    return div(Interval.point(jnp.ones_like(jnp.asarray(lo(a), jnp.float64))), a)


def _pow_nonneg(x: Array, k: int, rounder) -> Array:
    """``x**k`` for ``x >= 0``, ``k >= 1``, each product rounded with ``rounder``
    (``round_down``/``round_up`` select the directed products ``mul_down``/``mul_up``).

    Products of non-negative numbers are monotone, so rounding every partial product in one
    direction bounds the exact power in that direction.
    """
    prod = mul_down if rounder is round_down else mul_up
    result = None
    base = x
    while k > 0:
        if k & 1:
            result = base if result is None else prod(result, base)
        k >>= 1
        if k:
            base = prod(base, base)
    return result


def integer_pow(a, k: int) -> Interval:
    """``a**k`` for an integer ``k`` (even powers of intervals straddling 0 start at 0)."""
    a = as_interval(a)
    k = int(k)
    if k == 0:
        return Interval.point(jnp.ones_like(a.lower))
    if k < 0:
        return reciprocal(integer_pow(a, -k))
    if k == 1:
        return a
    if not _is_float(a.lower):
        lows, highs = a.lower**k, a.upper**k
        if k % 2:
            return Interval._raw(lows, highs)
        mag = jnp.maximum(jnp.abs(a.lower), jnp.abs(a.upper))
        mig = jnp.where((a.lower <= 0) & (a.upper >= 0), 0, jnp.minimum(jnp.abs(a.lower),
                                                                       jnp.abs(a.upper)))
        return Interval._raw(mig**k, mag**k)
    mag_hi = _pow_nonneg(a.magnitude(), k, round_up)
    mig_lo = _pow_nonneg(a.mignitude(), k, round_down)
    mig_lo = jnp.maximum(mig_lo, 0.0)
    if k % 2 == 0:
        return Interval._raw(mig_lo, mag_hi)
    # odd: monotone increasing, sign(x) |x|^k
    al, ah = a.lower, a.upper
    low = jnp.where(al >= 0, jnp.maximum(_pow_nonneg(jnp.abs(al), k, round_down), 0.0),
                    -_pow_nonneg(jnp.abs(al), k, round_up))
    high = jnp.where(ah >= 0, _pow_nonneg(jnp.abs(ah), k, round_up),
                     -jnp.maximum(_pow_nonneg(jnp.abs(ah), k, round_down), 0.0))
    return Interval._raw(low, high)


def square(a) -> Interval:
    return integer_pow(a, 2)


def sqrt(a) -> Interval:
    """``sqrt`` on the non-negative part of ``a`` (domain clamped at 0)."""
    a = as_interval(a)
    low = _sqrt_ends(jnp.maximum(a.lower, 0.0))[0]
    high = _sqrt_ends(jnp.maximum(a.upper, 0.0))[1]
    return Interval._raw(jnp.maximum(low, 0.0), high)


def abs_(a) -> Interval:
    a = as_interval(a)
    return Interval._raw(a.mignitude(), a.magnitude())


def maximum(a, b) -> Interval:
    return Interval._raw(jnp.maximum(lo(a), lo(b)), jnp.maximum(hi(a), hi(b)))


def minimum(a, b) -> Interval:
    return Interval._raw(jnp.minimum(lo(a), lo(b)), jnp.minimum(hi(a), hi(b)))


def clamp(low, a, high) -> Interval:
    return minimum(maximum(a, low), high)
