"""Batched rollout of the event-triggered closed loop (eqn:xt_trig, eqn:trig_con).

One trajectory is one lane of a ``jax.vmap`` over a ``lax.while_loop``; batches are cut into
chunks and the chunks are sharded over this process's JAX devices (``jax.local_devices()``, so
that in a multi-process run no chunk spans two processes) with ``shard_map``. Every loop
iteration of a lane integrates exactly one RK4 step from the lane's current point and then does
one of:

- STEP: a full step of size ``h`` (clipped to the horizon). If the event function
  ``c = max(min(h1, h2), s)`` is ``>= 0`` at its end, the lane switches to REFINE on that
  step; if ``c < 0`` at both ends but the cubic Hermite interpolant of ``h1``, ``h2`` and ``s``
  (values and time derivatives at both ends) reaches ``c >= 0`` inside the step, the lane PROBEs
  the suspected point first (this catches short windows, e.g. a graze of the r-sphere). Else
  the step is accepted.
- REFINE: one trial on the bracket ``[lo, hi]`` of the partial step size (Newton, falling
  back to Illinois regula falsi and bisection; the first aimed just short of the root of the
  step's Hermite cubic of ``c``), re-integrating the partial step from the step's start each
  time (no interpolation), until ``hi - lo <= event_tol``; the event is placed at ``hi``,
  where ``c >= 0`` holds. Two trials usually close the bracket.
- PROBE: integrate to the suspected point; if ``c >= 0`` there, REFINE on ``[0, probe]``,
  else accept the stored full step.
- RESTART: a zero step after a located point (or a probe's false alarm), which evaluates the
  step-start values (``y'``, the event function's components and their time derivatives) with
  the control now in force; after a plain step they are the step's end values, reused.

Here ``h1 = L_i^T |e| - sigma alpha3(||xt||) / beta(||xt||)`` (eqn:trig_con),
``h2 = ||xt|| - r`` and ``s`` is the exogenous input's switching function (negative between
jumps, ``-1`` for a smooth input). Before ``t_0`` the control is 0 and only ``h2`` counts.
At a located point the input switches (if ``s >= 0``) and then the trigger is evaluated with
the new ``v``: an event happens if ``min(h1, h2) >= 0``. ``L_i`` follows Remark rem:Li
(``L_i = min(L_{i-1}, L(||xt(t_i)||))``) or stays ``L_0`` (constant policy).

How the iterations are scheduled does not change what they compute. Without a trace and with
the adaptive policy, each round of the batch's loop first takes plain STEPs for every lane that
can (a cheap test shows the step has no hit and nothing for the probe to find), stopping a lane
at its first step that needs more; then the full loop body runs, for a few iterations, only on
the few lanes gathered there (at a hit, a refinement, a probe or a restart). Events are tens of
Hz at a 1 kHz step, so most iterations are plain steps and most of the body's cost is saved.

Per-trajectory statistics are accumulated in the loop (nothing but the optional event buffer
and trace grows with time): see :class:`Rollout`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec

from etverify._cache import kernel
from etverify._config import require_x64
from etverify._memory import require_memory
from etverify.engine._config import DONE, EngineConfig, Rollout, _Lane
from etverify.engine._lane import _lane_body, _lane_init
from etverify.engine._model import _make_model, make_trigger
from etverify.engine._schedule import (
    _FAST_PATH,
    _FAST_STEPS,
    _SLOW_ITERATIONS,
    _SLOW_SLOTS,
    _apply_event_writes,
    _apply_trace_writes,
    _empty_traces,
    _fast_phase,
    _fast_step,
    _select,
    _slow_phase,
)
from etverify.errors import InputError
from etverify.problem import Problem, Reference, check_claim_values, check_problem_functions


def _rollout_batch(model, problem, reference, config, x0s, phases, horizon, period,
                   seeds=None):
    """Run a batch to ``horizon`` (see module doc).

    ``horizon`` and the sampling ``period`` are traced scalars, so one compilation serves every
    horizon and every period. Without a trace, each round of the loop takes plain steps for
    all lanes on a fast path (:func:`_fast_phase`) and then runs the full loop body only for
    the few lanes at an event, a refinement, a probe or a restart (:func:`_slow_phase`): the
    lanes advance exactly as if every lane ran the full body at every iteration.
    """
    init = jax.vmap(functools.partial(_lane_init, model, problem, reference, config))
    body_lane = jax.vmap(functools.partial(_lane_body, model, problem, config, horizon, period))
    # a perturbed loop's lanes also take their signals' seeds
    lanes, write0 = init(x0s, phases) if seeds is None else init(x0s, phases, seeds)
    batch = x0s.shape[0]
    rows = jnp.arange(batch)
    cap = config.iteration_cap(horizon, period)
    events = _apply_event_writes(jnp.full((batch, config.max_events), jnp.nan), rows, write0,
                                 write0.event)
    traces = _empty_traces(batch, config.trace_length)
    traces = _apply_trace_writes(traces, rows, write0, write0.point)

    def active_of(lanes):
        return (lanes.status != DONE) & (lanes.n_iter < cap)

    def cond(carry):
        return jnp.any(active_of(carry[0]))

    # The fast path pays where events are sparse (tens of Hz at a 1 kHz step, the adaptive
    # policy). A constant L fires at kHz rates near r: nearly every lane needs the full body
    # nearly every step, so the plain loop below is faster there. The periodic-sampling
    # baseline, PETC (both land on a sampling grid, which the fast path's plain steps do not
    # place) and traced runs (a few trajectories, for figures) also take the plain loop.
    fast = (config.trace_length <= 0 and config.L_policy == "adaptive" and not config.sampled)
    if fast and _FAST_PATH:
        step = jax.vmap(functools.partial(_fast_step, model, problem, config, horizon, period,
                                          cap))
        unprobed = config._replace(interpolant_check=False)
        body_unprobed = jax.vmap(functools.partial(_lane_body, model, problem, unprobed, horizon,
                                                   period))
        slots = min(_SLOW_SLOTS, batch)

        def fast_slow(carry):
            lanes, events = carry
            lanes = _fast_phase(step, lanes, active_of, _FAST_STEPS, slots)
            return _slow_phase(body_lane, body_unprobed, lanes, events, active_of, slots,
                               _SLOW_ITERATIONS)

        lanes, events = jax.lax.while_loop(cond, fast_slow, (lanes, events))
        return _outputs(model, lanes, events, traces)

    def body(carry):  # with a trace: every lane runs the full body at every iteration
        lanes, events, traces = carry
        active = active_of(lanes)
        new, write = body_lane(lanes)
        # The step's arrays are materialised once: without this barrier XLA on CPU may fuse
        # (and so recompute) the whole RK4 step into every output of the loop state.
        new, write = jax.lax.optimization_barrier((new, write))
        lanes = _select(active, new, lanes)
        events = _apply_event_writes(events, rows, write, write.event & active)
        traces = _apply_trace_writes(traces, rows, write, write.point & active)
        return lanes, events, traces

    lanes, events, traces = jax.lax.while_loop(cond, body, (lanes, events, traces))
    return _outputs(model, lanes, events, traces)








def _outputs(model, lane: _Lane, events, traces) -> dict:
    x, _, _ = model.parts(jnp.moveaxis(lane.y, -1, 0))
    xt = jnp.moveaxis(lane.y, -1, 0)
    n = x.shape[0]
    xt_norm = jnp.sqrt(jnp.sum((xt[:n] - xt[n:2 * n]) ** 2, axis=0))
    out = dict(
        n_events=lane.n_events,
        event_times=events,
        min_inter_event=lane.min_gap,
        min_inter_event_index=lane.min_gap_index,
        t_first_entry=lane.t_entry,
        t_first_entry_r1=lane.t_entry_r1,
        events_before_entry=jnp.where(lane.entered, lane.events_before_entry, lane.n_events),
        xt_final=xt_norm,
        xt_max_after_entry=jnp.where(lane.entered, lane.xt_max_after, jnp.nan),
        t_xt_max_after_entry=lane.t_xt_max_after,
        xt_at_t0=lane.xt_at_t0,
        decrease_margin_max=lane.decrease_max,
        t_decrease_margin_max=lane.t_decrease_max,
        overflow=lane.overflow,
        diverged=lane.diverged,
        truncated=(lane.status != DONE),
        t_end=lane.t,
        n_steps=lane.n_steps,
        n_iterations=lane.n_iter,
        n_probes=lane.n_probes,
        jumps=lane.jumps,
        x_final=jnp.moveaxis(x, 0, -1),
        decrease_margin_max_exit=lane.decrease_max_exit,
    )
    if traces:
        tt, txt, tlhs, trhs, tev = traces
        out.update(trace_t=tt, trace_xt=txt, trace_lhs=tlhs, trace_rhs=trhs, trace_event=tev,
                   trace_count=jnp.minimum(lane.n_steps + 1, tt.shape[1]))
    return out


def _compiled(problem: Problem, reference: Reference, config: EngineConfig, n_devices: int):
    """:func:`_build_compiled`, kept in the kernel cache (compiled once per problem, reference,
    config and device count)."""
    return kernel("engine", problem, reference, config, n_devices,
                  build=lambda: _build_compiled(problem, reference, config, n_devices))


def _build_compiled(problem: Problem, reference: Reference, config: EngineConfig,
                    n_devices: int):
    """A jitted ``(x0s, phases, horizon) -> dict of arrays`` sharded over ``n_devices``, and
    the shardings of the batched inputs and of the (replicated) horizon and sampling period.
    ``config.horizon`` and the value of ``config.sampling_period`` are not used: pass a config
    with canonical values as the cache key (see :func:`_cache_key`)."""
    model = _make_model(problem, reference, periodic=config.sampling_period is not None,
                        trigger=make_trigger(problem, config),
                        perturbation=config.perturbation if config.perturbed else None)
    batched = functools.partial(_rollout_batch, model, problem, reference, config)
    if n_devices > 1:
        mesh = jax.make_mesh((n_devices,), ("batch",), devices=jax.local_devices()[:n_devices])
        spec = PartitionSpec("batch")
        seeds_spec = (spec,) if config.perturbed else ()
        batched = jax.shard_map(batched, mesh=mesh,
                                in_specs=(spec, spec, PartitionSpec(), PartitionSpec())
                                + seeds_spec,
                                out_specs=spec, check_vma=False)
        sharding = jax.sharding.NamedSharding(mesh, spec)
        replicated = jax.sharding.NamedSharding(mesh, PartitionSpec())
    else:
        sharding = replicated = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    return jax.jit(batched), sharding, replicated


def constant_L_event_buffer(horizon: float) -> int:
    """Events a constant-L run may need over ``horizon`` s: it fires at up to ~3.7 kHz on the
    built-in sweep region (Case I), so this leaves room for 6 kHz."""
    return int(6000 * horizon) + 1


def trace_length_for(horizon: float, step: float) -> int:
    """Trace rows for one run: every step point plus located events (~0.2 per step for the
    built-in problems) and some slack."""
    return math.ceil(horizon / step * 1.2) + 200


def default_chunk(n_devices: int) -> int:
    """Trajectories per compiled call. On CPU each loop iteration launches ~100 small kernels,
    so wider batches amortise the launches, but past ~512 lanes per device the loop state no
    longer stays in cache: 512 per device measured best here (2 cores)."""
    return 512 * n_devices


def simulate(problem: Problem, reference: Reference | str, x0s, phases,
             config: EngineConfig | None = None, chunk: int | None = None,
             progress: Callable[[int, int], None] | None = None,
             signal_index=None, signal_values=None) -> Rollout:
    """Simulate the event-triggered closed loop for a batch of initial states and phases.

    **Arguments:**
    - ``problem``: the design; ``reference``: a :class:`Reference` or the name of one of
      ``problem.references``.
    - ``x0s``: ``(batch, n)`` plant initial states; ``phases``: ``(batch,)`` reference phases
      (a scalar or a single state is broadcast).
    - ``config``: :class:`EngineConfig` (default settings if None); ``chunk``: trajectories
      per compiled call (a multiple of this process's device count; default
      :func:`default_chunk`); ``progress(done, total)`` is called after each chunk.
    - ``signal_index``: with a perturbation, each trajectory's index for its random signals'
      seeds (``seed + index``, :meth:`~etverify.loop.Perturbation.seeds`; default
      ``0, 1, ...``).
    - ``signal_values``: with a searched perturbation
      (:attr:`~etverify.loop.Perturbation.searched`), each trajectory's own values: a dict
      with ``"disturbance"`` ``(batch, K, p)`` and ``"noise"`` ``(batch, K, n)`` for the
      ``table`` signals, ``"delay"`` ``(batch,)`` (in ``[0, delay]``) for ``lane_delay``.

    **Returns:** a :class:`Rollout` of numpy arrays with a leading batch axis.
    """
    require_x64()
    check_problem_functions(problem)  # a problem built in code, not loaded: the same check
    check_claim_values(problem)
    config = (EngineConfig() if config is None else config).validated()
    if isinstance(reference, str):
        reference = problem.reference(reference)
    x0s = np.asarray(x0s, dtype=np.float64)
    if x0s.ndim == 1:
        x0s = x0s[None, :]
    if x0s.ndim != 2 or x0s.shape[1] != problem.n:
        raise InputError("x0", f"{problem.n} numbers per initial state", x0s.shape)
    phases = np.asarray(phases, dtype=np.float64).reshape(-1)
    batch = max(len(x0s), len(phases))
    if len(x0s) == 1:
        x0s = np.repeat(x0s, batch, axis=0)
    if len(phases) == 1:
        phases = np.repeat(phases, batch)
    if len(x0s) != batch or len(phases) != batch:
        raise InputError("phases", f"one phase per initial state ({len(x0s)})", len(phases))
    if not (np.all(np.isfinite(x0s)) and np.all(np.isfinite(phases))):
        raise InputError("x0/phase", "finite numbers")

    # the event-time buffers of the whole batch (on the device, on the host, merged): refused
    # before they are allocated when they cannot fit
    require_memory("max_events", config.max_events, 3 * 8.0 * batch,
                   what=f"{batch} trajectories x max_events x 8 bytes x 3 copies: ")
    n_dev = len(jax.local_devices())  # this process's (a multi-process run shares no chunk)
    # Small batches run on one device: sharding them would only add padding.
    n_use = n_dev if batch >= 2 * n_dev else 1
    if chunk is None:
        chunk = default_chunk(n_use)
    chunk = max(n_use, (min(chunk, _round_up(batch, n_use)) // n_use) * n_use)
    fn, sharding, replicated = _compiled(problem, reference, _cache_key(config), n_use)
    horizon = jax.device_put(np.float64(config.horizon), replicated)
    period = jax.device_put(np.float64(_runtime_period(config)), replicated)
    padded = _round_up(batch, chunk)
    pad = padded - batch
    x0p = np.concatenate([x0s, np.repeat(x0s[-1:], pad, axis=0)])
    php = np.concatenate([phases, np.repeat(phases[-1:], pad)])
    seeds = None
    if config.perturbed:
        index = np.arange(batch) if signal_index is None else np.asarray(signal_index)
        if index.shape != (batch,):
            raise InputError("signal_index", f"one index per trajectory ({batch})", index.shape)
        seeds = config.perturbation.seeds(index)
        seeds = np.concatenate([seeds, np.repeat(seeds[-1:], pad, axis=0)])
        if config.perturbation.searched:
            seeds = (seeds, *_lane_values(problem, config.perturbation, signal_values, batch,
                                          pad))
    elif signal_values is not None:
        raise InputError("signal_values", "only with a searched perturbation (table signals "
                         "or lane_delay)")
    pieces = []
    for start in range(0, padded, chunk):
        args = (x0p[start:start + chunk], php[start:start + chunk])
        rows = slice(start, start + chunk)
        tail = () if seeds is None else (jax.tree_util.tree_map(
            lambda a, rows=rows: jax.device_put(a[rows], sharding), seeds),)
        out = fn(*(jax.device_put(a, sharding) for a in args), horizon, period, *tail)
        pieces.append(out)
        if progress is not None:
            jax.block_until_ready(out)
            progress(min(start + chunk, batch), batch)
    host = [jax.device_get(p) for p in pieces]
    merged = {k: np.concatenate([np.asarray(p[k]) for p in host])[:batch] for k in host[0]}
    return Rollout(**merged)


def _lane_values(problem, perturbation, values, batch: int, pad: int) -> tuple:
    """``(w_table, n_table, delay)``, each padded by ``pad`` rows: the searched perturbation's
    run-time values per trajectory (:func:`simulate`'s ``signal_values``), checked against
    the bounds (an empty ``(batch, 0)`` table for a channel that is not a ``table``)."""
    values = values or {}
    out = []
    for name, sig, dim in (("disturbance", perturbation.disturbance, problem.w_dim),
                           ("noise", perturbation.noise, problem.n)):
        if sig is not None and sig.kind == "table":
            shape = (batch, sig.n_pieces, dim)
            if name not in values:
                raise InputError("signal_values", f"a {name!r} table of shape {shape}")
            table = np.asarray(values[name], np.float64)
            if table.shape != shape:
                raise InputError(f"signal_values.{name}", f"shape {shape}", table.shape)
            bound = np.asarray(sig.amplitude, np.float64)
            if not (np.all(np.isfinite(table)) and np.all(np.abs(table) <= bound)):
                raise InputError(f"signal_values.{name}", f"values within [-B, B], B = "
                                 f"{bound.tolist()}")
        else:
            table = np.zeros((batch, 0))
        out.append(np.concatenate([table, np.repeat(table[-1:], pad, axis=0)]))
    if perturbation.lane_delay:
        if "delay" not in values:
            raise InputError("signal_values", f"a 'delay' per trajectory ({batch})")
        delay = np.asarray(values["delay"], np.float64).reshape(-1)
        if delay.shape != (batch,) or not np.all((delay >= 0) & (delay <= perturbation.delay)):
            raise InputError("signal_values.delay", f"{batch} delays in [0, "
                             f"{perturbation.delay!r}]", delay.shape)
    else:
        delay = np.full(batch, float(perturbation.delay))
    out.append(np.concatenate([delay, np.repeat(delay[-1:], pad)]))
    return tuple(out)


def _runtime_period(config: EngineConfig) -> float:
    """The sampling grid's spacing passed at run time: the baseline's ``sampling_period`` or
    PETC's ``trigger_period`` (0 when steps land on no grid)."""
    if config.trigger == "petc":
        return config.trigger_period
    return config.sampling_period or 0.0


def _cache_key(config: EngineConfig) -> EngineConfig:
    """The config with its runtime values (horizon, sampling period) made canonical, and the
    parameters of rules that do not use them reset to their defaults."""
    period = None if config.sampling_period is None else 1.0
    key = config._replace(horizon=0.0, sampling_period=period, trigger_period=1.0)
    if config.trigger != "dynamic":
        key = key._replace(eta_rate=1.0, theta=1.0)
    if config.trigger != "petc":
        key = key._replace(trigger_sigma_check=None)
    # seeds are run-time inputs; a perturbation with no active channel is the nominal loop
    key = key._replace(perturbation=config.perturbation.canonical() if config.perturbed
                       else None)
    return key


def _round_up(value: int, multiple: int) -> int:
    return -(-value // multiple) * multiple
