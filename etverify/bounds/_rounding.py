"""Outward rounding of float64 results: one-ulp steps (left off where a cheap test shows a sum or
product exact), error-free transformations for quotients and square roots, padding by ulps.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

Array = jnp.ndarray

EPS = float(np.finfo(np.float64).eps)  # 2^-52, one ulp of 1.0
TINY = float(np.finfo(np.float64).tiny)  # smallest normal number, 2^-1022
PAD_ULPS = 4.0  # padding of transcendental endpoint values, in ulp (relative)
TRIG_MAX_ARG = 1.0e8  # beyond this |x|, sin and cos are enclosed by [-1, 1]
HUGE = float(np.finfo(np.float64).max)

# ------------------------------------------------------------------ enclosed constants
#
# An irrational constant inside an enclosure is a pair of adjacent floats around it, never its
# rounded value alone. The digits (tests/test_enclosures_mpmath.py checks each pair against
# mpmath at 50 digits):
#   ln 2  = 0.693147180559945309417232...  float 0x1.62e42fefa39efp-1 = 0.693147180559945286...
#           is 2.3e-17 below it, the next float (+1.1e-16) above it.
#   pi    = 3.141592653589793238462643...  float 0x1.921fb54442d18p+1 = 3.141592653589793115...
#           is 1.2e-16 below it, the next float (+4.4e-16) above it.
#   pi/2, 2 pi: the pi pair scaled by a power of 2 (exact).
LN2_LO = float.fromhex("0x1.62e42fefa39efp-1")
LN2_HI = float.fromhex("0x1.62e42fefa39f0p-1")
PI_LO = float.fromhex("0x1.921fb54442d18p+1")
PI_HI = float.fromhex("0x1.921fb54442d19p+1")
HALF_PI_LO, HALF_PI_HI = PI_LO / 2, PI_HI / 2
TWO_PI_LO, TWO_PI_HI = 2 * PI_LO, 2 * PI_HI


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
    # jnp, not bare lax calls: written with lax.select / lax.min, these steps made the flexible
    # joint's L(R) kernel compile about twice as long, for fewer equations.
    stepped = jnp.nextafter(x, jnp.asarray(-jnp.inf, x.dtype))
    near_zero = jnp.abs(x) < 2.0 * TINY
    return jnp.where(near_zero, jnp.minimum(x, 0.0) - TINY, stepped)


def round_up(x: Array) -> Array:
    """A float ``>= x + (one ulp)``; see :func:`round_down`."""
    x = jnp.asarray(x)
    if not _is_float(x):
        return x
    return -round_down(-x)


def round_up_nonneg(x: Array) -> Array:
    """:func:`round_up` for a value known to be ``>= 0`` (an error term, a radius): one ulp up,
    and at least ``TINY`` (the step from 0 must not land on a flushed subnormal). A quarter of
    round_up's operations, for the affine kernels' many error terms. For a negative ``x`` it
    is still above ``x`` (it is ``TINY``), only not tight."""
    x = jnp.asarray(x)
    if not _is_float(x):
        return x
    return jnp.maximum(jnp.nextafter(x, jnp.asarray(jnp.inf, x.dtype)), TINY)


def _relative_pad(y: Array, ulps: float) -> Array:
    # ulps EPS |y| is subnormal for |y| < TINY / (ulps EPS) (about 1e-292), and XLA on the CPU
    # flushes subnormals to 0: there the pad is ulps TINY, still at least ulps ulp of y
    return jnp.maximum(ulps * EPS * jnp.abs(y), ulps * TINY)


def pad_down(y: Array, ulps: float = PAD_ULPS, absolute: Array | float = 0.0) -> Array:
    """``y`` lowered by ``ulps`` relative ulp (at least ``ulps`` ulp of ``y``, also where that is
    subnormal) plus ``absolute``, then rounded down."""
    return round_down(y - _relative_pad(y, ulps) - absolute)


def pad_up(y: Array, ulps: float = PAD_ULPS, absolute: Array | float = 0.0) -> Array:
    return round_up(y + _relative_pad(y, ulps) + absolute)


def _clean_lower(x):
    """NaN lower ends (e.g. ``inf - inf``) become ``-inf``: the enclosure stays valid."""
    if not _is_float(x):
        return x
    return jnp.where(jnp.isnan(x), -jnp.inf, x)


def _clean_upper(x):
    if not _is_float(x):
        return x
    return jnp.where(jnp.isnan(x), jnp.inf, x)


# ------------------------------------------------------- exact results, error-free transformations
#
# A correctly rounded result that happens to be exact (e.g. 1 * -20, 20 * 20, 400 + 0,
# sqrt(400)) needs no outward step; stepping anyway would put an exactly tight value (the
# spring's |k2| = 20, a norm sqrt(0^2 + 20^2)) one ulp above itself. Sums and products, the
# bulk of every interval kernel, are stepped one ulp outward on both sides unless a cheap test
# shows them exact (:func:`_add_exact`, :func:`_mul_exact`): these tests cost a few operations
# where the error-free transformations with their range guards cost some sixty per product,
# which was half of the large kernels' operations and of their compile time. An inexact end
# is then at most two ulps (rather than one) from the exact value. Quotients and square roots
# keep TwoProduct (Dekker, no FMA): exact when ``q * b == a`` or ``s * s == x`` exactly. The
# error-free transformations are exact in round-to-nearest unless something underflows or
# overflows: they are used only where all magnitudes lie in [SAFE_MIN, SAFE_MAX] (or are 0),
# and a self-test (run once, on first use: nothing runs at import) turns them, and the split
# test of :func:`_short`, off if the compiler reassociates or contracts the operations.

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
    """Whether TwoSum/TwoProduct are exact under jit on this backend (checked against exact
    rational arithmetic on a few operands)."""
    from fractions import Fraction

    a = np.array([0.1, 1e10 + 0.3, -3.7e-5, 7.0, 1.0 / 3.0, 123456.789, -2.5e12])
    b = np.array([0.2, -1e10, 1.1e-5, -0.5, 3.0, 1e-7, 3.3e-9])
    try:
        # The first call may come while an outer function is being traced: evaluate the
        # compiled test on concrete values there rather than staging it into that trace.
        with jax.ensure_compile_time_eval():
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


@functools.cache
def exact_rounding() -> bool:
    """Whether the error-free transformations are exact here, so that exact results are kept
    unstepped (the self-test runs on the first call and is cached; never at import)."""
    return _eft_self_test()


def _short(x):
    """Whether ``x`` has at most 26 significant bits (its Veltkamp split has no low part), so
    that a product of two such numbers is exact unless it under- or overflows. A magnitude
    beyond ~2^996 overflows the split and reads as not short."""
    return _split(x)[0] == x


def _stepped(r, exact, side: int):
    """``r`` where ``exact``, else one outward step (``side`` -1: down, +1: up)."""
    return jnp.where(exact, r, round_down(r) if side < 0 else round_up(r))


def _add_exact(a, b):
    # exact by IEEE arithmetic alone: a zero addend, or opposite addends (their sum is +0)
    return (a == 0) | (b == 0) | (a == -b)


def _factor_flags(x):
    """``(trivial, short)`` of a factor for :func:`_mul_exact`: ``x`` is 0 or +-1; ``x`` is
    short (:func:`_short`; None where the self-test failed). Computed once per interval end,
    so that the four endpoint products of an interval product share them."""
    trivial = (x == 0) | (jnp.abs(x) == 1)
    return trivial, (_short(x) if exact_rounding() else None)


def _mul_exact(a, b, p, flags_a=None, flags_b=None):
    """A product known exact without its rounding error: a factor 0 or +-1, or two short
    factors (:func:`_short`: e.g. integers below 2^26, 0.25, 20) with a normal, finite
    product. The short test relies on the split being evaluated as written, which the
    self-test checks."""
    trivial_a, short_a = _factor_flags(a) if flags_a is None else flags_a
    trivial_b, short_b = _factor_flags(b) if flags_b is None else flags_b
    exact = trivial_a | trivial_b
    if short_a is None or short_b is None:
        return exact
    ap = jnp.abs(p)
    return exact | (short_a & short_b & (ap >= TINY) & (ap <= HUGE))


def add_down(a, b):
    s = a + b
    return _stepped(s, _add_exact(a, b), -1)


def add_up(a, b):
    s = a + b
    return _stepped(s, _add_exact(a, b), 1)


def mul_down(a, b):
    p = a * b
    return _stepped(p, _mul_exact(a, b, p), -1)


def mul_up(a, b):
    p = a * b
    return _stepped(p, _mul_exact(a, b, p), 1)


def _div_ends(a, b):
    """Ends for ``a / b``: exact when ``q * b == a`` exactly, else one step each way."""
    q = a / b
    p, e = two_prod(q, b)
    exact = (p == a) & (e == 0) & _ok_mag(a) & _in_range(b) & (_in_range(q) | (a == 0))
    step_lo, step_hi = round_down(q), round_up(q)
    if not exact_rounding():
        return step_lo, step_hi
    return jnp.where(exact, q, step_lo), jnp.where(exact, q, step_hi)


def _sqrt_ends(x):
    s = jnp.sqrt(x)
    p, e = two_prod(s, s)
    exact = (p == x) & (e == 0) & (_in_range(x) & _in_range(s) | (x == 0))
    step_lo, step_hi = round_down(round_down(s)), round_up(round_up(s))
    if not exact_rounding():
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


def _subnormal_sign_concrete(x) -> np.ndarray:
    """:func:`_subnormal_sign` of a concrete array, in numpy: done eagerly in JAX, each of its
    operations would compile an executable of its own (some 1.5 s in a ``bounds`` run)."""
    bits = np.asarray(x, np.float64).view(np.int64)
    sub = ((bits >> 52) & 0x7FF == 0) & (bits & ((1 << 52) - 1) != 0)
    return np.where(sub, np.where(bits < 0, -1, 1), 0)


def _replace_subnormals(x, positive, negative):
    """``x`` with its positive subnormals replaced by ``positive`` and its negative ones by
    ``negative`` (numpy for a concrete array, XLA for a traced one); non-float ``x`` as is."""
    if not _is_float(x):
        return x
    if not isinstance(x, jax.core.Tracer):
        s = _subnormal_sign_concrete(x)
        if not s.any():
            return x
        return jnp.asarray(np.where(s > 0, positive, np.where(s < 0, negative, np.asarray(x))))
    s = _subnormal_sign(x)
    return jnp.where(s > 0, positive, jnp.where(s < 0, negative, x))


def _flush_subnormal_lower(x):
    """A subnormal lower end is replaced by a normal one below it (0 or -TINY)."""
    return _replace_subnormals(x, 0.0, -TINY)


def _flush_subnormal_upper(x):
    return _replace_subnormals(x, TINY, 0.0)
