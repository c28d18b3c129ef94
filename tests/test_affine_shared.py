"""Affine forms with shared remainder symbols (etverify/bounds/_affine_shared.py): a value
computed in two places cancels, different values never share, enclosures stay sound."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from etverify.bounds import Interval, affine_inclusion
from etverify.bounds._affine_shared import SharedPlan


def _enclose(fun, lo, hi, shared):
    out = jax.jit(lambda a, b: affine_inclusion(fun, intersect=False, shared=shared)(
        Interval(a, b)))(jnp.asarray(lo, jnp.float64), jnp.asarray(hi, jnp.float64))
    return float(out.lower), float(out.upper)


def _plant_minus_controller(y):
    # the plant's cube of (xt + xd)[0] and a controller's cube of [xt; xd][0] + [xt; xd][2]
    xt, xd = y[:2], y[2:4]
    plant = -((xt + xd)[0]) ** 3 + 2.0 * xt[1]
    xi = jnp.concatenate([xt, xd])
    control = (xi[0] + xi[2]) ** 3
    return plant + control  # = 2 xt_1 exactly


def test_a_cube_computed_twice_cancels():
    lo = np.array([0.8, -0.4, 1.1, 0.2])
    hi = lo + np.array([0.3, 0.1, 0.2, 0.05])
    plain = _enclose(_plant_minus_controller, lo, hi, False)
    shared = _enclose(_plant_minus_controller, lo, hi, True)
    exact = (2.0 * lo[1], 2.0 * hi[1])  # closed form: 2 xt_1
    assert shared[0] <= exact[0] and shared[1] >= exact[1]
    assert shared[0] >= exact[0] - 1e-12 and shared[1] <= exact[1] + 1e-12
    # the two remainders of the plain enclosure add: it is wider by far
    assert (plain[1] - plain[0]) > (exact[1] - exact[0]) + 0.1
    plan = SharedPlan(jax.make_jaxpr(_plant_minus_controller)(jnp.zeros(4)), (4,))
    assert len(plan.symbols) == 1 and plan.K == 5


def test_one_function_on_two_different_values_shares_nothing():
    """A jitted helper called on ``x0`` and on ``x1``: its two results are different values,
    and the difference's enclosure must hold its exact range."""
    cube = jax.jit(lambda v: v ** 3 + jnp.sin(v))

    def f(y):
        return cube(y[0]) - cube(y[1])

    lo, hi = np.array([0.1, 0.1]), np.array([0.6, 0.6])
    low, up = _enclose(f, lo, hi, True)
    g = lambda v: v ** 3 + np.sin(v)  # noqa: E731  increasing on the box
    assert low <= g(lo[0]) - g(hi[1]) and up >= g(hi[0]) - g(lo[1])
    # the same helper on the same value twice (reached two ways) is one value
    low2, up2 = _enclose(lambda y: cube(y[0]) - cube(jnp.concatenate([y, y])[2]), lo, hi,
                         True)
    assert low2 <= 0.0 <= up2 and up2 - low2 < 1e-12


def test_a_norm_squared_through_sqrt_is_the_sum_of_squares():
    def f(y):
        return jnp.sqrt(jnp.sum(y ** 2)) ** 2 - jnp.sum(y ** 2)

    lo, hi = np.array([0.5, -1.0]), np.array([0.7, -0.6])
    low, up = _enclose(f, lo, hi, True)
    assert low <= 0.0 <= up and up - low < 1e-12
    plain = _enclose(f, lo, hi, False)
    assert plain[1] - plain[0] > 1e-3


def _composite(z):
    y, a, b = z[:3], z[3], z[4]
    u = y[0] * y[1] + a * y[2]
    s = jnp.sin(u) * y[2] - (y[0] * y[1] + a * y[2]) ** 2
    # look-alikes that are other values: a numbering that confused them would cancel them
    other = b * jnp.sin(y[0] * y[1] - a * y[2]) ** 3 + y[0] ** 2 * y[1] - y[0] ** 3 * y[1]
    return s + b * jnp.sin(y[1] * y[0] + y[2] * a) ** 3 - y[2] * jnp.sin(u) - other


_COMPOSITE = {shared: jax.jit(lambda lo, hi, shared=shared: affine_inclusion(
    _composite, intersect=False, shared=shared)(Interval(lo, hi))) for shared in (False, True)}
_COMPOSITE_POINTS = jax.jit(jax.vmap(_composite))


@settings(max_examples=80, deadline=None)
@given(c=st.lists(st.floats(-2.0, 2.0), min_size=3, max_size=3),
       w=st.lists(st.floats(1e-3, 0.8), min_size=3, max_size=3),
       a=st.floats(-2.0, 2.0), b=st.floats(-2.0, 2.0))
def test_shared_enclosures_hold_sampled_values(c, w, a, b):
    """Soundness against evaluation at the box's corners, centre and random points: shared
    values (``y0 y1 + a y2`` three times, its sine twice) in products and powers (``a``,
    ``b``: coordinates of zero width)."""
    lo = np.array(c + [a, b])
    hi = np.array([ci + wi for ci, wi in zip(c, w)] + [a, b])
    out = _COMPOSITE[True](jnp.asarray(lo), jnp.asarray(hi))
    low, up = float(out.lower), float(out.upper)
    rng = np.random.default_rng(0)
    corners = np.array(np.meshgrid(*zip(lo, hi))).reshape(5, -1).T
    pts = np.concatenate([corners, rng.uniform(lo, hi, (400, 5)), [(lo + hi) / 2]])
    vals = np.asarray(_COMPOSITE_POINTS(jnp.asarray(pts)))
    slack = 1e-12 * (1.0 + np.max(np.abs(vals)))
    assert np.all(vals >= low - slack) and np.all(vals <= up + slack)
    plain = _COMPOSITE[False](jnp.asarray(lo), jnp.asarray(hi))
    # here every shared value is computed alike: never wider than the plain enclosure
    assert up - low <= float(plain.upper - plain.lower) * (1 + 1e-9) + 1e-12
