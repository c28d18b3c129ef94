"""Local refinement: a batched (1 + lambda) evolution strategy around a few elites.

Each of ``k`` elites (a point of the unit cube, its loss and its step size) draws ``lambda``
Gaussian offspring, clipped onto the cube (so that the search reaches the box's faces); all
``k * lambda`` offspring are one engine batch. An elite moves to its best offspring when that
one is strictly better and then doubles its step (capped); otherwise it halves it. An elite whose
step falls below ``MIN_STEP`` has converged: it is replaced by the best unused candidate of
the ranked initial sample that lies away from the other elites, with a fresh step. The loss
need not be smooth or even continuous (an event sequence changes at a bifurcation); the
strategy only compares values.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

INITIAL_STEP = 0.05  # in units of the box's widths
MAX_STEP = 0.5
MIN_STEP = 1e-9
GROW, SHRINK = 2.0, 0.5
MIN_DISTANCE = 0.02  # max-norm distance in the unit cube between elites at selection


@dataclass
class Elites:
    """The strategy's state: ``u`` ``(k, d)`` parents in the unit cube, their ``loss`` ``(k,)``
    and ``step`` ``(k,)``; ``pool``: candidates ``(m, d)`` with ``pool_loss``, best first, not
    yet used as a parent; ``restarts``: converged elites replaced so far."""

    u: np.ndarray
    loss: np.ndarray
    step: np.ndarray
    pool: np.ndarray
    pool_loss: np.ndarray
    restarts: int = 0


def select_elites(u: np.ndarray, loss: np.ndarray, k: int,
                  min_distance: float = MIN_DISTANCE) -> Elites:
    """The ``k`` best points of a sample (finite losses first), skipping any within
    ``min_distance`` (max-norm, unit cube) of one already chosen so that the elites differ;
    the rest of the ranking is the restart pool."""
    order = np.argsort(loss, kind="stable")
    chosen, rest = [], []
    for i in order:
        if len(chosen) < k and all(np.max(np.abs(u[i] - u[j])) >= min_distance for j in chosen):
            chosen.append(i)
        else:
            rest.append(i)
    while len(chosen) < k and rest:  # too few distinct points: take the best of the rest
        chosen.append(rest.pop(0))
    chosen, rest = np.asarray(chosen, int), np.asarray(rest, int)
    return Elites(u[chosen].copy(), loss[chosen].copy(), np.full(len(chosen), INITIAL_STEP),
                  u[rest].copy(), loss[rest].copy())


def offspring(elites: Elites, lam: int, rng: np.random.Generator) -> np.ndarray:
    """``lam`` offspring per elite, ``(k * lam, d)``, elite-major, clipped to ``[0, 1]^d``."""
    k, d = elites.u.shape
    noise = rng.standard_normal((k, lam, d)) * elites.step[:, None, None]
    return np.clip(elites.u[:, None, :] + noise, 0.0, 1.0).reshape(k * lam, d)


def update(elites: Elites, children: np.ndarray, child_loss: np.ndarray, lam: int) -> Elites:
    """One generation's selection and step-size update (see module doc); returns ``elites``,
    changed in place."""
    k, d = elites.u.shape
    children = children.reshape(k, lam, d)
    child_loss = child_loss.reshape(k, lam)
    best = np.argmin(child_loss, axis=1)
    best_loss = child_loss[np.arange(k), best]
    better = best_loss < elites.loss
    elites.u[better] = children[np.arange(k), best][better]
    elites.loss[better] = best_loss[better]
    elites.step = np.where(better, np.minimum(elites.step * GROW, MAX_STEP),
                           elites.step * SHRINK)
    for j in np.nonzero(elites.step < MIN_STEP)[0]:
        if not len(elites.pool):
            elites.step[j] = INITIAL_STEP  # nothing left to restart from: widen in place
            continue
        # the best unused candidate away from the other elites (else the best unused one)
        others = np.delete(elites.u, j, axis=0)
        far = np.ones(len(elites.pool), bool) if not len(others) else np.min(np.max(np.abs(
            elites.pool[:, None, :] - others[None, :, :]), axis=2), axis=1) >= MIN_DISTANCE
        i = int(np.argmax(far)) if np.any(far) else 0
        elites.u[j], elites.loss[j] = elites.pool[i], elites.pool_loss[i]
        elites.pool = np.delete(elites.pool, i, axis=0)
        elites.pool_loss = np.delete(elites.pool_loss, i)
        elites.step[j] = INITIAL_STEP
        elites.restarts += 1
    return elites
