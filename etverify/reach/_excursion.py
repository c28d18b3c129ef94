"""A search for the trajectory of a region that goes farthest from the r-ball after its first
entry: the lower end that the certified ultimate bound is measured against.

Uniform samples of a region's initial states rarely start within a few ``r`` of the
reference's own state ``xd(phi)`` (in the built-in box ``[-5, 5]^2`` with ``r = 0.0154``, one
sample in about 80000 starts within ``1.3 r``), yet such starts belong to the region, and on
the spring they leave the ball farthest after their first entry: 1.29 times what 16384
uniform samples find (benchmarks/README.md). :func:`search_excursion` samples both kinds of
start, then samples again around the best one found, with a spread that shrinks threefold per
round and scales with the best start's distance from the reference. Every value it returns is
that of one replayable trajectory of the region (its ``x(0)`` and phase are returned), so it
is a lower bound of the true supremum over the region, never a claim about it.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


class ExcursionFound(NamedTuple):
    """The largest ``||xt||`` after the first entry into the r-ball that the search found
    (``value``; None when no simulated trajectory entered the ball), the trajectory's ``x0``
    and ``phase``, its first entry ``t_first_entry`` and the time ``t_of_max`` of that value,
    and the number of trajectories simulated."""

    value: float | None
    x0: list | None
    phase: float | None
    t_first_entry: float | None
    t_of_max: float | None
    trajectories: int

    def to_dict(self) -> dict:
        return self._asdict()


def search_excursion(problem, reference, region, count: int, *, rounds: int = 4,
                     seed: int = 0, policy: str = "adaptive",
                     near_radius: tuple[float, float] = (1.0, 1.3)) -> ExcursionFound:
    """The trajectory of ``region`` with the largest ``||xt||`` after its first entry found
    among ``count`` starts (half uniform over the box of ``x(0)`` and the phases, half
    ``x(0) = xd(phi) + xt0`` with ``||xt0||`` in ``near_radius`` times ``r`` and a uniform
    direction, those outside the box dropped), then ``rounds - 1`` rounds of ``count / 4``
    starts around the best so far (``xt0`` and ``phi`` perturbed by a normal spread of
    ``0.3 / 3^k`` times ``max(||xt0||, r)`` and radians; phases clipped into the range,
    starts outside the box dropped)."""
    import jax

    from etverify.engine import EngineConfig, default_chunk, simulate
    from etverify.falsify import near_reference_starts

    n, r = problem.n, float(problem.r)
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(region.x0_lo, np.float64), np.asarray(region.x0_hi, np.float64)
    p_lo, p_hi = float(region.phase_lo), float(region.phase_hi)
    xd_of = jax.jit(jax.vmap(lambda p: reference.initial(p)[0]))
    config = EngineConfig(horizon=float(region.horizon), L_policy=policy)
    best = None
    total = 0
    # one batch size for every call (the engine compiles once per size), at most the
    # engine's own chunk (wider batches run slower per trajectory)
    devices = len(jax.local_devices())
    chunk = max(devices, -(-min(max(1, count // 4), default_chunk(devices)) // devices)
                * devices)

    half = max(1, count // 2)
    uniform_x0 = rng.uniform(lo, hi, (half, n))
    uniform_ph = rng.uniform(p_lo, p_hi, half)
    near_x0, near_ph = near_reference_starts(reference, r, n, count - half, rng, p_lo, p_hi,
                                             near_radius)
    x0 = np.concatenate([uniform_x0, near_x0])
    ph = np.concatenate([uniform_ph, near_ph])
    for k in range(max(1, rounds)):
        if k:
            m = max(1, count // 4)
            spread = 0.3 / 3 ** (k - 1)
            scale = max(float(np.linalg.norm(best["xt0"])), r)
            ph = np.clip(best["phase"] + spread * rng.normal(size=m), p_lo, p_hi)
            xt0 = np.asarray(best["xt0"]) + spread * scale * rng.normal(size=(m, n))
            x0 = np.asarray(xd_of(ph), np.float64) + xt0
        inside = np.all((x0 >= lo) & (x0 <= hi), axis=1)
        x0, ph = x0[inside], ph[inside]
        if not len(x0):
            continue
        # every call in batches of one size: the engine compiles once per batch shape
        size = -(-len(x0) // chunk) * chunk
        pad = size - len(x0)
        res = simulate(problem, reference, np.concatenate([x0, np.repeat(x0[-1:], pad, 0)]),
                       np.concatenate([ph, np.repeat(ph[-1:], pad)]), config, chunk=chunk)
        total += len(x0)
        entry = res.t_first_entry[:len(x0)]
        after = np.where(np.isfinite(entry), res.xt_max_after_entry[:len(x0)], -np.inf)
        after = np.where(np.isfinite(after), after, -np.inf)
        j = int(np.argmax(after))
        if math.isfinite(after[j]) and (best is None or after[j] > best["value"]):
            xt_start = x0[j] - np.asarray(xd_of(ph[j:j + 1]), np.float64)[0]
            best = {"value": float(after[j]), "x0": x0[j].tolist(), "phase": float(ph[j]),
                    "xt0": xt_start, "t_first_entry": float(entry[j]),
                    "t_of_max": float(res.t_xt_max_after_entry[j])}
        if best is None:
            break  # nothing entered the ball: no best start to search around
    if best is None:
        return ExcursionFound(None, None, None, None, None, total)
    return ExcursionFound(best["value"], best["x0"], best["phase"], best["t_first_entry"],
                          best["t_of_max"], total)
