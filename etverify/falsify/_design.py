"""The space-filling initial sample of a search over a box of ``(x0, phase)``.

Points are drawn in the unit cube ``[0, 1]^d`` (``d = n + 1``: the plant's initial state and
the reference phase) and mapped affinely onto the region. The sample comes in blocks (one
engine batch each, as many as the time budget allows): every block is a Latin hypercube with an
eighth of its points pushed onto a random face, and the first block also holds every corner of
the cube (all ``2^d`` of them, or a random subset when there are too many) and the ``2 d`` face
centres: extreme initial errors sit on the box's faces and corners.
"""

from __future__ import annotations

import itertools

import numpy as np

_FACE_FRACTION = 0.125  # share of the Latin-hypercube points pushed onto a random face
_MAX_CORNER_SHARE = 0.25  # corners take at most this share of the sample


def latin_hypercube(n_points: int, d: int, rng: np.random.Generator) -> np.ndarray:
    """``n_points`` points of a Latin hypercube in ``[0, 1]^d``: in each coordinate, exactly
    one point in each of the ``n_points`` equal strata, at a uniform offset inside it."""
    if n_points <= 0:
        return np.zeros((0, d))
    strata = np.stack([rng.permutation(n_points) for _ in range(d)], axis=1)
    return (strata + rng.random((n_points, d))) / n_points


def corners(d: int) -> np.ndarray:
    """The ``2^d`` corners of ``[0, 1]^d``."""
    return np.array(list(itertools.product((0.0, 1.0), repeat=d)), dtype=np.float64)


def face_centres(d: int) -> np.ndarray:
    """The ``2 d`` centres of the faces of ``[0, 1]^d``."""
    out = np.full((2 * d, d), 0.5)
    for k in range(d):
        out[2 * k, k], out[2 * k + 1, k] = 0.0, 1.0
    return out


def design_block(n_points: int, d: int, rng: np.random.Generator, first: bool) -> np.ndarray:
    """One block of ``n_points`` points of ``[0, 1]^d`` (see module doc): with ``first``, the
    corners and face centres, then a Latin hypercube with points on faces. Deterministic given
    ``rng``'s state."""
    if n_points <= 0:
        return np.zeros((0, d))
    fixed = np.zeros((0, d))
    if first:
        cap = max(1, int(_MAX_CORNER_SHARE * n_points))
        if 2 ** d <= 4 * cap:
            fixed = corners(d)
            if len(fixed) > cap:
                fixed = fixed[np.sort(rng.choice(len(fixed), cap, replace=False))]
        else:  # too many to list (a search over signals too): random corners
            fixed = rng.integers(0, 2, (cap, d)).astype(np.float64)
        fixed = np.concatenate([fixed, face_centres(d)])[:n_points]
    rest = latin_hypercube(n_points - len(fixed), d, rng)
    on_face = rng.random(len(rest)) < _FACE_FRACTION
    axis = rng.integers(0, d, len(rest))
    side = rng.integers(0, 2, len(rest)).astype(np.float64)
    rest[on_face, axis[on_face]] = side[on_face]
    return np.concatenate([fixed, rest])


def to_region(u: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Unit-cube points ``u`` mapped onto the box ``[lo, hi]`` (corners land exactly on the
    box's corners)."""
    u = np.clip(u, 0.0, 1.0)
    return np.where(u >= 1.0, hi, lo + u * (hi - lo))


def near_reference_starts(reference, r: float, n: int, count: int, rng: np.random.Generator,
                          phase_lo: float, phase_hi: float,
                          radius: tuple[float, float] = (1.0, 1.3)):
    """``(x0, phases)``: ``count`` starts ``x(0) = xd(phi) + xt0`` with ``phi`` uniform in
    ``[phase_lo, phase_hi]``, ``xt0`` of a uniform direction and ``||xt0||`` uniform in
    ``radius`` times ``r``. A space-filling sample of a wide box almost never starts that
    close to the reference's own state (in ``[-5, 5]^2`` with ``r = 0.0154``, one point in
    about 80000 within ``1.3 r``), yet on the spring such starts go farthest after their first
    entry into the r-ball (benchmarks/README.md, "Post-entry excursions")."""
    import jax

    d = rng.normal(size=(count, n))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    xt0 = d * r * rng.uniform(radius[0], radius[1], (count, 1))
    phases = rng.uniform(phase_lo, phase_hi, count)
    xd = jax.vmap(lambda p: reference.initial(p)[0])(phases) if count else np.zeros((0, n))
    return np.asarray(xd, np.float64) + xt0, phases
