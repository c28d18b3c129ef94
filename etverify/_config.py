"""JAX settings that etverify's verdicts depend on, made in one place: :func:`configure`.

``import etverify`` changes nothing and runs nothing in JAX, so a user can set JAX up before or
after importing it. :func:`configure` (called by the command line and the test suite) turns on
float64, asks for one CPU device per core and, optionally, JAX's persistent compilation cache.
Library entry points call :func:`require_x64`, which turns float64 on where it is off (a
verdict computed in float32 would be meaningless); the device count cannot change once JAX has
run, so only :func:`configure` sets it.
"""

from __future__ import annotations

import contextlib
import functools
import os
import threading

import jax

CACHE_MAX_BYTES = 1 << 30  # the persistent compilation cache's size (LRU with filelock)
_MIN_COMPILE_SECONDS = 0.0  # every executable: a read is faster than the smallest compile


# XLA:CPU's elemental emitter compiles the bound module's big interval and affine kernels
# (ten thousand elementwise operations and more, run on a few thousand boxes a call) faster
# than its fusion emitters, with bit-identical results (tests/test_interval.py); the engine
# and certify keep XLA's defaults. Reductions are left to XLA's own loop emitter rather than
# YNNPACK fusions: the kernels' many short reductions (sums over an affine form's ~10 noise
# symbols, the norms) run slower as YNN calls. Measured figures: benchmarks/README.md.
_INTERVAL_KERNEL_OPTIONS = {"xla_cpu_use_fusion_emitters": False,
                            "xla_cpu_experimental_ynn_fusion_type": ""}
# A kernel traced to more equations than this compiles alone (interval_jit). The flexible
# joint's L(R) and closed-loop kernels (9.4k and 11.1k equations) and the spring's (under
# 8k) compile side by side, for a little more peak memory (benchmarks/README.md). Larger
# kernels, whose compiler working set grows with them, wait for one another.
EXCLUSIVE_COMPILE_EQNS = 12_000
_ONE_COMPILE_AT_A_TIME = threading.Lock()  # held by one such compilation at a time


@functools.cache
def interval_compiler_options() -> dict:
    """The XLA options for the bound kernels; ``{}`` where this backend does not take them
    (another jaxlib, a GPU): checked once, on first use, by compiling a trivial function."""
    try:
        jax.jit(lambda x: x + 1.0, compiler_options=_INTERVAL_KERNEL_OPTIONS).lower(
            1.0).compile()
    except Exception:  # noqa: BLE001 - any refusal: XLA's defaults
        return {}
    return dict(_INTERVAL_KERNEL_OPTIONS)


def kept_jit(fn, *, keep: str | None = None, compiler_options: dict | None = None,
             exclusive: bool = False, **kw):
    """``jax.jit`` compiled once per argument signature, explicitly, and with ``keep`` (the
    kernel's content key, :func:`etverify._stored_kernels.content_key`) kept on disk while
    the compilation cache is on: a later run loads the executable instead of tracing,
    lowering and compiling (:mod:`etverify._stored_kernels`).

    ``exclusive``: a kernel of more than ``EXCLUSIVE_COMPILE_EQNS`` equations waits for any
    other such compilation to finish (tracing is done before the wait): ``bounds`` builds the
    L(R) and the closed-loop kernels on two threads, and on the flexible joint compiling both
    at once cost more peak memory (some 400 and 300 MB of compiler working set) than it saved
    time. After a compilation the memory the compiler freed is handed back
    (:func:`release_freed_memory`)."""
    from etverify import _stored_kernels

    options = dict(compiler_options or {})
    if keep is not None:
        # The kept kernel's own name for its module: JAX's cache keys by the module, so a
        # kernel kept under a new key (etverify updated) compiles afresh, and is kept, rather
        # than being answered by the cache (whose copy would not be kept, see below).
        fn = _renamed(fn, f"{getattr(fn, '__name__', 'kernel')}_kept_{keep[:16]}")
    jitted = jax.jit(fn, compiler_options=options or None, **kw)
    compiled_for: dict = {}  # argument signature -> executable

    def signature(args, kwargs):  # never traced: compiler_options need a top-level jit
        leaves, tree = jax.tree.flatten((args, kwargs))
        return tree, tuple(jax.typeof(v) for v in leaves)

    def compile_fresh(sig, args, kwargs):
        traced = jitted.trace(*args, **kwargs)
        lowered = traced.lower()
        alone = exclusive and len(traced.jaxpr.eqns) > EXCLUSIVE_COMPILE_EQNS
        hits_before = _persistent_cache_hits()
        with _ONE_COMPILE_AT_A_TIME if alone else contextlib.nullcontext():
            compiled = lowered.compile()
        # An executable that JAX's own cache handed back does not serialize whole (XLA:CPU
        # writes it without its object code: the copy loads, then fails to run), so only
        # a fresh compilation is kept.
        if keep is not None and _persistent_cache_hits() == hits_before:
            _stored_kernels.save(keep, sig, options, compiled)
        release_freed_memory()
        return compiled

    @functools.wraps(fn)
    def call(*args, **kwargs):
        sig = signature(args, kwargs)
        compiled = compiled_for.get(sig)
        if compiled is not None:
            return compiled(*args, **kwargs)
        loaded = None if keep is None else _stored_kernels.load(keep, sig, options)
        if loaded is not None:
            try:  # a kept kernel that does not run is dropped and compiled afresh
                out = jax.block_until_ready(loaded(*args, **kwargs))
                compiled_for[sig] = loaded
                return out
            except jax.errors.JaxRuntimeError:
                _stored_kernels.discard(keep, sig, options)
        compiled = compile_fresh(sig, args, kwargs)
        compiled_for[sig] = compiled  # one assignment: no half-set state
        return compiled(*args, **kwargs)

    return call


def _renamed(fn, name: str):
    """``fn`` under another ``__name__`` (the name JAX gives the lowered module)."""
    @functools.wraps(fn)
    def named(*args, **kwargs):
        return fn(*args, **kwargs)

    named.__name__ = named.__qualname__ = "".join(c if c.isalnum() else "_" for c in name)
    return named


_CACHE_HIT_EVENT = "/jax/compilation_cache/cache_hits"
_HITS = threading.local()  # per thread: compilations JAX's persistent cache answered
_HIT_LISTENER_LOCK = threading.Lock()


@functools.cache
def _count_cache_hits() -> None:
    """Register, once for the process, the listener that counts ``_HITS`` (registering and
    removing one per compilation would change the listener list while another thread's
    compilation reads it)."""
    def on_event(event, **_kw):
        if event == _CACHE_HIT_EVENT:
            _HITS.count = getattr(_HITS, "count", 0) + 1

    jax.monitoring.register_event_listener(on_event)


def _persistent_cache_hits() -> int:
    """How many of this thread's compilations JAX's persistent cache has answered so far."""
    with _HIT_LISTENER_LOCK:  # one registration even when two threads start at once
        _count_cache_hits()
    return getattr(_HITS, "count", 0)


def interval_jit(fn, *, keep: str | None = None, **kw):
    """:func:`kept_jit` with :func:`interval_compiler_options`, one big compilation at a time
    (``exclusive``), for the bound module's big kernels."""
    return kept_jit(fn, keep=keep, compiler_options=interval_compiler_options(),
                    exclusive=True, **kw)


@functools.cache
def _malloc_trim():
    try:
        import ctypes

        return getattr(ctypes.CDLL(None), "malloc_trim", None)
    except (OSError, AttributeError):  # pragma: no cover - no C library to ask
        return None


def release_freed_memory() -> None:
    """Return the C heap's free pages to the system (glibc's ``malloc_trim``; nothing
    elsewhere). Compiling one of the bound module's big kernels frees some hundred MB that
    glibc would otherwise keep (the flexible joint's L(R) kernel: 740 -> 600 MB resident), and
    the next compile, on another thread, would add its own on top."""
    trim = _malloc_trim()
    if trim is not None:
        trim(0)


def _cores() -> int:
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, int(os.cpu_count() or 1))


def _device_count_chosen_by_user() -> bool:
    return ("xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", "")
            or bool(os.environ.get("JAX_NUM_CPU_DEVICES"))
            or getattr(jax.config, "jax_num_cpu_devices", -1) not in (-1, None))


def require_x64() -> None:
    """Turn on float64 if it is off (every verdict depends on it); idempotent and cheap."""
    if not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)


def configure(*, cpu_devices: int | str | None = "auto", compile_cache: bool | str = False
              ) -> dict:
    """Set JAX up for etverify; returns what was set.

    - float64 (``jax_enable_x64``);
    - ``cpu_devices``: ``"auto"`` asks for one CPU device per core (on CPU, XLA runs the
      batched loops faster as several host devices sharded with ``shard_map`` than as one
      device using its own threads), an int asks for that many, None leaves JAX's default. A
      count the user chose (``XLA_FLAGS``'s ``--xla_force_host_platform_device_count``,
      ``JAX_NUM_CPU_DEVICES``, ``jax_num_cpu_devices``) is kept, and once JAX has run the
      count cannot change: then it is left as it is;
    - ``compile_cache``: True keeps JAX's persistent compilation cache in
      ``$ETVERIFY_COMPILE_CACHE_DIR`` or ``~/.cache/etverify/jax-compilation``
      (``$XDG_CACHE_HOME`` is honoured; ``ETVERIFY_COMPILE_CACHE=0`` turns it off), a string
      names the folder; a folder chosen for JAX itself (``JAX_COMPILATION_CACHE_DIR``) is kept.
    """
    require_x64()
    done: dict = {"x64": True, "cpu_devices": None, "compile_cache": None}
    if cpu_devices is not None and not _device_count_chosen_by_user():
        count = _cores() if cpu_devices == "auto" else int(cpu_devices)
        try:
            jax.config.update("jax_num_cpu_devices", count)
            done["cpu_devices"] = count
        except RuntimeError:  # JAX has already run: its backends keep their devices
            pass
    if compile_cache:
        done["compile_cache"] = _use_compile_cache(
            None if compile_cache is True else str(compile_cache))
    return done


def _use_compile_cache(path: str | None) -> str | None:
    if os.environ.get("ETVERIFY_COMPILE_CACHE", "1") == "0":
        return None
    if jax.config.jax_compilation_cache_dir:
        return jax.config.jax_compilation_cache_dir
    path = path or os.environ.get("ETVERIFY_COMPILE_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"),
        "etverify", "jax-compilation")
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", _MIN_COMPILE_SECONDS)
    if jax.config.jax_compilation_cache_max_size in (-1, None):
        try:  # JAX bounds the folder (least recently used out) only with filelock
            import filelock  # noqa: F401

            jax.config.update("jax_compilation_cache_max_size", CACHE_MAX_BYTES)
        except ImportError:  # an optional package of JAX's, not ours
            pass
    from jax.experimental.compilation_cache import compilation_cache

    compilation_cache.reset_cache()  # read the settings again if JAX compiled before
    return path
