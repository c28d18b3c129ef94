"""Containment of the interval enclosures against mpmath at 200 bits (an independent reference).

For random boxes (straddling 0, tiny and huge magnitudes, subnormal ends), random points inside
and the corners, every supported primitive and some composite expressions (through the jaxpr
interpreter, also of ``jax.jacfwd``) must enclose the exact value of the function at the point.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import mpmath
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import etverify  # noqa: F401  (float64)
from etverify.bounds import Interval, UnsupportedPrimitiveError, natural_inclusion
from etverify.bounds import interval as iv

mpmath.mp.prec = 200

N_POINTS = 6


def _magnitude_floats():
    """Floats over many orders of magnitude, zero, and subnormals."""
    mantissa = st.floats(min_value=-10.0, max_value=10.0, allow_nan=False)
    exponent = st.integers(min_value=-320, max_value=300)
    scaled = st.builds(lambda m, e: float(m * 10.0**e) if abs(e) < 300 else float(m) * 10.0**e,
                       mantissa, exponent).filter(math.isfinite)
    plain = st.floats(min_value=-50.0, max_value=50.0, allow_nan=False)
    special = st.sampled_from([0.0, -0.0, 1e-310, -1e-310, 5e-324, 2.2250738585072014e-308,
                               1.0, -1.0, math.pi / 2, -math.pi, 1e300, -1e300])
    return st.one_of(plain, plain, scaled, special)


@st.composite
def boxes(draw, positive=False, nonneg=False):
    a = draw(_magnitude_floats())
    b = draw(_magnitude_floats())
    if positive:
        a, b = abs(a) or 1e-3, abs(b) or 2e-3
    elif nonneg:
        a, b = abs(a), abs(b)
    lo_, hi_ = min(a, b), max(a, b)
    if draw(st.booleans()):  # straddle zero
        lo_, hi_ = -abs(lo_) - 0.0, abs(hi_)
        if positive:  # a positive lower end, never above the upper one (a valid box)
            lo_ = min(abs(lo_) * 0.5 or 1e-300, hi_)
        if nonneg:
            lo_ = 0.0
    ts = draw(st.lists(st.floats(min_value=0.0, max_value=1.0), min_size=N_POINTS,
                       max_size=N_POINTS))
    pts = [lo_, hi_] + [lo_ + t * (hi_ - lo_) for t in ts]
    pts = [min(max(p, lo_), hi_) for p in pts if math.isfinite(p)]
    return lo_, hi_, pts


def _ends(r):
    return r.lower, r.upper


def _contains(enc_lo, enc_hi, exact) -> bool:
    lo_ = mpmath.mpf(float(enc_lo))
    hi_ = mpmath.mpf(float(enc_hi))
    return bool(lo_ <= exact <= hi_)


def _mp(x):
    return mpmath.mpf(float(x))


UNARY = {
    "neg": (iv.neg, lambda x: -x, None),
    "abs": (iv.abs_, lambda x: abs(x), None),
    "sqrt": (iv.sqrt, mpmath.sqrt, "nonneg"),
    "exp": (iv.exp, mpmath.exp, None),
    "log": (iv.log, mpmath.log, "positive"),
    "sin": (iv.sin, mpmath.sin, None),
    "cos": (iv.cos, mpmath.cos, None),
    "tanh": (iv.tanh, mpmath.tanh, None),
    "sq": (lambda a: iv.integer_pow(a, 2), lambda x: x**2, None),
    "cube": (lambda a: iv.integer_pow(a, 3), lambda x: x**3, None),
    "pow5": (lambda a: iv.integer_pow(a, 5), lambda x: x**5, None),
    "pow4": (lambda a: iv.integer_pow(a, 4), lambda x: x**4, None),
    "recip": (lambda a: iv.integer_pow(a, -1), lambda x: 1 / x if x != 0 else None, None),
    "inv_sq": (lambda a: iv.integer_pow(a, -2), lambda x: x**-2 if x != 0 else None, None),
    "log1p": (iv.log1p, lambda x: mpmath.log1p(x) if x > -1 else None, None),
    "expm1": (iv.expm1, mpmath.expm1, None),
    "atan": (iv.arctan, mpmath.atan, None),
}

_UNARY_JIT = {name: jax.jit(lambda l_, h_, f=f: _ends(f(Interval(l_, h_))))
              for name, (f, _, _) in UNARY.items()}


@pytest.mark.parametrize("name", sorted(UNARY))
def test_unary_containment(name):
    _, exact, domain = UNARY[name]

    @settings(max_examples=40, deadline=None)
    @given(boxes(positive=domain == "positive", nonneg=domain == "nonneg"))
    def check(box):
        lo_, hi_, pts = box
        el, eh = _UNARY_JIT[name](jnp.float64(lo_), jnp.float64(hi_))
        assert float(el) <= float(eh) or math.isnan(float(el)) is False
        for p in pts:
            if domain == "positive" and p <= 0:
                continue
            if domain == "nonneg" and p < 0:
                continue
            v = exact(_mp(p))
            if v is None:
                continue
            assert _contains(el, eh, v), (name, lo_, hi_, p, float(el), float(eh), v)

    check()


BINARY = {
    "add": (iv.add, lambda x, y: x + y),
    "sub": (iv.sub, lambda x, y: x - y),
    "mul": (iv.mul, lambda x, y: x * y),
    "div": (iv.div, lambda x, y: x / y if y != 0 else None),
    "max": (iv.maximum, max),
    "min": (iv.minimum, min),
}

_BIN_JIT = {name: jax.jit(lambda a, b, c, d, f=f: _ends(f(Interval(a, b), Interval(c, d))))
            for name, (f, _) in BINARY.items()}


@pytest.mark.parametrize("name", sorted(BINARY))
def test_binary_containment(name):
    _, exact = BINARY[name]

    @settings(max_examples=40, deadline=None)
    @given(boxes(), boxes())
    def check(bx, by):
        xl, xh, xs = bx
        yl, yh, ys = by
        el, eh = _BIN_JIT[name](jnp.float64(xl), jnp.float64(xh), jnp.float64(yl),
                                jnp.float64(yh))
        for p in xs[:4]:
            for q in ys[:4]:
                v = exact(_mp(p), _mp(q))
                if v is None:
                    continue
                assert _contains(el, eh, v), (name, (xl, xh), (yl, yh), p, q, float(el),
                                              float(eh))

    check()


_MUL_POINT = jax.jit(lambda xl, xh, c: _ends(iv.mul(Interval(xl, xh), c)))
_POINT_MUL = jax.jit(lambda xl, xh, c: _ends(iv.mul(c, Interval(xl, xh))))


@settings(max_examples=60, deadline=None)
@given(boxes(), _magnitude_floats())
def test_mul_by_a_point_factor_contains_every_product(bx, c):
    """A plain array factor (a constant, a tangent basis) takes two endpoint products, not
    four: both orders enclose the exact product of every point (mpmath) with the factor."""
    xl, xh, xs = bx
    for fn in (_MUL_POINT, _POINT_MUL):
        el, eh = fn(jnp.float64(xl), jnp.float64(xh), jnp.float64(c))
        for p in xs:
            assert _contains(el, eh, _mp(p) * _mp(c)), (xl, xh, c, p, float(el), float(eh))
        if c != 0 and abs(c) < 2.2250738585072014e-308:
            continue  # a subnormal factor: [-max|x| TINY, +max|x| TINY], a little wider
        # and never wider than the general product with the point interval [c, c]
        gl, gh = _BIN_JIT["mul"](jnp.float64(xl), jnp.float64(xh), jnp.float64(c),
                                 jnp.float64(c))
        assert float(el) >= float(gl) and float(eh) <= float(gh)


def test_a_subnormal_array_operand_is_not_read_as_zero():
    """The CPU flushes subnormals to zero in arithmetic: a plain-array operand 1e-310 must
    still count (1 + 1e-310 > 1), as it does inside an Interval."""
    tiny = jnp.float64(1e-310)
    for r in (iv.add(Interval(1.0), tiny), jax.jit(iv.add)(Interval(1.0), tiny)):
        assert float(r.upper) > 1.0
        assert _contains(r.lower, r.upper, mpmath.mpf(1) + _mp(1e-310))
    p = jax.jit(iv.mul)(Interval(1.0, 2.0), tiny)
    assert float(p.upper) > 0.0 and _contains(p.lower, p.upper, 2 * _mp(1e-310))


def test_exact_operations_stay_tight_and_inexact_ones_step_out():
    """Exact results that the cheap tests recognise (a factor 0 or 1, two short factors, a zero
    addend, sqrt(400)) need no step; 0.1 * 3 does, and so does 0.25 + 0.5 (exact, but a sum
    is tested for exactness only by its zero or opposite addends): one ulp each way."""
    for a, b, product in [(1.0, -20.0, -20.0), (-20.0, -20.0, 400.0), (0.0, 0.1, 0.0),
                          (1.0, 0.1, 0.1), (0.25, 12.0, 3.0), (-1.0, 1e300, -1e300)]:
        for f in (iv.mul, jax.jit(iv.mul)):
            p = f(Interval(a), Interval(b))
            assert float(p.lower) == product == float(p.upper), (a, b)
    s = iv.sqrt(Interval(400.0))
    assert float(s.lower) == 20.0 == float(s.upper)
    for a, b in [(400.0, 0.0), (0.0, -0.1), (0.1, -0.1)]:
        t = iv.add(Interval(a), Interval(b))
        assert float(t.lower) == a + b == float(t.upper), (a, b)
    t = iv.add(Interval(0.25), Interval(0.5))
    assert float(t.lower) == math.nextafter(0.75, -math.inf)
    assert float(t.upper) == math.nextafter(0.75, math.inf)
    p = iv.mul(Interval(0.1), Interval(3.0))
    exact = mpmath.mpf(0.1) * 3
    assert float(p.lower) < float(p.upper)
    assert _contains(p.lower, p.upper, exact)
    # a short product that overflows or underflows is not exact
    big = iv.mul(Interval(2.0**600), Interval(2.0**600))
    assert float(big.lower) == float(np.finfo(np.float64).max) and math.isinf(float(big.upper))
    small = iv.mul(Interval(2.0**-600), Interval(2.0**-600))
    assert float(small.lower) < 0.0 < float(small.upper)


_POINT_ADD = jax.jit(lambda a, b: _ends(iv.add(Interval(a), Interval(b))))
_POINT_MUL2 = jax.jit(lambda a, b: _ends(iv.mul(Interval(a), Interval(b))))


def _normal_floats():
    """Normal floats of many magnitudes, also short ones (few significant bits)."""
    mantissa = st.floats(min_value=-10.0, max_value=10.0, allow_nan=False)
    exponent = st.integers(min_value=-150, max_value=150)
    scaled = st.builds(lambda m, e: float(m * 10.0**e), mantissa, exponent)
    short = st.builds(lambda k, e: math.ldexp(k, e), st.integers(-2**20, 2**20),
                      st.integers(-60, 60))
    return st.one_of(scaled, short, st.floats(min_value=-50.0, max_value=50.0)).filter(
        lambda x: x == 0 or 1e-280 < abs(x) < 1e280)


def _significant_bits(x: float) -> int:
    num = abs(x.as_integer_ratio()[0])
    return (num // (num & -num)).bit_length() if num else 0


@settings(max_examples=300, deadline=None)
@given(_normal_floats(), _normal_floats())
def test_sums_and_products_of_points_are_within_one_step_of_the_rounded_value(a, b):
    """Each end of ``[a] + [b]`` and ``[a] * [b]`` is the rounded-to-nearest result ``r`` or
    the float next to it outward (never further), the exact value (mpmath) lies inside, and
    ``r`` itself is kept where the result is exact by the cheap tests."""
    for fn, exact, kept in [
            (_POINT_ADD, _mp(a) + _mp(b), a == 0 or b == 0 or a == -b),
            (_POINT_MUL2, _mp(a) * _mp(b), a == 0 or b == 0 or abs(a) == 1 or abs(b) == 1
             or (_significant_bits(a) <= 26 and _significant_bits(b) <= 26))]:
        el, eh = (float(v) for v in fn(jnp.float64(a), jnp.float64(b)))
        r = float(exact)  # mpmath rounds to nearest
        assert _contains(el, eh, exact), (a, b, el, eh)
        if abs(r) >= 4 * 2.2250738585072014e-308:  # away from the steps past subnormals
            assert el >= math.nextafter(r, -math.inf) and eh <= math.nextafter(r, math.inf)
        if kept:
            assert el == r == eh, (a, b, el, eh)


_UP_NONNEG = jax.jit(lambda x: (iv.round_up_nonneg(x), iv.round_up(x)))


@settings(max_examples=200, deadline=None)
@given(_magnitude_floats())
def test_round_up_nonneg_bounds_from_above_and_reaches_a_normal_number(x):
    """The affine kernels' step for error terms: above ``x`` by at least one ulp and at least
    TINY (never a flushed subnormal), never above round_up for ``x >= 0``; for a negative
    ``x`` still an upper bound."""
    up, general = (float(v) for v in _UP_NONNEG(jnp.float64(x)))
    tiny = 2.2250738585072014e-308
    assert up >= tiny and _mp(up) >= _mp(x)
    if math.isfinite(x) and x >= tiny:
        assert up == math.nextafter(x, math.inf)
    if x >= 0:
        assert up <= general


def test_zero_steps_past_flushed_subnormals():
    """Outward steps from 0 reach a normal number: the CPU would flush a subnormal back."""
    down = jax.jit(iv.round_down)(jnp.float64(0.0))
    up = jax.jit(iv.round_up)(jnp.float64(0.0))
    assert float(down) <= -2.2250738585072014e-308 and float(up) >= 2.2250738585072014e-308
    tiny = Interval(jnp.float64(1e-310))  # subnormal end moved outward to normal numbers
    assert float(tiny.lower) == 0.0 and float(tiny.upper) >= 1e-310
    prod = jax.jit(lambda a, b: iv.mul(Interval(a), Interval(b)).upper)(
        jnp.float64(1e-200), jnp.float64(1e-120))
    assert mpmath.mpf(float(prod)) >= mpmath.mpf(1e-200) * mpmath.mpf(1e-120)


def test_subnormal_ends_moved_outward_alike_eagerly_and_traced():
    """Interval() of a concrete array (numpy path) and of a traced one (bits in XLA) move the
    same subnormal ends to the same normal numbers and leave every other end alone."""
    ends = np.array([1e-310, -1e-310, 5e-324, -5e-324, 0.0, -0.0, 1.0, -2.5e-308,
                     2.2250738585072014e-308, np.inf, -np.inf, np.nan])
    eager = Interval(jnp.asarray(ends), jnp.asarray(ends))
    traced = jax.jit(lambda a: _ends(Interval(a, a)))(jnp.asarray(ends))
    for got, want in ((eager.lower, traced[0]), (eager.upper, traced[1])):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    lo_, hi_ = np.asarray(eager.lower), np.asarray(eager.upper)
    assert lo_[0] == 0.0 and hi_[0] == 2.2250738585072014e-308
    assert lo_[1] == -2.2250738585072014e-308 and hi_[1] == 0.0
    np.testing.assert_array_equal(lo_[4:11], ends[4:11])


def _composite(x, y):
    return x * y + jnp.sin(x) ** 2 - jnp.exp(y / (1.0 + x**2)) + jnp.tanh(x - y) * jnp.cos(y)


def _composite_mp(x, y):
    return (x * y + mpmath.sin(x) ** 2 - mpmath.exp(y / (1 + x**2))
            + mpmath.tanh(x - y) * mpmath.cos(y))


def _composite_jac_mp(x, y):
    # d/dx and d/dy of _composite, by hand
    e = mpmath.exp(y / (1 + x**2))
    th = mpmath.tanh(x - y)
    sech2 = 1 - th**2
    dx = y + 2 * mpmath.sin(x) * mpmath.cos(x) + e * y * 2 * x / (1 + x**2) ** 2 \
        + sech2 * mpmath.cos(y)
    dy = x - e / (1 + x**2) - sech2 * mpmath.cos(y) - th * mpmath.sin(y)
    return dx, dy


_COMP_I = jax.jit(lambda lo_, hi_: _ends(
    natural_inclusion(lambda v: _composite(v[0], v[1]))(Interval(lo_, hi_))))
_JAC_I = jax.jit(lambda lo_, hi_: _ends(
    natural_inclusion(jax.jacfwd(lambda v: _composite(v[0], v[1])))(Interval(lo_, hi_))))
_JACREV_I = jax.jit(lambda lo_, hi_: _ends(
    natural_inclusion(jax.jacrev(lambda v: _composite(v[0], v[1])))(Interval(lo_, hi_))))


@settings(max_examples=80, deadline=None)
@given(st.floats(-3, 3), st.floats(0, 2), st.floats(-3, 3), st.floats(0, 2),
       st.lists(st.tuples(st.floats(0, 1), st.floats(0, 1)), min_size=4, max_size=4))
@pytest.mark.slow
def test_composite_and_jacobian_containment(x0, wx, y0, wy, ts):
    lo_ = jnp.array([x0, y0])
    hi_ = jnp.array([x0 + wx, y0 + wy])
    el, eh = _COMP_I(lo_, hi_)
    jl, jh = _JAC_I(lo_, hi_)
    rl, rh = _JACREV_I(lo_, hi_)
    corners = [(x0, y0), (x0 + wx, y0), (x0, y0 + wy), (x0 + wx, y0 + wy)]
    pts = corners + [(x0 + s * wx, y0 + t * wy) for s, t in ts]
    for px, py in pts:
        px, py = min(px, x0 + wx), min(py, y0 + wy)
        assert _contains(el, eh, _composite_mp(_mp(px), _mp(py)))
        dx, dy = _composite_jac_mp(_mp(px), _mp(py))
        assert _contains(jl[0], jh[0], dx) and _contains(jl[1], jh[1], dy)
        assert _contains(rl[0], rh[0], dx) and _contains(rl[1], rh[1], dy)


def test_interpreter_covers_nested_jit_custom_jvp_where_and_dot():
    def f(v):
        inner = jax.jit(lambda u: jnp.sqrt(u**2 + 1.0))(v)
        relu = jax.nn.relu(v - 0.5)
        sel = jnp.where(v > 0, v, -2 * v)
        M = jnp.array([[1.0, 2.0], [3.0, -4.0]])
        return jnp.sum(M @ inner) + jnp.sum(relu) + jnp.max(sel) + jnp.linalg.norm(v) \
            + jnp.sum(jnp.abs(jnp.concatenate([v, v[::-1]])))

    lo_, hi_ = jnp.array([-0.3, 0.2]), jnp.array([0.4, 0.9])
    enc = natural_inclusion(f)(Interval(lo_, hi_))
    rng = np.random.default_rng(0)
    for _ in range(50):
        p = rng.uniform(np.asarray(lo_), np.asarray(hi_))
        a, b = (mpmath.mpf(float(t)) for t in p)
        inner = [mpmath.sqrt(a**2 + 1), mpmath.sqrt(b**2 + 1)]
        exact = (inner[0] + 2 * inner[1]) + (3 * inner[0] - 4 * inner[1]) \
            + max(a - 0.5, 0) + max(b - 0.5, 0) + max(a if a > 0 else -2 * a,
                                                      b if b > 0 else -2 * b) \
            + mpmath.sqrt(a**2 + b**2) + 2 * (abs(a) + abs(b))
        assert _contains(enc.lower, enc.upper, exact)


def test_pow_with_integer_exponents_through_the_interpreter():
    """``jnp.power(x, 3.0)`` and ``x ** [2., 3.]`` (the ``pow`` primitive, integer-valued)."""
    f = lambda v: jnp.power(v, 3.0) + v ** jnp.array([2.0, 3.0])
    box = Interval(jnp.array([-1.5, -0.5]), jnp.array([0.7, 2.0]))
    enc = natural_inclusion(f)(box)
    for p in np.linspace(np.asarray(box.lower), np.asarray(box.upper), 9):
        a, b = (mpmath.mpf(float(t)) for t in p)
        assert _contains(enc.lower[0], enc.upper[0], a**3 + a**2)
        assert _contains(enc.lower[1], enc.upper[1], b**3 + b**3)


def test_unsupported_primitive_is_named():
    with pytest.raises(UnsupportedPrimitiveError, match="erf"):
        natural_inclusion(lambda x: jax.lax.erf(x))(Interval(0.0, 1.0))


def test_sum_of_many_terms_encloses_exact_sum():
    rng = np.random.default_rng(3)
    vals = rng.standard_normal(1000) * 10.0 ** rng.uniform(-8, 8, 1000)
    enc = iv.reduce_sum(Interval(jnp.asarray(vals)), (0,))
    exact = mpmath.fsum([mpmath.mpf(float(v)) for v in vals])
    assert _contains(enc.lower, enc.upper, exact)


# ------------------------------------------------------------------ affine arithmetic

from etverify.bounds import affine_inclusion  # noqa: E402  (grouped with its tests)

_AFF_I = jax.jit(lambda lo_, hi_: _ends(
    affine_inclusion(lambda v: _composite(v[0], v[1]), intersect=False)(Interval(lo_, hi_))))
def _small(v):
    return v[0] * v[1] ** 2 - jnp.sin(v[0]) * v[1] + jnp.exp(-v[0] ** 2) / (2.0 + v[1])


def _small_jac_mp(x, y):
    e = mpmath.exp(-x**2)
    return (y**2 - mpmath.cos(x) * y - 2 * x * e / (2 + y),
            2 * x * y - mpmath.sin(x) - e / (2 + y) ** 2)


_AFF_SMALL_JAC = jax.jit(lambda lo_, hi_: _ends(
    affine_inclusion(jax.jacfwd(_small), intersect=False)(Interval(lo_, hi_))))


@settings(max_examples=60, deadline=None)
@given(st.floats(-3, 3), st.floats(0, 1), st.floats(-1, 3), st.floats(0, 1),
       st.lists(st.tuples(st.floats(0, 1), st.floats(0, 1)), min_size=4, max_size=4))
@pytest.mark.slow
def test_affine_enclosure_contains_exact_values(x0, wx, y0, wy, ts):
    lo_ = jnp.array([x0, y0])
    hi_ = jnp.array([x0 + wx, y0 + wy])
    el, eh = _AFF_I(lo_, hi_)
    jl, jh = _AFF_SMALL_JAC(lo_, hi_)
    corners = [(x0, y0), (x0 + wx, y0), (x0, y0 + wy), (x0 + wx, y0 + wy)]
    for px, py in corners + [(x0 + s * wx, y0 + t * wy) for s, t in ts]:
        px, py = min(px, x0 + wx), min(py, y0 + wy)
        assert _contains(el, eh, _composite_mp(_mp(px), _mp(py)))
        dx, dy = _small_jac_mp(_mp(px), _mp(py))
        assert _contains(jl[0], jh[0], dx) and _contains(jl[1], jh[1], dy)


_AFF_JAC = jax.jit(lambda lo_, hi_: _ends(affine_inclusion(
    jax.jacfwd(lambda v: _composite(v[0], v[1])), intersect=False)(Interval(lo_, hi_))))


@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(st.floats(-3, 3), st.floats(0, 1), st.floats(-3, 3), st.floats(0, 1))
def test_affine_jacobian_of_composite_contains_exact_values(x0, wx, y0, wy):
    jl, jh = _AFF_JAC(jnp.array([x0, y0]), jnp.array([x0 + wx, y0 + wy]))
    for s_ in (0.0, 0.3, 1.0):
        px, py = x0 + s_ * wx, y0 + (1 - s_) * wy
        dx, dy = _composite_jac_mp(_mp(px), _mp(py))
        assert _contains(jl[0], jh[0], dx) and _contains(jl[1], jh[1], dy)


_AFF_TRIG = jax.jit(lambda lo_, hi_: _ends(affine_inclusion(
    lambda v: jnp.stack([jnp.sin(v[0] + 0.5 * v[1]), jnp.cos(v[0] - v[1])]),
    intersect=False)(Interval(lo_, hi_))))


@settings(max_examples=80, deadline=None)
@given(st.sampled_from([1e-9, 1e-3, 0.3, 4.0, 1e3]), st.floats(-1, 1),
       st.floats(0, 1), st.floats(0, 1), st.floats(0, 1))
def test_affine_sin_cos_enclose_exact_values(scale, centre, wx, wy, t):
    """The second-order Taylor form of sin / cos (``_trig_taylor``): containment against
    mpmath on boxes from 1e-9 wide to wider than a period, centres up to 1e6."""
    x0, y0 = centre * scale * 1e3 if scale >= 1 else centre * 3, -centre
    lo_ = jnp.array([x0, y0])
    hi_ = jnp.array([x0 + wx * scale, y0 + wy * scale])
    el, eh = _AFF_TRIG(lo_, hi_)
    for s_, u_ in ((0, 0), (1, 1), (0, 1), (1, 0), (t, 1 - t)):
        px, py = _mp(x0 + s_ * wx * scale), _mp(y0 + u_ * wy * scale)
        px, py = min(px, _mp(hi_[0])), min(py, _mp(hi_[1]))
        assert _contains(el[0], eh[0], mpmath.sin(px + py / 2))
        assert _contains(el[1], eh[1], mpmath.cos(px - py))


def test_affine_sin_is_second_order_tight_and_never_wider_than_its_range():
    """Width of the affine sin over a box of radius rad about c: within
    2 (|cos c| rad + (|sin c| + rad) rad^2 / 2) (+ rounding); over a wide box, [-1, 1]."""
    f = jax.jit(lambda lo_, hi_: _ends(affine_inclusion(lambda v: jnp.sin(v[0]),
                                                        intersect=False)(Interval(lo_, hi_))))
    for c, rad in ((0.3, 1e-3), (1.2, 0.05), (-2.0, 0.2)):
        lo_, hi_ = f(jnp.array([c - rad]), jnp.array([c + rad]))
        width = float(hi_) - float(lo_)
        assert width <= 2 * (abs(math.cos(c)) * rad + (abs(math.sin(c)) + rad) * rad**2 / 2) \
            * (1 + 1e-9) + 1e-14
    lo_, hi_ = f(jnp.array([-50.0]), jnp.array([70.0]))
    assert -1.0 - 1e-12 <= float(lo_) <= -1.0 and 1.0 <= float(hi_) <= 1.0 + 1e-12


_AFF_ABS = jax.jit(lambda lo_, hi_: _ends(affine_inclusion(
    lambda v: jnp.stack([jnp.abs(v[0] - 0.5 * v[1]), jnp.abs(v[0]) - v[0],
                         jnp.abs(v[0] + v[1]) * (v[0] + v[1])]),
    intersect=False)(Interval(lo_, hi_))))


@settings(max_examples=80, deadline=None)
@given(st.floats(-3, 3), st.floats(0, 2), st.floats(-3, 3), st.floats(0, 2),
       st.floats(0, 1), st.floats(0, 1))
def test_affine_abs_encloses_exact_values(x0, wx, y0, wy, s_, t):
    """``|x|`` of an affine form (one sign: the form itself; straddling 0: the chord's slope)
    contains the exact values at the corners and a sampled point of the box."""
    lo_, hi_ = jnp.array([x0, y0]), jnp.array([x0 + wx, y0 + wy])
    el, eh = _AFF_ABS(lo_, hi_)
    for a, b in ((0, 0), (1, 1), (0, 1), (1, 0), (s_, t)):
        px, py = min(_mp(x0 + a * wx), _mp(hi_[0])), min(_mp(y0 + b * wy), _mp(hi_[1]))
        exact = (abs(px - py / 2), abs(px) - px, abs(px + py) * (px + py))
        for k in range(3):
            assert _contains(el[k], eh[k], exact[k])


def test_affine_abs_keeps_the_symbols_of_a_form_of_one_sign():
    """``|x| - x`` over a box where ``x > 0`` is 0 up to rounding (the interval rule gives
    ``+- width``), and ``|x| x`` of a positive form is second-order tight like ``x^2``."""
    f = jax.jit(lambda lo_, hi_: _ends(affine_inclusion(
        lambda v: jnp.stack([jnp.abs(v[0] + v[1]) - (v[0] + v[1]),
                             jnp.abs(v[0] + v[1]) * (v[0] + v[1]) - (v[0] + v[1]) ** 2]),
        intersect=False)(Interval(lo_, hi_))))
    lo_, hi_ = f(jnp.array([1.0, 2.0]), jnp.array([1.2, 2.2]))
    assert float(lo_[0]) <= 0.0 <= float(hi_[0]) and float(hi_[0] - lo_[0]) < 1e-12
    assert float(lo_[1]) <= 0.0 <= float(hi_[1]) and float(hi_[1] - lo_[1]) <= 4 * 0.2**2


_AFF_PRODUCTS = jax.jit(lambda lo_, hi_: _ends(affine_inclusion(
    lambda v: jnp.stack([(v[0] + 2.0 * v[1]) * (v[0] - v[1]), (v[0] - 3.0 * v[1]) * v[1] * v[0],
                         (v[0] + v[1]) * (v[1] + v[0]) - (v[0] + v[1]) ** 2]),
    intersect=False)(Interval(lo_, hi_))))


@settings(max_examples=40, deadline=None)
@given(st.floats(-3, 3), st.floats(0, 1), st.floats(-3, 3), st.floats(0, 1),
       st.floats(0, 1), st.floats(0, 1))
def test_affine_products_enclose_exact_values(x0, wx, y0, wy, s_, t):
    """Products of forms that share symbols (the diagonal ``p_k eps_k^2`` taken one-sided)
    contain the exact values (mpmath) at the corners and a sampled point; a product of one
    value with itself, written as two forms, is as tight as its square (``rad^2``)."""
    lo_, hi_ = jnp.array([x0, y0]), jnp.array([x0 + wx, y0 + wy])
    el, eh = _AFF_PRODUCTS(lo_, hi_)
    for a, b in ((0, 0), (1, 1), (0, 1), (1, 0), (s_, t)):
        px, py = min(_mp(x0 + a * wx), _mp(hi_[0])), min(_mp(y0 + b * wy), _mp(hi_[1]))
        exact = ((px + 2 * py) * (px - py), (px - 3 * py) * py * px, mpmath.mpf(0))
        for k in range(3):
            assert _contains(el[k], eh[k], exact[k])
    # x x - x^2 with x of radius R = (wx + wy) / 2: the two remainders, R^2 - sum h_k^2 / 2
    # (the product) and R^2 / 2 (the square), make a width of 3 R^2 - sum h_k^2 (the rule
    # that bounds the product's by R^2 gives 3 R^2)
    rad, diag = 0.5 * (wx + wy), (0.5 * wx) ** 2 + (0.5 * wy) ** 2
    assert float(eh[2] - el[2]) <= (3 * rad ** 2 - diag) * (1 + 1e-9) + 1e-12


def test_affine_cancels_feedback_linearization_to_second_order():
    """-3 (a + b)^2 + 3 (a + b)^2 + k: natural intervals give k +- 6|X| w, affine k +- 3 rad^2."""
    def entry(v):
        x = v[0] + v[1]
        return -3.0 * x**2 + 3.0 * (v[0] + v[1]) ** 2 - 20.0

    box = Interval(jnp.array([1.0, 2.0]), jnp.array([1.2, 2.2]))
    nat = natural_inclusion(entry)(box)
    aff = affine_inclusion(entry, intersect=False)(box)
    rad = 0.2  # 0.1 + 0.1
    assert float(aff.lower) <= -20.0 <= float(aff.upper)
    assert float(aff.upper) - float(aff.lower) <= 2 * 3 * rad**2 * (1 + 1e-9) + 1e-12
    assert float(nat.upper) - float(nat.lower) >= 10 * (float(aff.upper) - float(aff.lower))


def test_bound_kernels_compiled_with_their_xla_options_give_the_same_numbers():
    """interval_jit (XLA:CPU's elemental emitter, chosen for compile time) must not change
    a single bit of an enclosure against XLA's default compilation."""
    from etverify._config import interval_compiler_options, interval_jit
    from etverify.problem import load_problem

    assert isinstance(interval_compiler_options(), dict)
    problem = load_problem("spring")
    F = natural_inclusion(jax.jacfwd(lambda z: problem.plant(z[:2] + z[2:4],
                                                               problem.controller(z))))

    def ends(lo_, hi_):
        J = F(Interval(lo_, hi_))
        return J.lower, J.upper

    rng = np.random.default_rng(7)
    c = rng.uniform(-5, 5, (512, problem.xi_dim))
    w = rng.uniform(0, 1, (512, problem.xi_dim)) * 10.0 ** rng.integers(-9, 1, (512, 1))
    lo_, hi_ = c - w, c + w
    default = jax.jit(jax.vmap(ends))(lo_, hi_)
    chosen = interval_jit(jax.vmap(ends))(lo_, hi_)
    for a, b in zip(default, chosen):
        assert np.array_equal(np.asarray(a), np.asarray(b))
