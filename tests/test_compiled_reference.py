"""The compiled reference (benchmarks/compiled_reference.c) against the engine.

The C loop is a separate implementation of the engine's algorithm (RK4, the Hermite probe, the
locator placing each event at its bracket's ``hi``, the r-ball rule, u = 0 before t_0, adaptive
L), written from the engine's equations, not from its outputs: on the same trajectories it must
give the engine's event counts, and event times that agree to far below the locator's tolerance
times the short horizon's growth. Skipped without a C compiler.
"""

from __future__ import annotations

import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler (cc)")

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
cref = pytest.importorskip("compiled_reference")

from etverify.engine import EngineConfig, simulate  # noqa: E402
from etverify.problem import load_problem  # noqa: E402

HORIZON = 2.0
TIME_TOL = 1e-9


def _case1_reference_state(phase):
    return np.array([math.pi / 3 + math.sin(phase), math.cos(phase)])


def _starts():
    """The paper's start, two random ones, a small error that enters the r-ball within the
    horizon (events where xt leaves it again) and a start inside the r-ball (t_0 > 0)."""
    x0s = [(5.0, -1.0), (-3.0, 2.0), (1.7, 4.2),
           tuple(_case1_reference_state(2.2) + [0.04, -0.03]),
           tuple(_case1_reference_state(0.7) + [0.005, 0.006])]
    phases = [0.0, 1.3, 4.0, 2.2, 0.7]
    return np.array(x0s), np.array(phases)


@pytest.fixture(scope="module")
def spring():
    return load_problem("spring")


@pytest.mark.slow
def test_same_event_counts_and_times_as_the_engine(spring):
    x0s, phases = _starts()
    config = EngineConfig(horizon=HORIZON)
    eng = simulate(spring, "case1", x0s, phases, config)
    ref = cref.simulate_compiled(spring, "case1", x0s, phases, config)
    assert np.all(ref["flags"] == 0)
    np.testing.assert_array_equal(ref["n_events"], eng.n_events)
    assert eng.event_times[4, 0] > 0.0  # the start inside the r-ball has t_0 > 0
    for i, k in enumerate(eng.n_events):
        np.testing.assert_allclose(ref["event_times"][i, :k], eng.event_times[i, :k], rtol=0,
                                   atol=TIME_TOL)
    # the r-ball statistics: starts 3 and 4 enter it within the horizon
    assert np.all(np.isfinite(eng.t_first_entry[3:]))
    np.testing.assert_array_equal(ref["events_before_entry"], eng.events_before_entry)
    np.testing.assert_allclose(ref["t_first_entry"], eng.t_first_entry, rtol=0, atol=TIME_TOL)
    np.testing.assert_allclose(ref["decrease_margin_max"], eng.decrease_margin_max, rtol=1e-9,
                               atol=1e-12)


@pytest.mark.slow
def test_case2_same_event_counts_as_the_engine(spring):
    """Case II: the quantized input's jumps are located like events (the switching function
    ``s`` in ``c = max(min(h1, h2), s)``)."""
    x0s, phases = np.array([(5.0, -1.0), (-2.0, -3.5)]), np.array([0.0, 2.9])
    config = EngineConfig(horizon=HORIZON)
    eng = simulate(spring, "case2", x0s, phases, config)
    ref = cref.simulate_compiled(spring, "case2", x0s, phases, config)
    assert np.all(ref["flags"] == 0)
    assert np.all(eng.jumps > 0)
    np.testing.assert_array_equal(ref["n_events"], eng.n_events)
    for i, k in enumerate(eng.n_events):
        np.testing.assert_allclose(ref["event_times"][i, :k], eng.event_times[i, :k], rtol=0,
                                   atol=TIME_TOL)


def test_paper_start_gives_303_events(spring):
    ref = cref.simulate_compiled(spring, "case1", spring.x0, 0.0, EngineConfig(horizon=10.0))
    assert ref["flags"][0] == 0
    assert int(ref["n_events"][0]) == 303
