"""The certified ``L`` table: ``L(R)`` certified on a grid of radii, looked up at run time
(``simulate --L certified``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from etverify._config import require_x64
from etverify.bounds._constants import initial_radius
from etverify.bounds._lipschitz import lipschitz_bracket, lipschitz_jumps
from etverify.errors import InputError

# ====================================================================== certified L table


@jax.tree_util.register_pytree_node_class
class CertifiedLTable:
    """A certified ``L(R)``: values at grid radii, non-decreasing, read at the next grid point
    at or above ``R`` (Remark rem:Li, docs/theory.md section 1).

    Soundness: ``S(R) subset S(R_k)`` for ``R <= R_k`` (``alpha2`` increasing), so the certified
    bound on ``S(R_k)`` satisfies eqn:lip_gamma on ``S(R)``; a cumulative maximum over the grid
    keeps it non-decreasing. Above the last grid radius the table falls back to
    ``max(L_claimed(R), last row)``: it is certified only up to ``grid[-1]``.

    ``table(R)`` is a pure JAX function of a scalar ``R`` (traceable, vmappable).
    """

    def __init__(self, grid, values, fallback=None):
        self.grid = jnp.asarray(grid, jnp.float64)
        self.values = jnp.asarray(values, jnp.float64)
        self.fallback = fallback

    def tree_flatten(self):
        return (self.grid, self.values), self.fallback

    @classmethod
    def tree_unflatten(cls, aux, children):
        obj = object.__new__(cls)
        obj.grid, obj.values = children
        obj.fallback = aux
        return obj

    def __call__(self, R):
        R = jnp.asarray(R, jnp.float64)
        idx = jnp.clip(jnp.searchsorted(self.grid, R, side="left"), 0, self.grid.shape[0] - 1)
        val = self.values[idx]
        if self.fallback is not None:
            beyond = R > self.grid[-1]
            fb = jnp.maximum(jnp.asarray(self.fallback(R), jnp.float64), self.values[-1])
            val = jnp.where(beyond, fb, val)
        return val

    def to_dict(self) -> dict:
        return {"grid": np.asarray(self.grid).tolist(), "values": np.asarray(self.values).tolist()}


def certified_lipschitz_table(problem, reference, R_max: float | None = None, *,
                              n_grid: int = 24, R_min: float | None = None,
                              reference_set: str = "box", rtol: float = 1e-2
                              ) -> CertifiedLTable:
    """Build a :class:`CertifiedLTable` on a geometric grid ``[R_min, R_max]``.

    **Arguments:** ``R_max`` (default: twice ``||xt(0)||`` of the problem's initial state);
    ``R_min`` (default ``r / 2``); ``reference_set``: ``"box"`` (what trajectories visit) or
    ``"ball"`` (the paper's eqn:Sdef).

    **Returns:** the table; use it as the engine's ``--L certified`` policy.
    """
    require_x64()
    if R_max is None:
        R_max = 2.0 * initial_radius(problem, reference)
    if R_min is None:
        R_min = 0.5 * float(problem.r)
    R_max = float(R_max)
    R_min = float(min(R_min, R_max))
    if not (R_min > 0 and np.isfinite(R_max)):
        raise InputError("R_max", "a finite number > 0", R_max)
    jumps = lipschitz_jumps(problem)
    if jumps:  # a certified L would be inf: no trigger to run with it
        raise InputError("controller", "f(x, gamma(xi)) continuous in xi for a certified L "
                         "(a Jacobian bounds no jump; docs/bounds.md, Continuity)",
                         f"a step at {jumps[0]}")
    grid = np.geomspace(R_min, R_max, n_grid) if n_grid > 1 else np.array([R_max])
    rows = []
    for R in grid:
        br = lipschitz_bracket(problem, reference, float(R), reference_set=reference_set,
                               rtol=rtol, n_samples=500)
        rows.append(br.certified)
    values = np.maximum.accumulate(np.asarray(rows), axis=0)
    return CertifiedLTable(grid, values, fallback=problem.lipschitz)
