"""``verify``: a sweep with the bound stage (:func:`etverify.bounds.bounds_report`: the
``L(R)`` claim, the proofs' constants and the theorems' ``T``) over the sweep's own reference
set, so that every premise check of the run is on the same W as the trajectories."""

from __future__ import annotations

from collections.abc import Callable

from etverify.bounds import bounds_report, reference_set_from
from etverify.problem import check_reference_box
from etverify.sweep._config import SweepConfig, resolve_problem, with_default_reference
from etverify.sweep._pipeline import SweepResult, run_sweep


def bound_stage(cfg: SweepConfig, problem, reference) -> Callable:
    """The bound stage of ``cfg`` as ``run_sweep``'s ``bounds`` callable ``(problem,
    reference, R_top) -> dict``; (A3) is checked at its reference times first (an input
    error before any chunk is simulated)."""
    # the trajectory set over the sweep's own phases and horizon
    w = {"phases": (cfg.phase_lo, cfg.phase_hi), "horizon": cfg.horizon} \
        if cfg.reference_set == "trajectory" else {}
    spec = reference_set_from(cfg.reference_set, **w)
    check_reference_box(problem, reference, float(spec.phases[0]),
                        float(spec.phases[1]) + float(spec.horizon))
    # (the Lyapunov data the bound stage samples are checked by the sweep's prepare)

    def bounds(problem, reference, R):
        return bounds_report(problem, reference, R, reference_set=cfg.reference_set,
                             rtol=cfg.bounds_rtol, **w)

    return bounds


def verify(cfg: SweepConfig, *, problem=None, reference=None, **kwargs) -> SweepResult:
    """Run (or resume) the sweep of ``cfg`` with the bound stage and write its output folder;
    ``problem`` / ``reference``: objects instead of the names in ``cfg`` (loaded from them
    when not given); ``kwargs``: :func:`etverify.sweep.run_sweep`'s. Every verdict is in the
    result's ``summary`` (``checks``, ``verdicts_bounds``, ``overall``)."""
    if problem is None:
        problem, reference = resolve_problem(cfg)
    elif reference is None:
        reference = problem.reference(cfg.reference or next(iter(problem.references)))
    cfg = with_default_reference(cfg, problem)
    return run_sweep(cfg, problem=problem, reference=reference,
                     bounds=bound_stage(cfg, problem, reference), **kwargs)
