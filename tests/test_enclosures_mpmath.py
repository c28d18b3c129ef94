"""The elementary enclosures hold the true range, computed by mpmath at 50 digits, over wide
argument ranges: point intervals and wide intervals, through ``etverify.bounds.interval`` and
through the jaxpr interpreter's rules (``natural_inclusion``).

The reference is the exact range of the function over the interval (monotone functions: the
ends; sin/cos: the ends and every extremum ``pi/2 + k pi`` inside, located in mpmath), so a
rounding error in an endpoint value, a constant (ln 2, pi) or the phase test shows up as a
missed containment. The default run draws a few hundred intervals per function;
``-m slow`` runs the larger sweep.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap
import zlib

import jax
import jax.numpy as jnp
import mpmath
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import etverify  # noqa: F401  (float64)
from etverify.bounds import Interval, natural_inclusion
from etverify.bounds import interval as iv

mpmath.mp.dps = 50

BATCH = 32  # intervals per jitted call (one compiled shape per function)
TRIG_MAX = iv.TRIG_MAX_ARG


def _mp(x: float):
    return mpmath.mpf(float(x))


def _real_cbrt(x):
    return mpmath.sign(x) * mpmath.cbrt(abs(x))


def _sigmoid(x):
    return 1 / (1 + mpmath.exp(-x))


# name: (enclosure of an Interval, mpmath function, domain (lo, hi), increasing?)
# Domains run to where the result overflows or underflows.
MONOTONE = {
    "exp": (iv.exp, mpmath.exp, (-800.0, 800.0), True),
    "exp2": (iv.exp2, lambda x: mpmath.power(2, x), (-1200.0, 1200.0), True),
    "expm1": (iv.expm1, mpmath.expm1, (-800.0, 800.0), True),
    "log": (iv.log, mpmath.log, (0.0, 1e308), True),
    "log1p": (iv.log1p, mpmath.log1p, (-1.0, 1e308), True),
    "sqrt": (iv.sqrt, mpmath.sqrt, (0.0, 1e308), True),
    "tanh": (iv.tanh, mpmath.tanh, (-1e300, 1e300), True),
    "arctan": (iv.arctan, mpmath.atan, (-1e300, 1e300), True),
    "logistic": (iv.logistic, _sigmoid, (-1e300, 1e300), True),
    "power_0.5": (lambda a: iv.power(a, 0.5), lambda x: x ** mpmath.mpf(0.5), (1e-300, 1e300),
                  True),
    "power_2.5": (lambda a: iv.power(a, 2.5), lambda x: x ** mpmath.mpf(2.5), (1e-100, 1e100),
                  True),
    "power_-0.7": (lambda a: iv.power(a, -0.7), lambda x: x ** mpmath.mpf(-0.7),
                   (1e-300, 1e300), False),
    # through the interpreter's rules (natural_inclusion of the jax.numpy function)
    "ni_exp2": (natural_inclusion(jnp.exp2), lambda x: mpmath.power(2, x), (-1200.0, 1200.0),
                True),
    "ni_exp": (natural_inclusion(jnp.exp), mpmath.exp, (-800.0, 800.0), True),
    "ni_expm1": (natural_inclusion(jnp.expm1), mpmath.expm1, (-800.0, 800.0), True),
    "ni_log": (natural_inclusion(jnp.log), mpmath.log, (1e-300, 1e308), True),
    "ni_log1p": (natural_inclusion(jnp.log1p), mpmath.log1p, (-1.0, 1e308), True),
    "ni_sqrt": (natural_inclusion(jnp.sqrt), mpmath.sqrt, (0.0, 1e308), True),
    "ni_cbrt": (natural_inclusion(jnp.cbrt), _real_cbrt, (-1e300, 1e300), True),
    "ni_tanh": (natural_inclusion(jnp.tanh), mpmath.tanh, (-1e300, 1e300), True),
    "ni_arctan": (natural_inclusion(jnp.arctan), mpmath.atan, (-1e300, 1e300), True),
    "ni_logistic": (natural_inclusion(jax.nn.sigmoid), _sigmoid, (-1e300, 1e300), True),
    "ni_pow_1.5": (natural_inclusion(lambda x: jnp.power(x, 1.5)),
                   lambda x: x ** mpmath.mpf(1.5), (1e-150, 1e150), True),
    "ni_cube": (natural_inclusion(lambda x: x**3), lambda x: x**3, (-1e100, 1e100), True),
}

# integer powers: (k, domain); negative k on one side of 0 (the range is unbounded across it)
INTEGER_POW = {
    "ipow_2": (2, (-1e150, 1e150)),
    "ipow_3": (3, (-1e100, 1e100)),
    "ipow_4": (4, (-1e75, 1e75)),
    "ipow_7": (7, (-1e40, 1e40)),
    "ipow_-1": (-1, (1e-300, 1e300)),
    "ipow_-2": (-2, (1e-150, 1e150)),
    "ipow_-3": (-3, (-1e100, -1e-100)),
    "ni_ipow_5": (5, (-1e60, 1e60)),
}

TRIG = {
    "sin": (iv.sin, "sin"),
    "cos": (iv.cos, "cos"),
    "ni_sin": (natural_inclusion(jnp.sin), "sin"),
    "ni_cos": (natural_inclusion(jnp.cos), "cos"),
}


def _ipow_fn(name):
    k = INTEGER_POW[name][0]
    if name.startswith("ni_"):
        return natural_inclusion(lambda x: jax.lax.integer_pow(x, k))
    return lambda a: iv.integer_pow(a, k)


def _enclosure_fn(name):
    if name in MONOTONE:
        return MONOTONE[name][0]
    if name in INTEGER_POW:
        return _ipow_fn(name)
    return TRIG[name][0]


_JITTED: dict = {}


def _enclose(name, los, his):
    """Ends of the enclosure of ``name`` over each ``[los[i], his[i]]`` (one jitted call)."""
    if name not in _JITTED:
        fn = _enclosure_fn(name)
        _JITTED[name] = jax.jit(lambda l_, h_: (lambda r: (r.lower, r.upper))(
            fn(Interval(l_, h_))))
    n = len(los)
    pad = (-n) % BATCH
    l_ = np.concatenate([np.asarray(los, np.float64), np.full(pad, los[0])])
    h_ = np.concatenate([np.asarray(his, np.float64), np.full(pad, his[0])])
    out_l, out_h = [], []
    for i in range(0, len(l_), BATCH):
        a, b = _JITTED[name](jnp.asarray(l_[i:i + BATCH]), jnp.asarray(h_[i:i + BATCH]))
        out_l.append(np.asarray(a))
        out_h.append(np.asarray(b))
    return np.concatenate(out_l)[:n], np.concatenate(out_h)[:n]


# --------------------------------------------------------------- exact ranges in mpmath


def _trig_range(kind, lo_, hi_):
    """Exact range of sin/cos over ``[lo_, hi_]``: the ends and any extremum inside."""
    a, b = _mp(lo_), _mp(hi_)
    f = mpmath.sin if kind == "sin" else mpmath.cos
    fa, fb = f(a), f(b)
    low, high = min(fa, fb), max(fa, fb)
    two_pi = 2 * mpmath.pi
    top, bottom = (mpmath.pi / 2, -mpmath.pi / 2) if kind == "sin" else (0, mpmath.pi)
    if mpmath.floor((b - top) / two_pi) >= mpmath.ceil((a - top) / two_pi):
        high = mpmath.mpf(1)
    if mpmath.floor((b - bottom) / two_pi) >= mpmath.ceil((a - bottom) / two_pi):
        low = mpmath.mpf(-1)
    return low, high


def _true_range(name, lo_, hi_):
    """``(low, high)`` in mpmath, or ``None`` where the box leaves the function's domain."""
    if name in MONOTONE:
        _, f, _, increasing = MONOTONE[name]
        if name.endswith("log") or name.endswith("log1p"):
            edge = 0 if name.endswith("log") else -1
            if lo_ <= edge:
                return (mpmath.mpf("-inf"), f(_mp(hi_)) if hi_ > edge else mpmath.mpf("-inf"))
        fa, fb = f(_mp(lo_)), f(_mp(hi_))
        return (fa, fb) if increasing else (fb, fa)
    if name in INTEGER_POW:
        k = INTEGER_POW[name][0]
        vals = [_mp(lo_) ** k, _mp(hi_) ** k]
        if k > 0 and lo_ <= 0 <= hi_:
            vals.append(mpmath.mpf(0))
        return min(vals), max(vals)
    return _trig_range(TRIG[name][1], lo_, hi_)


def _check(name, los, his):
    el, eh = _enclose(name, los, his)
    for a, b, lo_e, hi_e in zip(los, his, el, eh):
        exact = _true_range(name, float(a), float(b))
        assert not (math.isnan(lo_e) or math.isnan(hi_e)), (name, a, b)
        assert _mp(lo_e) <= exact[0], (name, a, b, float(lo_e), exact[0])
        assert exact[1] <= _mp(hi_e), (name, a, b, float(hi_e), exact[1])
    return el, eh


# ------------------------------------------------------------------------ argument draws


def _domain(name):
    if name in MONOTONE:
        return MONOTONE[name][2]
    if name in INTEGER_POW:
        return INTEGER_POW[name][1]
    return (-TRIG_MAX, TRIG_MAX)


def _log_uniform(rng, lo_, hi_, n):
    """Floats in ``[lo_, hi_]`` spread over every order of magnitude in it (and over plain
    uniform values), so that huge, tiny and moderate arguments all occur."""
    mags = []
    for bound in (lo_, hi_):
        if bound != 0:
            mags.append(abs(bound))
    top = math.log10(max(mags)) if mags else 0.0
    e = rng.uniform(-300, top, n)
    sign = 1.0 if lo_ >= 0 else -1.0 if hi_ <= 0 else rng.choice([-1.0, 1.0], n)
    x = sign * 10.0**e
    x = np.where(rng.random(n) < 0.3, rng.uniform(lo_, hi_, n), x)
    return np.clip(x, lo_, hi_)


def _draw_boxes(rng, name, n):
    lo_, hi_ = _domain(name)
    a = _log_uniform(rng, lo_, hi_, n)
    b = _log_uniform(rng, lo_, hi_, n)
    point = rng.random(n) < 0.4
    b = np.where(point, a, b)
    near = rng.random(n) < 0.3  # narrow boxes: a few ulp to a relative 1e-6
    b = np.where(near & ~point, a + np.abs(a) * 10.0 ** rng.uniform(-15, -6, n), b)
    b = np.clip(b, lo_, hi_)
    return np.minimum(a, b), np.maximum(a, b)


ALL = sorted(MONOTONE) + sorted(INTEGER_POW) + sorted(TRIG)


@pytest.mark.parametrize("name", ALL)
def test_batch_of_wide_and_point_intervals(name):
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    los, his = _draw_boxes(rng, name, 48)
    _check(name, los, his)


@pytest.mark.slow
@pytest.mark.parametrize("name", ALL)
def test_large_sweep_of_intervals(name):
    rng = np.random.default_rng(1 + zlib.crc32(name.encode()))
    los, his = _draw_boxes(rng, name, 4000)
    _check(name, los, his)


def _boxes(name):
    lo_, hi_ = _domain(name)
    value = st.floats(min_value=lo_, max_value=hi_, allow_nan=False, allow_infinity=False)

    @st.composite
    def box(draw):
        a = draw(value)
        b = a if draw(st.booleans()) else draw(value)
        return min(a, b), max(a, b)

    return st.lists(box(), min_size=1, max_size=BATCH)


@pytest.mark.parametrize("name", ["exp2", "ni_exp2", "exp", "log", "log1p", "expm1", "sin",
                                  "cos", "ni_sin", "tanh", "ni_cbrt", "logistic", "arctan",
                                  "power_2.5", "ipow_3", "ni_pow_1.5"])
def test_hypothesis_intervals(name):
    @settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(_boxes(name))
    def check(boxes):
        _check(name, [b[0] for b in boxes], [b[1] for b in boxes])

    check()


# ------------------------------------------------------------------- targeted edge cases


def test_enclosed_constants_bracket_the_real_ones():
    """Each constant pair is two adjacent floats with the real constant strictly between."""
    for low, high, exact in [(iv.LN2_LO, iv.LN2_HI, mpmath.log(2)),
                             (iv.PI_LO, iv.PI_HI, mpmath.pi),
                             (iv.HALF_PI_LO, iv.HALF_PI_HI, mpmath.pi / 2),
                             (iv.TWO_PI_LO, iv.TWO_PI_HI, 2 * mpmath.pi)]:
        assert _mp(low) < exact < _mp(high)
        assert math.nextafter(low, math.inf) == high


def test_exp2_of_integers_contains_the_exact_power_and_is_tight():
    """2**k is exact in floats; the enclosure holds it. ``exp(k [ln 2])`` is as wide as the
    enclosure of ``k ln 2`` allows: about ``|k| ln 2`` ulp relative, plus the padding, which is
    relative down to about 1e-292 and ``PAD_ULPS TINY`` a side below (a smaller pad would be
    subnormal, which the CPU flushes to 0)."""
    ks = np.arange(-1000, 1001, 7, dtype=np.float64)
    el, eh = _check("exp2", ks, ks)
    relative = (64 + 2 * np.abs(ks)) * iv.EPS * 2.0**ks
    assert np.all(eh - el <= relative + 2 * (iv.PAD_ULPS + 1) * iv.TINY)
    normal_pad = 2.0**ks > 1e-290
    assert np.all((eh - el <= relative)[normal_pad])


def test_trig_extrema_of_huge_arguments_are_found():
    """Boxes around ``pi/2 + 2 k pi`` (``|x|`` up to TRIG_MAX_ARG) hold the maximum 1 of sin,
    and around ``pi + 2 k pi`` the minimum -1 of cos: boxes of two adjacent floats (the
    endpoint padding covers those) and boxes whose ends lie 1e-6 to 0.3 from the extremum,
    where only the phase test can add it."""
    rng = np.random.default_rng(7)
    for kind, offset in (("sin", mpmath.pi / 2), ("cos", mpmath.pi)):
        los, his = [], []
        for k in rng.integers(-int(TRIG_MAX / 7), int(TRIG_MAX / 7), 32):
            t = offset + 2 * mpmath.pi * int(k)
            a = float(t)
            a = a if _mp(a) < t else math.nextafter(a, -math.inf)
            los.append(a)
            his.append(math.nextafter(a, math.inf))
            below, above = 10.0 ** rng.uniform(-6, -0.5, 2)
            los.append(float(t - below))
            his.append(float(t + above))
        el, eh = _check(kind, los, his)
        if kind == "sin":
            assert np.all(eh == 1.0)
        else:
            assert np.all(el == -1.0)


def test_point_enclosures_are_narrow():
    """Containment alone would pass for [-inf, inf]: point enclosures are a few ulp wide
    (sin/cos: a few ulp of the argument's magnitude)."""
    xs = np.array([1e-300, 1e-10, 0.3, 1.0, 2.5, 17.0, 300.0])
    for name in ["exp", "exp2", "expm1", "log", "log1p", "sqrt", "tanh", "arctan", "ni_cbrt"]:
        el, eh = _enclose(name, xs, xs)
        # exp2 inherits the relative width |x| ulp of the enclosure of their exponent
        rel = 64 + (2 * xs if name == "exp2" else 0.0)
        width_ok = eh - el <= rel * iv.EPS * np.abs(0.5 * (el + eh)) + 1e-300
        assert np.all(width_ok), (name, el, eh)
    xs = np.array([0.3, 17.0, 1e4, 1e8])
    for name in ["sin", "cos"]:
        el, eh = _enclose(name, xs, xs)
        assert np.all(eh - el <= 64 * iv.EPS * (1.0 + xs)), (name, el, eh)


# Where XLA's CPU functions are off by more than the pad: log1p by up to 129 ulp on about
# (-0.5, -0.3) (most at 1 + x = 1/sqrt(2)); exp's results below about 1e-292, where a relative
# pad is subnormal and flushed to 0 (x in about [-708, -672]).
HARD_POINTS = {
    "log1p": [-0.375, -0.41421356237309503, -0.4142135623, -0.41421189999999997, -0.3, -0.5],
    "exp": [-675.3582149743312, -698.3454006781265, -674.7353035446881, -707.0, -672.5],
}


@pytest.mark.parametrize("name", sorted(HARD_POINTS))
def test_points_where_the_cpu_function_is_least_accurate(name):
    x = np.asarray(HARD_POINTS[name], np.float64)
    _check(name, x, x)
    # op by op too (outside a jit nothing is fused, and the flush of a subnormal pad shows)
    fn, exact_fn = MONOTONE[name][0], MONOTONE[name][1]
    enc = fn(Interval(x, x))
    for v, lo_e, hi_e in zip(x, np.asarray(enc.lower), np.asarray(enc.upper)):
        exact = exact_fn(mpmath.mpf(float(v)))
        assert _mp(lo_e) <= exact <= _mp(hi_e), (name, float(v), float(lo_e), float(hi_e))


def test_log_of_subnormal_and_log1p_just_above_minus_one():
    """A subnormal lower end (built raw, so not moved to 0) and the float next to -1."""
    sub = jax.jit(lambda a: iv.log(Interval._raw(a, jnp.float64(1.0))).lower)(5e-324)
    assert _mp(sub) <= mpmath.log(_mp(5e-324))
    above = math.nextafter(-1.0, 0.0)
    el, eh = _check("log1p", [above, above], [above, 0.5])
    assert el[0] > -40.0  # finite and tight: log(2^-53) = -36.7


# --------------------------------------------------------------------- nothing at import

_NO_BACKEND = textwrap.dedent("""
    import os, sys, types
    import jax
    jax.config.update("jax_enable_x64", True)
    from jax._src import xla_bridge
    {parent}
    import etverify.bounds
    from etverify.bounds import interval as iv
    assert iv.exact_rounding.cache_info().currsize == 0
    print("BACKENDS", xla_bridge.backends_are_initialized())
    # first use inside a trace (jit of vmap): the self-test still runs on concrete values
    f = jax.jit(jax.vmap(lambda a: iv.add(iv.Interval(a), iv.Interval(0.0)).upper))
    assert float(f(jax.numpy.asarray([400.0]))[0]) == 400.0  # exact: no outward step
    print("EXACT", iv.exact_rounding())
""")

# The bounds modules without the package's own __init__ (a bare parent package), so that
# this checks only the bounds part's import-time work.
_BARE_PARENT = ("pkg = types.ModuleType('etverify'); "
                "pkg.__path__ = [os.path.join({root!r}, 'etverify')]; "
                "sys.modules['etverify'] = pkg")


def _run_fresh(code):
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, PYTHONPATH=root + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out = subprocess.run([sys.executable, "-c", code.replace("{root!r}", repr(root))],
                         capture_output=True, text=True, env=env, timeout=300, check=True)
    return out.stdout


def test_importing_the_bounds_modules_starts_no_jax_backend():
    out = _run_fresh(_NO_BACKEND.format(parent=_BARE_PARENT))
    assert "BACKENDS False" in out and "EXACT True" in out, out


# -------------------------------------------- pads outside the elementary functions


@pytest.mark.parametrize("P", [
    [[2.0, 0.5], [0.5, 1.0]],  # well conditioned: the float inverse's 1e-9 pad is enough
    [[1.0, 1.0 - 1e-13], [1.0 - 1e-13, 1.0]],  # condition ~2e13
    # nearly singular, where the float inverse's error exceeds the 1e-9 pad
    [[1.0, 0.9511467134600077], [0.9511467134600077, 0.9046800706458055]],
    [[1.0 / (i + j + 1) for j in range(7)] for i in range(7)],  # Hilbert, condition ~5e8
])
def test_xt_half_widths_hold_the_sublevel_set(P):
    """``sqrt(alpha2 (P^-1)_jj)``, the extent of ``{x^T P x <= alpha2}`` along axis j, with
    ``P^-1`` from mpmath at 50 digits, lies within the half-widths."""
    from types import SimpleNamespace

    from etverify.bounds import xt_half_widths

    lyap = SimpleNamespace(P=np.array(P), alpha2=lambda s: 1.5 * s * s)
    R = 0.7
    hw = xt_half_widths(lyap, R)
    Pinv = mpmath.inverse(mpmath.matrix([[mpmath.mpf(v) for v in row] for row in P]))
    a2 = mpmath.mpf(1.5) * _mp(R) ** 2
    for j in range(len(P)):
        assert mpmath.sqrt(a2 * Pinv[j, j]) <= _mp(hw[j]), (j, hw[j])
        assert _mp(hw[j]) <= mpmath.sqrt(a2 * Pinv[j, j]) * (1 + mpmath.mpf(2e-9))


def _spring_case2_exact(phase):
    """Case II's reference at ``phase`` in mpmath: breakpoints ``-sin t = (j + 1/2) 0.1`` and
    the piecewise-quadratic ``xd`` from ``CASE2_XD0``, all at 50 digits (none of the float
    schedule)."""
    from etverify.problem import spring

    q = mpmath.mpf(spring.QUANTUM)
    two_pi = 2 * mpmath.pi
    times = {mpmath.mpf(0), two_pi}
    for j in range(-10, 10):
        level = (j + mpmath.mpf(0.5)) * q
        times.add(mpmath.asin(-level) % two_pi)
        times.add((mpmath.pi - mpmath.asin(-level)) % two_pi)
    times = sorted(times)
    x1, x2 = (_mp(v) for v in spring.CASE2_XD0)
    start, state = [], []
    for a, b in zip(times[:-1], times[1:]):
        v = q * mpmath.nint(-mpmath.sin((a + b) / 2) / q)
        start.append((a, v))
        state.append((x1, x2))
        dt = b - a
        x1, x2 = x1 + x2 * dt + v * dt * dt / 2, x2 + v * dt
    drift1 = x1 - _mp(spring.CASE2_XD0[0])
    t = _mp(phase)
    periods = mpmath.floor(t / two_pi)
    rem = t - periods * two_pi
    i = max(k for k, (a, _) in enumerate(start) if a <= rem)
    (a, v), (s1, s2) = start[i], state[i]
    dt = rem - a
    xd = [s1 + periods * drift1 + s2 * dt + v * dt * dt / 2, s2 + v * dt]
    return xd + [-mpmath.sin(t), -mpmath.cos(t)]


def _built_in_references():
    from etverify.problem import pendulum, spring

    amp = 0.8
    return [
        (spring.CASE1, lambda t: [mpmath.pi / 3 + mpmath.sin(t), mpmath.cos(t), -mpmath.sin(t),
                                  -mpmath.cos(t)]),
        (spring.CASE2, _spring_case2_exact),
        (pendulum.make_sine_reference(amp), lambda t: [amp * mpmath.sin(t), amp * mpmath.cos(t),
                                                  -amp * mpmath.sin(t), -amp * mpmath.cos(t)]),
    ]


def test_reference_cells_pad_covers_the_float_evaluation_of_built_in_references():
    """certify's reference cells pad the float ``[xd; w](theta)`` by ``1e-9 (1 + |r|)``: for
    the built-in references the float value is within 1e-13 (1 + |r|) of the exact one."""
    rng = np.random.default_rng(3)
    phases = np.concatenate([rng.uniform(0.0, 4 * math.pi, 60), [0.0, math.pi, 2 * math.pi]])
    for reference, exact in _built_in_references():
        vals = jax.jit(jax.vmap(lambda p, r=reference: jnp.concatenate(r.initial(p)[:2])))(
            jnp.asarray(phases))
        for p, row in zip(phases, np.asarray(vals)):
            for got, want in zip(row, exact(p)):
                assert abs(_mp(got) - want) <= mpmath.mpf(1e-13) * (1 + abs(want)), (
                    reference.name, p, got, want)


@settings(max_examples=200, deadline=None)
@given(st.floats(min_value=0.0, max_value=1e300, allow_nan=False),
       st.lists(st.floats(min_value=-1e150, max_value=1e150, allow_nan=False), min_size=1,
                max_size=6))
def test_host_scalar_bounds(x, v):
    """The host-float helpers behind T (eqn:T_case1..3): log1p_dn_f and norm_up_f bound the
    mpmath values from the stated side."""
    assert _mp(iv.log1p_dn_f(x)) <= mpmath.log1p(_mp(x))
    assert mpmath.sqrt(mpmath.fsum(_mp(t) ** 2 for t in v)) <= _mp(iv.norm_up_f(v))


def _atan2_boxes(rng, count):
    """Boxes of (y, x): wide and narrow, at every angle, some across the cut {y = 0, x <= 0}
    or holding the origin, some with an end at 0 exactly."""
    centre = rng.standard_normal((count, 2)) * np.exp(rng.uniform(-8, 8, (count, 1)))
    half = np.abs(centre) * np.exp(rng.uniform(-12, 1, (count, 2)))
    lo, hi = centre - half, centre + half
    a, b = count // 8, count // 4
    hi[:a, 0] = np.abs(hi[:a, 0]) + 1e-3
    lo[:a, 0] = 0.0  # y from 0 (on the cut where x <= 0)
    lo[a:b, 1] = -np.abs(lo[a:b, 1]) - 1e-3
    hi[a:b, 1] = 0.0  # x up to 0
    return lo, hi


def test_atan2_encloses_its_range_on_boxes():
    """atan2 over boxes of (y, x): every corner and random point's atan2 (mpmath, 50 digits)
    lies in the enclosure; off the branch cut the ends are the corners' extremes within a few
    ulps (the range of a function monotone along axis-parallel segments); on it, [-pi, pi]."""
    rng = np.random.default_rng(11)
    lo, hi = _atan2_boxes(rng, 256)
    y = Interval(jnp.asarray(lo[:, 0]), jnp.asarray(hi[:, 0]))
    x = Interval(jnp.asarray(lo[:, 1]), jnp.asarray(hi[:, 1]))
    enc = jax.jit(iv.arctan2)(y, x)
    via_rule = natural_inclusion(jnp.arctan2)(y, x)
    e_lo, e_hi = np.asarray(enc.lower), np.asarray(enc.upper)
    assert np.array_equal(e_lo, np.asarray(via_rule.lower))
    assert np.array_equal(e_hi, np.asarray(via_rule.upper))
    for k in range(len(lo)):
        ys = [lo[k, 0], hi[k, 0], *rng.uniform(lo[k, 0], hi[k, 0], 6)]
        xs = [lo[k, 1], hi[k, 1], *rng.uniform(lo[k, 1], hi[k, 1], 6)]
        values = [mpmath.atan2(_mp(y), _mp(x)) for y in ys for x in xs]
        assert all(_mp(e_lo[k]) <= v <= _mp(e_hi[k]) for v in values), (k, lo[k], hi[k])
        on_cut = lo[k, 1] <= 0 and lo[k, 0] <= 0 <= hi[k, 0]
        if on_cut:
            assert e_lo[k] == -iv.PI_HI and e_hi[k] == iv.PI_HI
        else:
            corners = [mpmath.atan2(_mp(y), _mp(x)) for y in (lo[k, 0], hi[k, 0])
                       for x in (lo[k, 1], hi[k, 1])]
            span = abs(max(corners)) + abs(min(corners)) + mpmath.mpf(1e-300)
            assert _mp(e_lo[k]) >= min(corners) - 16 * 2.0**-52 * span
            assert _mp(e_hi[k]) <= max(corners) + 16 * 2.0**-52 * span
