"""The stages of a sweep and the typed records they pass to each other.

:func:`prepare` turns a config into the :class:`SweepInputs` every later stage reads (the
sample, the engine configs, the baselines' sample indices, the fingerprints); :func:`open_chunks`
makes the output folder's chunks those of this sweep; then the batch (:func:`main_batch`), the
baselines (:func:`constant_L`, :func:`certified_L_table` and :func:`certified_L`,
:func:`periodic`, gathered in :class:`Baselines`), verify's bounds (:func:`verify_bounds`), the
theorem's ``T`` (:func:`theorem_T_stage`) and the checks (:func:`run_checks`, a
:class:`Checks`). :mod:`etverify.sweep._pipeline` decides their order (one after the other, or
the bound module and the baselines beside the batch).
"""

from __future__ import annotations

import hashlib
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from etverify._memory import require_memory
from etverify.errors import InputError
from etverify.fileio import atomic_write_json, remove_file
from etverify.sweep._baselines import periodic_baseline
from etverify.sweep._bounds import (
    EXPECTED_FAILURES,
    TheoremT,
    certified_table,
    failure_reason,
    theorem_T,
)
from etverify.sweep._checks import (
    check_accumulation,
    check_decrease,
    check_divergence,
    check_inter_event,
    check_ultimate_bound,
    locators,
)
from etverify.sweep._cluster import Session
from etverify.sweep._config import (
    SweepConfig,
    check_dims,
    resolve_problem,
    sample_indices,
    sample_initial_states,
    with_default_reference,
)
from etverify.sweep._manifest import MANIFEST, Manifest
from etverify.sweep._report import FORMAT, remove_finals
from etverify.sweep._runner import (
    BOUND_SOURCES,
    ENGINE_SOURCES,
    Progress,
    Runner,
    code_hash,
    read_json,
)
from etverify.verdicts import UNKNOWN, Verdict, jsonable

# ================================================================================= records


@dataclass(frozen=True, eq=False)
class SweepInputs:
    """Everything the stages read, fixed before the first chunk: the config and the problem,
    the sample ``(x0s, phases)`` and ``R_start`` (each trajectory's ``max(||xt(0)||, r)``), the
    baselines' sample indices, the engine configs of the batch and of the constant-L baseline,
    and the fingerprints that decide which saved results may be reused."""

    cfg: SweepConfig
    problem: object
    reference: object
    problem_tag: str
    engine_cfg: object
    constant_cfg: object
    x0s: np.ndarray
    phases: np.ndarray
    R_start: np.ndarray
    idx_c: np.ndarray  # constant-L sample
    idx_z: np.ndarray  # certified-L sample
    idx_p: np.ndarray  # periodic-sampling sample
    compare: tuple  # ((rule, engine config), ...) of the compared rules besides the checked one
    fingerprint: str  # of the chunks: config, sample, engine sources, problem file, tag
    problem_files: tuple  # the user's problem file, hashed into both fingerprints
    bounds: Callable | None  # verify's bound stage ``(problem, reference, R) -> dict``
    localize_iterations: int

    @property
    def out(self) -> Path:
        return Path(self.cfg.out)

    @property
    def chunk_dir(self) -> Path:
        return self.out / "chunks"

    @property
    def n(self) -> int:
        return len(self.x0s)

    @property
    def bound_code(self) -> str:
        """The hash that keys the saved results of the bound module."""
        return code_hash(BOUND_SOURCES, self.problem_files)


class Baselines(NamedTuple):
    """The baselines' reduced results (None: not run): constant L, certified L (with the
    reason when its table is unavailable) and the periodic-sampling bisection's summary."""

    constant: dict | None
    certified: dict | None
    certified_note: str | None
    periodic: dict | None


class Checks(NamedTuple):
    """The verdicts of checks (a)-(e), and verify's L(R) claim (empty for a plain sweep)."""

    sweep: dict
    bounds: dict


class Timings:
    """Seconds per stage, summed (stages in two threads may add to the same name)."""

    def __init__(self):
        self.seconds: dict = {}
        self._lock = threading.Lock()

    def add(self, name: str, seconds: float) -> None:
        with self._lock:
            self.seconds[name] = self.seconds.get(name, 0.0) + seconds

    def timed(self, name: str, fn, *args):
        t0 = time.perf_counter()
        try:
            return fn(*args)
        finally:
            self.add(name, time.perf_counter() - t0)


# =================================================================================== setup


def problem_files(cfg: SweepConfig) -> tuple:
    """The user's problem file of ``--problem path/file.py:NAME`` (empty for a built-in)."""
    spec = cfg.problem
    if ":" in spec and spec.rsplit(":", 1)[0].endswith(".py"):
        return (spec.rsplit(":", 1)[0],)
    return ()


def prepare(cfg: SweepConfig, problem=None, reference=None, problem_tag: str = "",
            bounds: Callable | None = None, localize_iterations: int = 12) -> SweepInputs:
    """The :class:`SweepInputs` of a config (``problem`` / ``reference`` replace the names in
    it, see :func:`~etverify.sweep.run_sweep`)."""
    from etverify.engine import EngineConfig, constant_L_event_buffer

    if problem is None:
        problem, ref_named = resolve_problem(cfg)
        reference = reference or ref_named
    cfg = with_default_reference(cfg, problem)  # the summary and replays name it
    if reference is None:
        reference = problem.reference(cfg.reference)
    check_dims(cfg, problem)
    if bounds is not None:  # verify: the Lyapunov data its bound stage will sample
        check_lyapunov_early(cfg, problem, reference)
    engine_cfg = cfg.trigger_spec().engine(EngineConfig(
        horizon=cfg.horizon, step=cfg.step, L_policy=cfg.L_policy,
        max_events=cfg.max_events)).validated()
    check_memory(cfg, problem.n)
    perturbation = cfg.perturbation(problem)  # the [perturbation] table (docs/perturbation.md)
    if perturbation is not None:
        engine_cfg = engine_cfg._replace(perturbation=perturbation).validated()
    x0s, phases = sample_initial_states(cfg, problem.n)
    N = len(x0s)
    files = problem_files(cfg)
    fingerprint = "-".join([cfg.fingerprint(), hashlib.sha256(
        x0s.tobytes() + phases.tobytes()).hexdigest()[:12], code_hash(ENGINE_SOURCES, files),
        problem_tag])
    me = max(cfg.max_events, constant_L_event_buffer(cfg.horizon))
    return SweepInputs(
        cfg=cfg, problem=problem, reference=reference, problem_tag=problem_tag,
        engine_cfg=engine_cfg, constant_cfg=engine_cfg._replace(L_policy="constant",
                                                                max_events=me),
        x0s=x0s, phases=phases,
        R_start=np.maximum(_initial_xt_norm(reference, x0s, phases), float(problem.r)),
        idx_c=sample_indices(N, cfg.constant_L_sample),
        idx_z=sample_indices(N, cfg.certified_L_sample),
        idx_p=sample_indices(N, cfg.periodic_sample),
        compare=tuple((rule, cfg.trigger_spec(rule).engine(engine_cfg).validated())
                      for rule in (cfg.compare_triggers or ()) if rule != cfg.trigger),
        fingerprint=fingerprint, problem_files=files, bounds=bounds,
        localize_iterations=localize_iterations)


# Memory a sweep holds per trajectory (the sample, the reduced results, the table and the
# output files being written; measured about 0.65 kB with n = 2), with a margin, per state
# dimension more.
BYTES_PER_TRAJECTORY = 1024.0
BYTES_PER_TRAJECTORY_STATE = 16.0


def check_memory(cfg: SweepConfig, n_state: int) -> None:
    """Refuse, before sampling, a sweep whose arrays cannot fit this machine's memory: the
    per-trajectory results of ``n`` trajectories, and a chunk's event buffers
    (``chunk x max_events`` float64, three copies)."""
    require_memory("sweep.n", cfg.n, BYTES_PER_TRAJECTORY + BYTES_PER_TRAJECTORY_STATE * n_state,
                   what="about 1 kB per trajectory: ")
    require_memory("sweep.max_events", cfg.max_events, 3 * 8.0 * min(cfg.chunk, cfg.n),
                   what=f"chunk {min(cfg.chunk, cfg.n)} x max_events x 8 bytes x 3 copies: ")


def check_lyapunov_early(cfg, problem, reference) -> None:
    """The bound stage's sampled checks of the Lyapunov data (problem/_check.py), at
    ``mu(R)`` for an ``R`` above every ``||xt(t_0)||`` of the sweep: ``||x0 - xd||`` over the
    initial states' box (or points) and the reference's box, or ``r``. Run before the first
    chunk: a refusal after the whole sweep would leave its chunks for nothing."""
    import math

    import jax

    from etverify.problem import check_beta, check_lyapunov_sandwich

    n = problem.n
    if cfg.x0_sampling == "list" and cfg.x0_points:
        pts = np.asarray(cfg.x0_points, np.float64)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
    else:
        lo, hi = np.asarray(cfg.x0_lo, np.float64), np.asarray(cfg.x0_hi, np.float64)
    d_lo, d_hi = (np.asarray(b, np.float64)[:n] for b in reference.bounds)
    far = np.maximum(np.abs(lo - d_hi), np.abs(hi - d_lo))
    R0 = max(float(np.linalg.norm(far)), float(problem.r))
    with jax.ensure_compile_time_eval():
        R = float(problem.lyapunov.mu(R0)) * (1 + 1e-9)
    if math.isfinite(R) and R > 0:
        check_lyapunov_sandwich(problem, R)
        check_beta(problem, reference, R)


def _initial_xt_norm(reference, x0s, phases) -> np.ndarray:
    import jax
    import jax.numpy as jnp

    xd0 = np.asarray(jax.vmap(lambda ph: reference.initial(ph)[0])(jnp.asarray(phases)))
    return np.linalg.norm(x0s - xd0, axis=1)


def open_chunks(inp: SweepInputs, progress: Progress, session: Session | None) -> Manifest:
    """Make ``OUT/`` hold this sweep's files only, before any work, and return the chunk
    :class:`Manifest` the runner checks saved chunks against.

    Process 0 (or the only process) deletes the final files of an earlier run (``summary.json``
    first: it is the commit marker, written last), says so when the folder held chunks of
    another configuration and deletes them, deletes temp files a killed write left, and merges
    the other processes' manifest parts into ``manifest.json``; in a multi-process sweep every
    other process then checks, after a barrier, that it runs the same sweep."""
    chunk_dir = inp.chunk_dir
    manifest_path = chunk_dir / MANIFEST
    pid = 0 if session is None else session.cluster.process_id
    manifest = Manifest(chunk_dir, inp.fingerprint, {"format": FORMAT,
                                                     "config": inp.cfg.to_dict()}, pid)
    if pid == 0:
        remove_finals(inp.out)
        old = read_json(manifest_path)
        if old is not None and old.get("fingerprint") != inp.fingerprint:
            progress.say(f"sweep: {inp.out} holds chunks of another configuration; "
                         "starting over")
            for p in [*chunk_dir.glob("*.npz"), *chunk_dir.glob("*.json")]:
                remove_file(p)
        for p in [*chunk_dir.glob(".*.tmp"), *inp.out.glob(".*.tmp")]:  # killed writes
            remove_file(p)
        manifest.adopt()
    if session is None:
        return manifest
    session.barrier("setup")  # process 0 has cleared stale chunks and written the manifest
    if pid != 0:
        if (read_json(manifest_path) or {}).get("fingerprint") != inp.fingerprint:
            raise InputError("out", "the same sweep (config, problem and code) in every "
                             "process and an output folder they share",
                             f"process {pid} does not find process 0's manifest "
                             f"{inp.fingerprint} in {manifest_path}")
        manifest.write_header()
        manifest.refresh()
    return manifest


# ============================================================================= engine runs


def share_chunks(inp: SweepInputs, runner: Runner, session: Session) -> None:
    """A multi-process sweep's shared part: the batch's and the constant-L sample's chunks,
    claimed one at a time by whichever process is free, then the barrier after them."""
    runner.share("main", inp.problem, inp.reference, inp.engine_cfg, inp.x0s, inp.phases)
    if inp.idx_c.size:
        runner.share("constant", inp.problem, inp.reference, inp.constant_cfg,
                     inp.x0s[inp.idx_c], inp.phases[inp.idx_c])
    session.barrier("chunks")


def main_batch(inp: SweepInputs, runner: Runner, session: Session | None,
               progress: Progress) -> dict:
    """The checked batch's reduced results (in a multi-process sweep, after this process's
    share and every other's: a lost process raises :class:`PeerLost` at the barrier)."""
    if session is not None:
        share_chunks(inp, runner, session)
    return runner.run("main", inp.problem, inp.reference, inp.engine_cfg, inp.x0s, inp.phases)


def constant_L(inp: SweepInputs, runner: Runner) -> dict | None:
    """The constant-L baseline on its sample (Remark rem:Li's ``L_i = L_0``)."""
    if not inp.idx_c.size:
        return None
    return runner.run("constant", inp.problem, inp.reference, inp.constant_cfg,
                      inp.x0s[inp.idx_c], inp.phases[inp.idx_c])


def certified_L_table(inp: SweepInputs) -> tuple:
    """``(table, note)``: the certified L(R) table of the certified-L baseline, or
    ``(None, why)``; ``(None, None)`` when the baseline is off."""
    if not inp.idx_z.size:
        return None, None
    return certified_table(inp.problem, inp.reference, inp.R_start)


def certified_L(inp: SweepInputs, runner: Runner, get_table: Callable) -> tuple:
    """``(results, note)`` of the certified-L baseline; ``get_table()`` gives the table's
    :func:`certified_L_table` (it may wait for the thread computing it)."""
    if not inp.idx_z.size:
        return None, None
    table, note = get_table()
    if table is None:
        return None, note
    certified = inp.problem.replace(lipschitz=table)
    return runner.run("certified", certified, inp.reference, inp.engine_cfg,
                      inp.x0s[inp.idx_z], inp.phases[inp.idx_z]), None


def periodic(inp: SweepInputs, runner: Runner, progress: Progress) -> dict | None:
    """The periodic-sampling baseline on its sample (:func:`periodic_baseline`)."""
    if not inp.idx_p.size:
        return None
    # (the baseline replaces the trigger: an update at every sample, whatever the rule)
    static = inp.engine_cfg._replace(trigger="static", perturbation=None)  # (nominal)
    return periodic_baseline(runner, inp.cfg, inp.problem, inp.reference, static,
                             inp.x0s, inp.phases, inp.idx_p, None, progress)


def nominal_loop(inp: SweepInputs, runner: Runner) -> dict | None:
    """A perturbed sweep's loop without its perturbation, on the batch's own initial states
    and phases (chunks ``nominal_*``), for the report's comparison; None when unperturbed."""
    if not inp.engine_cfg.perturbed:
        return None
    return runner.run("nominal", inp.problem, inp.reference,
                      inp.engine_cfg._replace(perturbation=None), inp.x0s, inp.phases)


def compare_triggers(inp: SweepInputs, runner: Runner, main: dict) -> dict | None:
    """``{rule: reduced results}`` of every compared rule on the batch's own initial states and
    phases (the checked rule's are ``main``; the others' chunks are ``compare_<rule>_*``);
    None when no comparison is asked (``trigger.compare``)."""
    if not inp.cfg.compare_triggers:
        return None
    out = {inp.cfg.trigger: main}
    for rule, config in inp.compare:
        out[rule] = runner.run(f"compare_{rule}", inp.problem, inp.reference, config, inp.x0s,
                               inp.phases)
    return {rule: out[rule] for rule in inp.cfg.compare_triggers}


# ============================================================================ bound module


def verify_bounds(inp: SweepInputs, progress: Progress) -> dict | None:
    """``verify``'s bound stage (the L(R) claim, the constants, T), saved under
    ``chunks/bounds.json`` keyed by the bound code's hash (with the user's problem file) and
    ``R``. An expected failure of the bound module gives an UNKNOWN claim with its reason; a
    bad input (:class:`InputError`) stops the sweep; anything else propagates."""
    if inp.bounds is None:
        return None
    path = inp.chunk_dir / "bounds.json"
    key = {"code": inp.bound_code, "R": float(np.max(inp.R_start))}
    saved = read_json(path)
    if isinstance(saved, dict) and saved.get("key") == key and saved.get("bounds") is not None:
        return saved["bounds"]
    progress.note("verify: computing the bounds (L(R) claim, constants, T)")
    try:
        bounds_out = jsonable(inp.bounds(inp.problem, inp.reference, key["R"]))
    except InputError:
        raise
    except EXPECTED_FAILURES as exc:
        return {"verdict": UNKNOWN, "error": failure_reason(exc)}
    atomic_write_json(path, {"key": key, "bounds": bounds_out})
    return bounds_out


def theorem_T_stage(inp: SweepInputs, R0: np.ndarray) -> TheoremT:
    """The theorem's ``T`` at each radius of ``R0`` (cached in ``chunks/theorem_T.json``)."""
    cfg = inp.cfg
    if not cfg.theorem_T:
        return TheoremT(np.full(inp.n, np.nan), "disabled",
                        "T not computed (bounds.theorem_T = false)")
    if inp.engine_cfg.perturbed:
        return TheoremT(np.full(inp.n, np.nan), "disabled",
                        "T not computed: the theorems bound the unperturbed loop "
                        "(docs/theory.md section 11)")
    return theorem_T(inp.problem, inp.reference, R0, rtol=cfg.bounds_rtol, n_grid=cfg.T_grid,
                     cache=inp.chunk_dir / "theorem_T.json", extra_files=inp.problem_files)


def trajectory_R0(inp: SweepInputs, main: dict) -> np.ndarray:
    """Each trajectory's ``R0 = max(||xt(t_0)||, r, R_start)`` (NaN: it never reached t_0)."""
    xt0 = main["xt_at_t0"]
    R0 = np.maximum(xt0, float(inp.problem.r))
    return np.where(np.isfinite(xt0), np.maximum(R0, inp.R_start), np.nan)


# ================================================================================== checks


def ultimate_bound(inp: SweepInputs) -> float:
    """Check (b)'s bound: ``r1``, or under an additive disturbance ``r1_w`` (docs/theory.md
    section 11; with noise or a delay, ``r1`` is an observation)."""
    from etverify.loop import disturbed_ultimate_bound

    if not inp.engine_cfg.perturbed:
        return float(inp.problem.r1)
    r1_w = disturbed_ultimate_bound(inp.problem, inp.engine_cfg.perturbation)["r1_w"]
    return float(inp.problem.r1) if r1_w is None else max(float(inp.problem.r1), r1_w)


def run_checks(inp: SweepInputs, main: dict, Tt: TheoremT, bounds_out: dict | None) -> Checks:
    """Checks (a)-(e) on the batch, and verify's L(R) claim from ``bounds_out``."""
    cfg, problem = inp.cfg, inp.problem
    x0s, phases = inp.x0s, inp.phases
    locate_bound, locate_decrease = locators(problem, inp.reference, inp.engine_cfg, x0s,
                                             phases)
    sweep = {
        "a_inter_event_T": check_inter_event(cfg, main, Tt, x0s, phases,
                                             inp.engine_cfg.event_tol),
        "b_ultimate_bound": check_ultimate_bound(cfg, main, ultimate_bound(inp), x0s, phases,
                                                 locate_bound),
        "c_decrease": check_decrease(
            cfg, main, problem, x0s, phases,
            lambda i, tol: locate_decrease(i, iterations=inp.localize_iterations, tol=tol)),
        "d_no_accumulation": check_accumulation(cfg, main, x0s, phases),
        "e_no_divergence": check_divergence(cfg, main, x0s, phases),
    }
    claims = {}
    if bounds_out is not None:
        claims["L_claim"] = Verdict(
            bounds_out.get("verdict", UNKNOWN), "L(R) claim eqn:lip_gamma (etverify bounds)",
            {"R": bounds_out.get("R"), "error": bounds_out.get("error"),
             "L_certified": bounds_out.get("L_certified"),
             "L_claimed": bounds_out.get("L_claimed"),
             "reference_set": bounds_out.get("reference_set"),
             "undecided": bounds_out.get("undecided"),
             "counterexample": bounds_out.get("counterexample")})
    return Checks(sweep, claims)
