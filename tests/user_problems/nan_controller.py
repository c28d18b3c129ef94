"""The 2-state polynomial problem (poly_orbit.py) with a controller that is NaN everywhere
(``sqrt`` of a negative number): ``bounds`` and ``certify`` must say so at once."""

import jax.numpy as jnp

from tests.user_problems import poly_orbit as po


def controller(xi):
    return po.controller(xi) + jnp.sqrt(-1.0 - xi[0] ** 2)


NAN = po.HULL.replace(name="nan_controller", controller=controller)
