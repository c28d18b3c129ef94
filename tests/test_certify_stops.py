"""What ends a certify run, and how it says so: a FALSIFIED premise stops the branch and bound
at once (it used to spend the rest of the budget), a skipped premise says it was skipped, and
the line of the report names the cap that stopped the run (budget or rounds) and the option
that raises it."""

from __future__ import annotations

import threading
import time
from concurrent.futures import Future

import numpy as np
import pytest

import etverify  # noqa: F401
from etverify.certify import _premises
from etverify.certify import _region as C
from etverify.cli._certify import _premise_detail, _stop_reason
from etverify.problem import load_problem
from etverify.verdicts import FALSIFIED, UNKNOWN, VERIFIED, Verdict

SPRING = load_problem("spring")


def _done(verdict):
    f = Future()
    f.set_result(verdict)
    return f


def test_falsified_reads_only_finished_premises():
    pending = _premises._Background(Future(), Future(), (), threading.Event())
    assert not _premises.falsified(pending)
    dec = Verdict(FALSIFIED, _premises.DECREASE, {})
    assert _premises.falsified(_premises._Background(_done(dec), Future(), (),
                                                     threading.Event()))
    lip = Verdict(VERIFIED, _premises.LIPSCHITZ, {})
    assert not _premises.falsified(_premises._Background(Future(), _done(lip), (),
                                                         threading.Event()))


@pytest.mark.parametrize("why, words", [
    ("budget", ["budget of 300 s", "--budget raises it"]),
    ("round cap", ["round cap of 200 rounds", "--max-rounds raises it"]),
    ("premise FALSIFIED", ["a premise is FALSIFIED"]),
    ("converged", ["converged"]),
])
def test_the_stop_line_names_the_cap_and_what_raises_it(why, words):
    line = _stop_reason({"stopped_by": why, "converged": why == "converged", "budget": 300.0,
                         "max_rounds": 200})
    for w in words:
        assert w in line
    if why == "round cap":
        assert "budget" not in line


def test_a_skipped_premise_says_so():
    detail = _premise_detail({"evidence": dict(_premises._SKIPPED.evidence)})
    assert "SKIPPED" in detail and "FALSIFIED" in detail
    detail = _premise_detail({"evidence": dict(_premises._skipped(_premises.DECREASE).evidence)})
    assert "SKIPPED" in detail


@pytest.mark.slow
def test_a_cancelled_decrease_premise_is_skipped_not_unknown_silently():
    from etverify.certify._event_set import _reference_rate_bound, mode_hull

    from etverify.certify._search import first_cover, initial_set_bounds

    ref = SPRING.reference("case1")
    region = C.Region(np.array([4.5, 4.5]), np.array([5.0, 5.0]), 0.0, 0.1, 1.0)
    rate = _reference_rate_bound(SPRING, ref)
    V_bar, _ = initial_set_bounds(SPRING, ref, region, rate)
    boxes, _ = first_cover(SPRING, ref, V_bar, 0.0, 1.1)
    cancel = threading.Event()
    cancel.set()
    dec = _premises.decrease_on_boxes(SPRING, ref, boxes, V_bar, rate, mode_hull(ref, 0.0, 1.1),
                                      cancel=cancel, max_rounds=64)
    assert dec.status == UNKNOWN and "skipped" in dec.evidence


@pytest.mark.slow
def test_a_falsified_premise_ends_the_run_at_once(monkeypatch):
    """The decrease premise FALSIFIED as the run starts: certify stops before its first round
    (it went on to the end of the budget), the guarantee is none, the L(R) premise is reported
    skipped."""
    from etverify.certify._search import certify

    real_start = _premises.start

    def start(*args, **kwargs):
        bg = real_start(*args, **kwargs)
        for t in bg.threads:
            t.join()
        dec = Verdict(FALSIFIED, _premises.DECREASE, {"counterexample": {}})
        return bg._replace(decrease=_done(dec))

    monkeypatch.setattr(_premises, "start", start)
    region = C.Region(np.array([4.5, 4.5]), np.array([5.0, 5.0]), 0.0, 0.1, 1.0)
    t0 = time.perf_counter()
    res = certify(SPRING, "case1", region, budget_s=600, rtol=1e-9)
    assert res.stopped_by == "premise FALSIFIED" and res.rounds == 0
    assert res.guarantee == "none"
    assert time.perf_counter() - t0 < 600
    lip = res.premise_verdicts[0]
    assert lip.status == UNKNOWN and "skipped" in lip.evidence
