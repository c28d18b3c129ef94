"""A sweep whose trajectories stopped before the horizon (the event cap at t = 2e-7 s) must
not claim its checks over ``[0, horizon]``: each verdict's scope says the time simulated, and
the overall verdict says that trajectories stopped early, with the earliest stop."""

from __future__ import annotations

import numpy as np

from etverify.sweep import early_suffix as _early_suffix
from etverify.sweep._checks import check_divergence, stopped_early
from etverify.sweep._config import SweepConfig


def _res(t_end, overflow):
    k = len(t_end)
    return {"t_end": np.asarray(t_end, float), "overflow": np.asarray(overflow, bool),
            "truncated": np.zeros(k, bool), "diverged": np.zeros(k, bool),
            "x_final": np.zeros((k, 2)), "xt_final": np.zeros(k),
            "n_events": np.full(k, 5)}


def test_divergence_check_covers_only_the_time_simulated():
    cfg = SweepConfig(horizon=10.0)
    x0s, phases = np.zeros((3, 2)), np.zeros(3)
    res = _res([2e-7, 3e-7, 10.0], [True, True, False])
    v = check_divergence(cfg, res, x0s, phases)
    scope = v.evidence["scope"]
    assert "over [0, 10] s" not in scope
    assert "2 of 3 trajectories stopped before the horizon" in scope and "2e-07" in scope
    assert "event cap" in scope
    info = stopped_early(cfg, res)
    assert info["count"] == 2 and info["earliest_t_end"] == 2e-7 and info["trajectory"] == 0
    note = _early_suffix({"stopped_early": info, "config": {"horizon": 10.0}})
    assert "stopped before the horizon 10 s" in note and "only the time simulated" in note


def test_a_sweep_that_reached_the_horizon_says_so_as_before():
    cfg = SweepConfig(horizon=10.0)
    res = _res([10.0, 10.0], [False, False])
    v = check_divergence(cfg, res, np.zeros((2, 2)), np.zeros(2))
    assert "over [0, 10] s" in v.evidence["scope"]
    assert stopped_early(cfg, res) is None
    assert _early_suffix({"stopped_early": None, "config": {"horizon": 10.0}}) == ""
