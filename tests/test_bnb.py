"""Branch and bound's stopping rules, on objectives with closed-form suprema.

g(x) = 1 - x^2 on [-1, 1] (sup 1 at x = 0) with two sound box bounds: a first-order one (the
exact box sup plus the box width: the cover closes like a Lipschitz enclosure) and one whose
excess falls only as width^(1/8) (what a first-order enclosure in eight split coordinates
shows per evaluation: the flexible joint's L(R) cover is of that kind). The stall rule must
stop the second early, still sound, and leave the first untouched.
"""

from __future__ import annotations

import numpy as np
import pytest

from etverify.bounds._bnb import _stalled, branch_and_bound


def _box_sup(lo, hi):
    # exact sup of 1 - x^2 over [lo, hi]
    nearest = np.clip(0.0, lo[:, 0], hi[:, 0])
    return 1.0 - nearest**2


def _points(x):
    return (1.0 - x**2), np.ones(len(x), bool)


def _first_order(lo, hi):
    return (_box_sup(lo, hi) + (hi - lo)[:, 0])[:, None], np.zeros(len(lo), bool)


def _slow(lo, hi):
    return (_box_sup(lo, hi) + 0.5 * (hi - lo)[:, 0] ** 0.125)[:, None], np.zeros(len(lo), bool)


def _run(upper, stop_stalled, max_boxes=20_000):
    return branch_and_bound(upper, _points, [-1.0], [1.0], rtol=1e-2, atol=1e-12,
                            max_boxes=max_boxes, chunk=256, stop_stalled=stop_stalled,
                            extra_points=np.linspace(-1, 1, 7)[:, None])


def test_stall_rule_stops_a_cover_that_cannot_converge_and_stays_sound():
    capped = _run(_slow, stop_stalled=False)
    stopped = _run(_slow, stop_stalled=True)
    assert not capped.converged and capped.boxes >= 20_000
    assert not stopped.converged
    assert stopped.boxes < capped.boxes / 2
    # sound: at or above the true sup 1 and the sampled value; the sampled value is attained
    assert stopped.certified[0] >= 1.0 and stopped.certified[0] >= stopped.sampled[0]
    assert stopped.sampled[0] <= 1.0
    assert stopped.certified[0] >= capped.certified[0]


def test_stall_rule_leaves_a_converging_cover_alone():
    plain = _run(_first_order, stop_stalled=False)
    ruled = _run(_first_order, stop_stalled=True)
    assert plain.converged and ruled.converged
    assert ruled.boxes == plain.boxes
    np.testing.assert_array_equal(ruled.certified, plain.certified)
    assert 1.0 <= ruled.certified[0] <= 1.0 + 1.01e-2


@pytest.mark.parametrize("gap_before, gap_now, max_boxes, expected", [
    # the gap halves per fourfold work (rate 1/2): 0.05 -> 0.01 needs 25x the 4e5 done
    ([0.1], [0.05], 3_000_000, True),
    # a fivefold drop per fourfold work reaches 0.01 at ~7.3e5 evaluations
    ([0.1], [0.02], 3_000_000, False),
    # one component stuck, one still closing fast: keep going
    ([0.1, 0.1], [0.1, 0.02], 3_000_000, False),
    # a gap that did not shrink at all; the other component within tolerance (gap 0)
    ([0.1, 0.0], [0.1, 0.0], 3_000_000, True),
    # too little work yet to judge the rate (4e5 < 3.2e6 / 8)
    ([0.1], [0.05], 3_200_001, False),
])
def test_stalled_extrapolates_the_observed_rate(gap_before, gap_now, max_boxes, expected):
    history = [(100_000, np.asarray(gap_before)), (400_000, np.asarray(gap_now))]
    assert _stalled(history, np.full(len(gap_now), 0.01), max_boxes) is expected


def test_small_batches_share_one_compilation_and_keep_their_values():
    import jax
    import jax.numpy as jnp

    from etverify.bounds._sets import call_batched

    fn = jax.jit(jax.vmap(lambda p, params: jnp.sum(p * params), in_axes=(0, None)))
    params = jnp.asarray([1.0, 2.0])
    for n in (1, 3, 7, 40):
        pts = np.arange(2.0 * n).reshape(n, 2)
        np.testing.assert_array_equal(call_batched(fn, pts, params), pts[:, 0] + 2 * pts[:, 1])
    assert fn._cache_size() == 1
