"""The search: a space-filling sample of the region, then local refinement of the best few,
with the engine (:func:`etverify.engine.simulate`, one batch per block or generation) as the
inner loop, within a wall-time budget."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from etverify.certify import Region
from etverify.engine import EngineConfig, simulate
from etverify.errors import InputError
from etverify.falsify import _design, _objectives, _refine

DEFAULT_BATCH = 512  # trajectories per engine batch (the engine's default chunk on one device)
DEFAULT_ELITES = 8


@dataclass(frozen=True)
class FalsifyResult:
    """The most extreme trajectory found.

    - ``objective``; ``value``: its value there (the shortest gap in s for ``min-gap``, the
      largest ``||xt||`` after entry or decrease margin otherwise); ``threshold``: what the
      value is checked against (``r1``, 0; None for ``min-gap``).
    - ``x0`` ``(n,)`` and ``phase``: the trajectory; ``details``: its shortest gap
      (``min_inter_event``, ``event_index``, ``t_event``) and the other objectives' values
      (:func:`etverify.falsify._objectives.details`).
    - ``initial_value``: the best value over the initial sample alone; ``evaluations``
      (trajectories simulated), ``initial_evaluations``, ``generations``, ``restarts``,
      ``seconds``; ``history``: ``(evaluations, seconds, best value)`` after each batch.
    """

    objective: str
    value: float
    threshold: float | None
    x0: np.ndarray
    phase: float
    details: dict
    initial_value: float
    evaluations: int
    initial_evaluations: int
    generations: int
    restarts: int
    seconds: float
    history: tuple

    def to_dict(self) -> dict:
        """The result as JSON values."""
        from etverify.verdicts import jsonable

        return jsonable({k: getattr(self, k) for k in self.__dataclass_fields__})

    def to_json(self, **kwargs) -> str:
        import json

        return json.dumps(self.to_dict(), **kwargs)

    @property
    def verdicts(self) -> dict:
        """``{objective: "FALSIFIED"}`` when the value found breaks its threshold (a
        witness), else ``{}``: a search proves nothing."""
        broken = self.threshold is not None and self.value > self.threshold
        return {self.objective: "FALSIFIED"} if broken else {}

    def __repr__(self) -> str:
        return (f"FalsifyResult(objective={self.objective!r}, value={self.value!r}, "
                f"x0={np.asarray(self.x0).tolist()!r}, phase={self.phase!r}, "
                f"evaluations={self.evaluations}, seconds={self.seconds:.3g})")


class _Best:
    """The best trajectory over every batch so far."""

    def __init__(self):
        self.loss, self.x0, self.phase, self.details = math.inf, None, math.nan, {}
        self.values = None

    def offer(self, loss, points, rollout, index=None, values=None):
        i = int(np.argmin(loss))
        if self.x0 is None or loss[i] < self.loss:
            self.loss, self.x0, self.phase = float(loss[i]), points[i, :-1].copy(), \
                float(points[i, -1])
            self.details = _objectives.details(rollout, i)
            if index is not None:  # a perturbed loop: the witness's signals are seed + index
                self.details["signal_index"] = int(index[i])
            # a searched perturbation: the witness's own pieces and delay
            self.values = None if values is None else {k: v[i] for k, v in values.items()}


class _SignalSpace:
    """The coordinates of a searched perturbation (docs/falsify.md, "Under a perturbation"):
    after ``(x0, phase)``, the ``K`` pieces' values of each ``table`` signal (component-wise
    in ``[-B_j, B_j]``: ``B (2 u - 1)``) and, with ``lane_delay``, the delay in
    ``[0, Delta_max]`` (``Delta_max u``)."""

    def __init__(self, problem, perturbation):
        self.perturbation = perturbation
        self.parts = []  # (name, K, dim, bound)
        if perturbation is not None and perturbation.searched:
            for name, sig, dim in (("disturbance", perturbation.disturbance, problem.w_dim),
                                   ("noise", perturbation.noise, problem.n)):
                if sig is not None and sig.kind == "table":
                    self.parts.append((name, sig.n_pieces, dim,
                                       np.asarray(sig.amplitude, np.float64)))
        self.delay = perturbation is not None and perturbation.lane_delay
        self.dim = sum(K * dim for _, K, dim, _ in self.parts) + int(self.delay)

    def values(self, u: np.ndarray) -> dict | None:
        """The engine's ``signal_values`` of unit-cube coordinates ``u`` ``(batch, dim)``."""
        if self.dim == 0:
            return None
        u = np.clip(u, 0.0, 1.0)
        out, at = {}, 0
        for name, K, dim, bound in self.parts:
            block = u[:, at:at + K * dim].reshape(-1, K, dim)
            out[name] = bound * (2.0 * block - 1.0)
            at += K * dim
        if self.delay:
            out["delay"] = float(self.perturbation.delay) * u[:, at]
        return out

    def witness(self, values: dict):
        """The witness's perturbation (``pieces`` signals, its delay), replayable alone."""
        return self.perturbation.filled(values.get("disturbance"), values.get("noise"),
                                        values.get("delay"))


def _replay_witness(problem, reference, config, objective, best, space) -> float:
    """A searched perturbation's witness replayed alone with its ``pieces`` signals and delay,
    as ``etverify simulate`` replays it: its details and value are the replay's (the search's
    own value is kept as ``search_value``); ``details["signals"]`` holds the signals."""
    pert = space.witness(best.values)
    j = int(best.details.get("signal_index", 0))  # random signals: the witness's realization
    pert = pert._replace(**{k: sig.with_seed(sig.seed + j) for k in ("disturbance", "noise")
                            if (sig := getattr(pert, k)) is not None and sig.kind == "random"})
    replay = simulate(problem, reference, best.x0[None, :], np.asarray([best.phase]),
                      config._replace(perturbation=pert if pert.active else None).validated())
    searched = _objectives.value_of(objective, best.loss)
    best.details = _objectives.details(replay, 0)
    value = _objectives.value_of(objective, float(_objectives.losses(objective, replay)[0]))
    best.details["search_value"] = searched
    best.details["signals"] = {
        "disturbance": _pieces_json(pert.disturbance), "noise": _pieces_json(pert.noise),
        "delay": float(pert.delay), "flags": pert.flags()}
    return value


def _pieces_json(sig) -> dict | None:
    if sig is None or sig.kind != "pieces":
        return None if sig is None else {"spec": sig.spec()}
    return {"kind": "pieces", "dwell": sig.dwell, "values": [list(r) for r in sig.values],
            "spec": sig.spec()}


def _with_near_reference_starts(u, problem, reference, lo, hi, rng):
    """The first block with its second half (the plant state and phase coordinates) replaced
    by starts near the reference's own state (:func:`_design.near_reference_starts`), those
    that fall inside the box: where the largest excursions after the first entry start."""
    n = problem.n
    half = len(u) // 2
    x0, ph = _design.near_reference_starts(reference, float(problem.r), n, half, rng,
                                           float(lo[-1]), float(hi[-1]))
    points = np.concatenate([x0, ph[:, None]], 1)
    inside = np.all((points >= lo) & (points <= hi), axis=1)
    width = np.where(hi > lo, hi - lo, 1.0)
    out = u.copy()
    rows = len(u) - half + np.flatnonzero(inside)
    out[rows, :len(lo)] = (points[inside] - lo) / width
    return out


def falsify(problem, reference, region: Region, config: EngineConfig | None = None,
            objective: str = "min-gap", budget_s: float | None = 300.0, seed: int = 0,
            batch: int = DEFAULT_BATCH, elites: int = DEFAULT_ELITES,
            initial_share: float = 0.4, n_initial: int | None = None,
            generations: int | None = None,
            progress: Callable[[str], None] | None = None) -> FalsifyResult:
    """Search ``region`` for the trajectory that minimises ``objective``'s loss.

    **Arguments:**
    - ``problem``, ``reference``: the design; ``region``: x0 box, phases and horizon (the
      engine runs to ``region.horizon``; ``config``'s other settings are kept).
    - ``objective``: one of :data:`OBJECTIVES`; ``seed``: the random stream (with fixed
      ``n_initial`` and ``generations`` the result is a function of the seed alone).
    - ``budget_s``: wall time in seconds; the initial sample takes ``initial_share`` of it and
      refinement the rest; no batch is started that the last one's duration says would end
      past the budget. None: no time limit (then give ``n_initial`` and ``generations``).
    - ``batch``: trajectories per engine batch; ``elites``: points refined at once (each draws
      ``batch // elites`` offspring per generation).
    - ``n_initial``: size of the initial sample (rounded up to whole batches) instead of the
      time share; ``generations``: refinement generations instead of the rest of the budget.
    - ``progress(message)``: called after each batch.

    **Returns:** a :class:`FalsifyResult`.
    """
    if objective not in _objectives.OBJECTIVES:
        raise InputError("objective", f"one of {_objectives.OBJECTIVES}", objective)
    if budget_s is None and (n_initial is None or generations is None):
        raise ValueError("without a time budget give n_initial and generations")
    if not (isinstance(batch, int) and isinstance(elites, int) and 1 <= elites <= batch
            and batch % elites == 0):
        raise InputError("batch", "integers 1 <= elites <= batch, batch a multiple of elites",
                         (batch, elites))
    config = (EngineConfig() if config is None else config)._replace(
        horizon=float(region.horizon)).validated()
    if isinstance(reference, str):
        reference = problem.reference(reference)
    lo = np.append(region.x0_lo, region.phase_lo).astype(np.float64)
    hi = np.append(region.x0_hi, region.phase_hi).astype(np.float64)
    space = _SignalSpace(problem, config.perturbation if config.perturbed else None)
    d0 = len(lo)
    d = d0 + space.dim
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    best, history = _Best(), []
    counts = {"evaluations": 0, "last": 0.0}

    def evaluate(u):
        start = time.perf_counter()
        points = _design.to_region(u[:, :d0], lo, hi)
        # a searched perturbation: every candidate its own pieces and delay (one batch, one
        # compiled call); a perturbed loop with random signals: every candidate its own
        # realization (seed + its number), so the search also runs over the realizations
        values = space.values(u[:, d0:])
        index = counts["evaluations"] + np.arange(len(points)) if config.perturbed else None
        rollout = simulate(problem, reference, points[:, :-1], points[:, -1], config,
                           chunk=batch, signal_index=index, signal_values=values)
        loss = _objectives.losses(objective, rollout)
        best.offer(loss, points, rollout, index, values)
        counts["evaluations"] += len(u)
        counts["last"] = time.perf_counter() - start
        elapsed = time.perf_counter() - t0
        history.append((counts["evaluations"], round(elapsed, 3),
                        _objectives.value_of(objective, best.loss)))
        return loss

    def time_left(share):
        if budget_s is None:
            return True
        return time.perf_counter() - t0 + counts["last"] <= share * budget_s

    def report(stage):
        if progress is not None:
            progress(f"{stage}: {counts['evaluations']} trajectories, best "
                     f"{_objectives.value_of(objective, best.loss):.9g}")

    # 1. the space-filling sample, one Latin-hypercube block per batch
    sample_u, sample_loss = [], []
    while not sample_u or (len(sample_u) * batch < n_initial if n_initial is not None
                           else time_left(initial_share)):
        u = _design.design_block(batch, d, rng, first=not sample_u)
        if objective == "max-xt-after-entry" and not sample_u:
            u = _with_near_reference_starts(u, problem, reference, lo, hi, rng)
        sample_u.append(u)
        sample_loss.append(evaluate(u))
        report("sample")
    u_all, loss_all = np.concatenate(sample_u), np.concatenate(sample_loss)
    initial = _objectives.value_of(objective, float(np.min(loss_all)))
    n_sample = counts["evaluations"]

    # 2. refinement of the best few, one generation per batch
    state = _refine.select_elites(u_all, loss_all, min(elites, len(u_all)))
    lam = batch // len(state.u)
    done = 0
    while (done < generations) if generations is not None else time_left(1.0):
        children = _refine.offspring(state, lam, rng)
        state = _refine.update(state, children, evaluate(children), lam)
        done += 1
        report(f"refine {done}")
    value = _objectives.value_of(objective, best.loss)
    if space.dim:
        value = _replay_witness(problem, reference, config, objective, best, space)
    return FalsifyResult(
        objective=objective, value=value,
        threshold=_objectives.threshold(objective, problem), x0=best.x0, phase=best.phase,
        details=best.details, initial_value=initial, evaluations=counts["evaluations"],
        initial_evaluations=n_sample, generations=done, restarts=state.restarts,
        seconds=time.perf_counter() - t0, history=tuple(history))
