"""Hints where a result needs one: a controller written with ``x*x`` (enclosed looser than
``x**2``) and a timing map whose upper bound holds on few cells."""

from __future__ import annotations

import jax.numpy as jnp

import etverify  # noqa: F401
from etverify.bounds._lipschitz_verdict import self_products
from etverify.cli._timing_map import _report
from tests.user_problems import poly_orbit as po


def test_self_products_are_counted_and_powers_are_not():
    assert self_products(po.HULL) == 0  # phi = x1**2 x2

    def controller(xi):
        x1 = xi[0] + xi[2]
        return jnp.reshape(-2 * xi[0] - 3 * xi[1] - x1 * x1 * (xi[1] + xi[3]) + xi[4], (1,))

    assert self_products(po.HULL.replace(controller=controller)) == 1


def test_timing_map_hint_when_few_cells_are_bounded():
    base = {"problem": "p", "reference": "r", "L_policy": "adaptive",
            "region": {"x0_lo": [0.0], "x0_hi": [1.0], "phase_lo": 0.0, "phase_hi": 1.0,
                       "horizon": 1.0},
            "cells": 1000, "seconds": 1.0, "T_lower_min": 1e-3, "median_upper_over_lower": None,
            "guarantee": "conditional", "premises": [], "notes": [], "files": ["a"]}
    text = _report({**base, "T_upper_bounded_fraction": 0.0})
    assert "T_upper bounded on 0.0% of the cells" in text
    assert "hint:" in text and "--cells" in text and "--x0-box" in text
    assert "hint:" not in _report({**base, "T_upper_bounded_fraction": 0.9})
