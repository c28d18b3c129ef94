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
  the smallest *normal* number instead (``round_down(0) = -2.2e-308``).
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

import math

import jax
import jax.numpy as jnp
import numpy as np

Array = jnp.ndarray

EPS = float(np.finfo(np.float64).eps)  # 2^-52, one ulp of 1.0
TINY = float(np.finfo(np.float64).tiny)  # smallest normal number, 2^-1022
PAD_ULPS = 4.0  # padding of transcendental endpoint values, in ulp (relative)
TRIG_MAX_ARG = 1.0e8  # beyond this |x|, sin and cos are enclosed by [-1, 1]
HUGE = float(np.finfo(np.float64).max)


def _is_float(x) -> bool:
    return jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating)


# ------------------------------------------------------------------------- directed steps


def round_down(x: Array) -> Array:
    """A float ``<= x - (one ulp)``: the lower end after a correctly rounded operation.

    Near zero the step goes to ``min(x, 0) - TINY`` rather than to a subnormal, because the CPU
    flushes subnormals to zero and the step would vanish. Identity on integer/boolean arrays.
    """
    x = jnp.asarray(x)
    if not _is_float(x):
        return x
    stepped = jnp.nextafter(x, jnp.asarray(-jnp.inf, x.dtype))
    near_zero = jnp.abs(x) < 2.0 * TINY
    return jnp.where(near_zero, jnp.minimum(x, 0.0) - TINY, stepped)


def round_up(x: Array) -> Array:
    """A float ``>= x + (one ulp)``; see :func:`round_down`."""
    x = jnp.asarray(x)
    if not _is_float(x):
        return x
    return -round_down(-x)


def pad_down(y: Array, ulps: float = PAD_ULPS, absolute: Array | float = 0.0) -> Array:
    """``y`` lowered by ``ulps`` relative ulp plus ``absolute``, then rounded down."""
    return round_down(y - ulps * EPS * jnp.abs(y) - absolute)


def pad_up(y: Array, ulps: float = PAD_ULPS, absolute: Array | float = 0.0) -> Array:
    return round_up(y + ulps * EPS * jnp.abs(y) + absolute)


def _clean_lower(x):
    """NaN lower ends (e.g. ``inf - inf``) become ``-inf``: the enclosure stays valid."""
    if not _is_float(x):
        return x
    return jnp.where(jnp.isnan(x), -jnp.inf, x)


def _clean_upper(x):
    if not _is_float(x):
        return x
    return jnp.where(jnp.isnan(x), jnp.inf, x)


# ------------------------------------------------------- error-free transformations
#
# A correctly rounded result that happens to be exact (e.g. 1 * -20, 400 + 0, sqrt(400))
# needs no outward step; stepping anyway would make an exactly tight claim (the spring's
# |k2| = 20) impossible to certify. TwoSum (Knuth) and TwoProduct (Dekker, no FMA) give the
# exact rounding error from + - * alone, so the step is taken only on the side where the
# exact value lies, and not at all when the error is 0. They are exact in round-to-nearest
# unless something underflows or overflows: the results are used only where all magnitudes
# lie in [SAFE_MIN, SAFE_MAX] (or are 0), and a self-test at import turns them off if the
# compiler reassociates or contracts the operations.

SAFE_MIN = 2.0**-900
SAFE_MAX = 2.0**995
_SPLITTER = 134217729.0  # 2^27 + 1


def two_sum(a, b):
    """``(s, err)`` with ``s = fl(a + b)`` and ``a + b = s + err`` exactly."""
    s = a + b
    bb = s - a
    return s, (a - (s - bb)) + (b - bb)


def _split(a):
    c = _SPLITTER * a
    high = c - (c - a)
    return high, a - high


def two_prod(a, b):
    """``(p, err)`` with ``p = fl(a * b)`` and ``a * b = p + err`` exactly (Dekker)."""
    p = a * b
    ah, al = _split(a)
    bh, bl = _split(b)
    return p, ((ah * bh - p) + ah * bl + al * bh) + al * bl


def _in_range(x):
    ax = jnp.abs(x)
    return (ax >= SAFE_MIN) & (ax <= SAFE_MAX)


def _ok_mag(x):
    """An operand the error-free transformations handle: 0 or a safe magnitude."""
    return (x == 0) | _in_range(x)


def _eft_self_test() -> bool:
    """Whether TwoSum/TwoProduct are exact under jit on this backend (checked once)."""
    from fractions import Fraction

    a = np.array([0.1, 1e10 + 0.3, -3.7e-5, 7.0, 1.0 / 3.0, 123456.789, -2.5e12])
    b = np.array([0.2, -1e10, 1.1e-5, -0.5, 3.0, 1e-7, 3.3e-9])
    try:
        s, e = jax.jit(two_sum)(jnp.asarray(a), jnp.asarray(b))
        p, f = jax.jit(two_prod)(jnp.asarray(a), jnp.asarray(b))
        s, e, p, f = (np.asarray(v) for v in (s, e, p, f))
        for i in range(len(a)):
            if Fraction(a[i]) + Fraction(b[i]) != Fraction(s[i]) + Fraction(e[i]):
                return False
            if Fraction(a[i]) * Fraction(b[i]) != Fraction(p[i]) + Fraction(f[i]):
                return False
    except Exception:  # noqa: BLE001  # pragma: no cover - any failure: no exactness
        return False
    return True


EXACT_ROUNDING = _eft_self_test()


def _directed(r, err, valid):
    """Tight ends from a rounded result ``r`` and the sign of its exact error ``err``."""
    step_lo, step_hi = round_down(r), round_up(r)
    if not EXACT_ROUNDING:
        return step_lo, step_hi
    good = valid & jnp.isfinite(r) & jnp.isfinite(err)
    low = jnp.where(err < 0, step_lo, r)
    high = jnp.where(err > 0, step_hi, r)
    return jnp.where(good, low, step_lo), jnp.where(good, high, step_hi)


def add_down(a, b):
    s, e = two_sum(a, b)
    return _directed(s, e, _ok_mag(a) & _ok_mag(b) & (_in_range(s) | (a == -b)))[0]


def add_up(a, b):
    s, e = two_sum(a, b)
    return _directed(s, e, _ok_mag(a) & _ok_mag(b) & (_in_range(s) | (a == -b)))[1]


def _mul_valid(a, b, p):
    # a zero product is exact only when a factor is zero (else it underflowed)
    return _ok_mag(a) & _ok_mag(b) & (_in_range(p) | (a == 0) | (b == 0))


def mul_down(a, b):
    p, e = two_prod(a, b)
    return _directed(p, e, _mul_valid(a, b, p))[0]


def mul_up(a, b):
    p, e = two_prod(a, b)
    return _directed(p, e, _mul_valid(a, b, p))[1]


def _mul_ends(a, b):
    p, e = two_prod(a, b)
    return _directed(p, e, _mul_valid(a, b, p))


def _div_ends(a, b):
    """Ends for ``a / b``: exact when ``q * b == a`` exactly, else one step each way."""
    q = a / b
    p, e = two_prod(q, b)
    exact = (p == a) & (e == 0) & _ok_mag(a) & _in_range(b) & (_in_range(q) | (a == 0))
    step_lo, step_hi = round_down(q), round_up(q)
    if not EXACT_ROUNDING:
        return step_lo, step_hi
    return jnp.where(exact, q, step_lo), jnp.where(exact, q, step_hi)


def _sqrt_ends(x):
    s = jnp.sqrt(x)
    p, e = two_prod(s, s)
    exact = (p == x) & (e == 0) & (_in_range(x) & _in_range(s) | (x == 0))
    step_lo, step_hi = round_down(round_down(s)), round_up(round_up(s))
    if not EXACT_ROUNDING:
        return step_lo, step_hi
    return jnp.where(exact, s, step_lo), jnp.where(exact, s, step_hi)


def _subnormal_sign(x):
    """+1 / -1 where ``x`` is a positive / negative subnormal, else 0, read from the bits.

    Arithmetic cannot tell: with denormals-are-zero on, a subnormal compares equal to 0.
    """
    bits = jax.lax.bitcast_convert_type(jnp.asarray(x, jnp.float64), jnp.int64)
    exponent = (bits >> 52) & 0x7FF
    mantissa = bits & ((1 << 52) - 1)
    sub = (exponent == 0) & (mantissa != 0)
    return jnp.where(sub, jnp.where(bits < 0, -1, 1), 0)


def _flush_subnormal_lower(x):
    """A subnormal lower end is replaced by a normal one below it (0 or -TINY)."""
    if not _is_float(x):
        return x
    s = _subnormal_sign(x)
    return jnp.where(s > 0, 0.0, jnp.where(s < 0, -TINY, x))


def _flush_subnormal_upper(x):
    if not _is_float(x):
        return x
    s = _subnormal_sign(x)
    return jnp.where(s < 0, 0.0, jnp.where(s > 0, TINY, x))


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
        return power(self, k)


def as_interval(x) -> Interval:
    """An :class:`Interval` as is; an array as the point interval holding it."""
    if isinstance(x, Interval):
        return x
    return Interval(x, x)


def lo(x):
    return x.lower if isinstance(x, Interval) else jnp.asarray(x)


def hi(x):
    return x.upper if isinstance(x, Interval) else jnp.asarray(x)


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
    lows, highs = [], []
    for x, y in ((al, bl), (al, bh), (ah, bl), (ah, bh)):
        l_, h_ = _mul_ends(x, y)
        # 0 * inf is NaN; a product of an interval containing 0 with an unbounded one
        # contains 0 and is bounded by the other products, so NaN counts as 0 there.
        lows.append(jnp.where(jnp.isnan(l_), 0.0, l_))
        highs.append(jnp.where(jnp.isnan(h_), 0.0, h_))
    lower = jnp.minimum(jnp.minimum(lows[0], lows[1]), jnp.minimum(lows[2], lows[3]))
    upper = jnp.maximum(jnp.maximum(highs[0], highs[1]), jnp.maximum(highs[2], highs[3]))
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


def expm1(a) -> Interval:
    return _monotone_increasing(jnp.expm1, a, low_clamp=-1.0)


def log(a) -> Interval:
    """``log`` on the positive part; ``-inf`` lower end when ``a`` reaches 0."""
    a = as_interval(a)
    low = jnp.where(a.lower > 0, pad_down(jnp.log(jnp.maximum(a.lower, TINY))), -jnp.inf)
    high = jnp.where(a.upper > 0, pad_up(jnp.log(jnp.maximum(a.upper, TINY))), -jnp.inf)
    return Interval._raw(low, high)


def log1p(a) -> Interval:
    a = as_interval(a)
    low = jnp.where(a.lower > -1, pad_down(jnp.log1p(jnp.maximum(a.lower, -1 + EPS))), -jnp.inf)
    high = jnp.where(a.upper > -1, pad_up(jnp.log1p(jnp.maximum(a.upper, -1 + EPS))), -jnp.inf)
    return Interval._raw(low, high)


def tanh(a) -> Interval:
    return _monotone_increasing(jnp.tanh, a, low_clamp=-1.0, high_clamp=1.0,
                                absolute=PAD_ULPS * TINY)


def arctan(a) -> Interval:
    half_pi_up = round_up(math.pi / 2)
    return _monotone_increasing(jnp.arctan, a, low_clamp=-half_pi_up, high_clamp=half_pi_up)


def logistic(a) -> Interval:
    return _monotone_increasing(jax.nn.sigmoid, a, low_clamp=0.0, high_clamp=1.0,
                                absolute=PAD_ULPS * TINY)


def _contains_phase(lower, upper, offset):
    """Whether ``[lower, upper]`` may contain ``offset + 2 k pi`` for an integer ``k``.

    Decided with a relative margin, so that rounding can only make the answer "yes".
    """
    two_pi = 2.0 * math.pi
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
    wide = ((ah - al) >= 2.0 * math.pi) | (mag > TRIG_MAX_ARG) | ~jnp.isfinite(mag)
    high = jnp.where(has_max | wide, 1.0, jnp.minimum(high, 1.0))
    low = jnp.where(has_min | wide, -1.0, jnp.maximum(low, -1.0))
    return Interval._raw(low, high)


def sin(a) -> Interval:
    """``sin``: endpoint values padded, extrema included where ``pi/2 + 2k pi`` etc. may lie."""
    return _trig(jnp.sin, a, math.pi / 2, -math.pi / 2)


def cos(a) -> Interval:
    return _trig(jnp.cos, a, 0.0, math.pi)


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
    """Short sums term by term with directed additions (exact sums stay exact)."""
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
    return reduce_sum(mul(a, b), (jnp.ndim(lo(mul(a, b))) - 1,))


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
