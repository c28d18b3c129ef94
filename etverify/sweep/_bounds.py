"""The bound module's part in a sweep: the theorem's ``T`` for each trajectory, the certified
L table.

:func:`theorem_T` computes ``T`` on a grid of radii with the certified constants of
:mod:`etverify.bounds` (cached under ``OUT/chunks/``); :func:`certified_table` is the
certified ``L(R)`` table of the certified-L baseline. Only the failures the bound module
expects (:data:`EXPECTED_FAILURES`: a primitive with no interval rule in the user's problem, an
input it does not accept) make ``T`` or the table unavailable, with the reason; anything else
is a bug and propagates.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from etverify.bounds import EXPECTED_FAILURES
from etverify.fileio import atomic_write_json
from etverify.sweep._runner import BOUND_SOURCES, code_hash, read_json
from etverify.verdicts import jsonable


def failure_reason(exc: BaseException) -> str:
    """The one-line reason an expected failure of the bound module is reported with."""
    return f"bound module unavailable: {type(exc).__name__}: {exc}"


@dataclass
class TheoremT:
    """T for each trajectory (NaN where unavailable) and what it rests on."""

    T: np.ndarray
    status: str  # "ok", "infeasible", "unavailable", "disabled"
    reason: str = ""
    theorem: str = ""
    evidence: dict = field(default_factory=dict)


def theorem_T(problem, reference, R0: np.ndarray, rtol: float = 0.1, n_grid: int = 32,
              cache: Path | None = None, extra_files=()) -> TheoremT:
    """The theorem's lower bound ``T`` on inter-event times for each trajectory's own
    ``R0 = ||xt(t_0)||`` (``mu0 = mu(R0)``): eqn:T_case1 for a smooth input, eqn:T_case3 for a
    jumping one, with the certified constants of :mod:`etverify.bounds`.

    The constants that do not depend on ``R0`` (``c``, ``d``, ``P2``, ``P3``) and ``P1``,
    ``Delta_r^{mu0}`` are computed once at ``R_top = max R0`` (``S(R) subset S(R_top)``, so the
    sup of ``P1`` and the minimum ``Delta`` there bound those at any ``R <= R_top``); ``mu0`` and
    ``L0 = L(R)`` are taken at each point of a geometric grid ``r..R_top``, and each trajectory
    uses the grid point at or above its ``R0`` (``T`` is non-increasing in ``R``, so this is a
    lower bound of its own ``T``).

    ``cache``: a JSON file keeping the grid between runs, keyed by the bound sources' hash and
    ``extra_files`` (the user's problem file) besides the arguments.
    """
    R0 = np.maximum(np.asarray(R0, np.float64), float(problem.r))
    finite = np.isfinite(R0)
    T = np.full(R0.shape, np.nan)
    if not np.any(finite):
        return TheoremT(T, "unavailable", "no trajectory reached t_0")
    R_top = _grid_top(float(np.max(R0[finite])))
    key = {"problem": problem.name, "reference": reference.name, "r": float(problem.r),
           "sigma": float(problem.sigma), "R_top": R_top, "rtol": rtol, "n_grid": n_grid,
           "code": code_hash(BOUND_SOURCES, extra_files)}
    cached = read_json(cache) if cache is not None else None
    if cached is not None and cached.get("key") == jsonable(key):
        grid_T = cached["grid_T"]
        res = cached["result"]
    else:
        try:
            grid_T, res = _theorem_T_grid(problem, reference, R_top, rtol, n_grid)
        except EXPECTED_FAILURES as exc:
            return TheoremT(T, "unavailable", failure_reason(exc))
        if cache is not None:
            atomic_write_json(cache, jsonable({"key": key, "grid_T": grid_T, "result": res}))
    if res["status"] != "ok":
        return TheoremT(T, res["status"], res.get("reason", ""), res.get("theorem", ""), res)

    grid = np.asarray(grid_T["grid"], np.float64)
    values = np.asarray(grid_T["T"], np.float64)
    idx = np.clip(np.searchsorted(grid, R0[finite], side="left"), 0, len(grid) - 1)
    T[finite] = np.where(R0[finite] <= grid[idx], values[idx], np.nan)
    return TheoremT(T, "ok", res.get("reason", ""), res.get("theorem", ""), res)


def _grid_top(R_max: float) -> float:
    """The top of the T grid: ``R_max (1 + 1e-9)`` rounded up to 7 significant digits, so
    that radii a few ulps apart (the sampled ``||xt(0)||`` and the engine's ``||xt(t_0)||``)
    give the same grid (the grid can then be computed before the batch has run)."""
    target = R_max * (1 + 1e-9)
    if not (np.isfinite(target) and target > 0):
        return target
    q = 10.0 ** (math.floor(math.log10(target)) - 6)
    top = math.ceil(target / q) * q
    while top < target:
        top += q
    return float(top)


def _theorem_T_grid(problem, reference, R_top: float, rtol: float, n_grid: int):
    import jax.numpy as jnp

    from etverify import bounds as th
    from etverify.bounds import Interval, scalar_inclusion

    r = float(problem.r)
    n = problem.n
    jumps = reference.has_jumps
    name = "Theorem 3 (eqn:T_case3)" if jumps else "Theorem 1 (eqn:T_case1)"

    def T_of(k):
        return th.theorem3_T(k, n) if jumps else th.theorem1_T(k)

    grid = np.unique(np.concatenate([np.geomspace(r, R_top, n_grid), [R_top]]))
    # mu at every grid radius in one interval evaluation (upper ends)
    mu = problem.lyapunov.mu
    mu_up = np.asarray(scalar_inclusion(mu, Interval(jnp.asarray(grid))).upper,
                       np.float64)
    L0s = [np.asarray(problem.lipschitz(jnp.asarray(R, jnp.float64)), np.float64) for R in grid]
    # Feasibility first (it needs only Delta, L0 and the input's jump data): the costly
    # constants (P1, P2 by branch and bound) are computed only where a T exists.
    Delta = th.delta_min(problem, r, max(float(mu_up[-1]), r))
    nan = th.Bound(float("nan"), float("nan"))
    probe = th.Constants(R0=float(R_top), mu0=float(mu_up[-1]), r=r, d=float("nan"),
                         d_v=float("nan"), c=nan, P1=nan, P2=nan, P3d=nan, g0=float("nan"),
                         Delta=Delta, L0=L0s[-1], J_v=float(reference.jump_size),
                         T_v=float(reference.dwell_time))
    feasible = []
    for R, mu, L0 in zip(grid, mu_up, L0s):
        out = T_of(dataclasses.replace(probe, R0=float(R), mu0=float(mu), L0=L0))
        feasible.append(bool(out.get("feasible")))
        condition = out.get("condition")
    feasible = np.asarray(feasible)
    if not np.any(feasible):
        out = T_of(dataclasses.replace(probe, R0=float(grid[0]), mu0=float(mu_up[0]),
                                       L0=L0s[0]))
        return None, {"status": "infeasible", "theorem": name,
                      "reason": f"{name}: the feasibility condition {condition} fails at every "
                      f"R0 in [{grid[0]:.6g}, {grid[-1]:.6g}] (margin at R0 = r: "
                      f"{out.get('margin')})",
                      "Delta_r_mu0": Delta.value, "J_v": float(reference.jump_size)}
    last = int(np.nonzero(feasible)[0][-1])
    k_top = th.compute_constants(problem, reference, float(grid[last]), rtol=rtol)
    Ts = np.full(len(grid), np.nan)
    for j in range(last + 1):
        if not feasible[j]:
            continue
        k = dataclasses.replace(k_top, R0=float(grid[j]), mu0=float(min(mu_up[j], k_top.mu0)),
                                L0=L0s[j])
        out = T_of(k)
        if out.get("feasible") and out.get("T") is not None:
            Ts[j] = float(out["T"])
    res = {"status": "ok", "theorem": name, "constants_at_R_top": k_top.to_dict(),
           "R_top": float(grid[last]), "T_at_R_top": float(Ts[last]), "T_at_r": float(Ts[0]),
           "grid_points": len(grid),
           "method": "P1, P2, P3, c, d, Delta_r^mu(R_top) at R_top; mu0 and L0 = L(R) at the "
                     "grid point at or above each trajectory's ||xt(t_0)||"}
    if last < len(grid) - 1 or not np.all(feasible[:last + 1]):
        res["infeasible_above_R0"] = float(grid[last])
        res["reason"] = (f"{name}: the feasibility condition {condition} fails for R0 > "
                         f"{grid[last]:.6g}: no T for those trajectories")
    return {"grid": grid.tolist(), "T": Ts.tolist()}, res


def certified_table(problem, reference, R_start):
    """``(table, None)``: the bound module's certified L(R) table up to the batch's largest
    initial ``||xt||``, or ``(None, why)`` after an expected failure."""
    from etverify.bounds import certified_lipschitz_table

    try:
        table = certified_lipschitz_table(problem, reference,
                                          R_max=float(np.max(R_start)) * 1.01)
    except EXPECTED_FAILURES as exc:
        return None, f"certified L table failed: {type(exc).__name__}: {exc}"
    return table, None
