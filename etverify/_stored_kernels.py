"""Compiled kernels kept on disk, so that a second run of a command neither traces, lowers nor
compiles the bound module's big interval kernels again.

JAX's persistent compilation cache saves XLA's compilation only: its key is the lowered
module, so every run still traces the interval interpreter over the problem's jaxprs (most of
what ``bounds`` waits for once the cache is warm). A kernel kept here is the serialized
executable itself, found by a key computed *before* tracing, from the content of what the
kernel is traced from:

- :func:`content_key` of the problem's functions (plant, controller, Lyapunov data: what a
  problem's kernels may trace, as :func:`etverify._cache.problem_kernel` states) and, where
  a kernel uses one, the reference's: each function's jaxpr, and the jaxprs of its forward
  and reverse derivatives (where a ``custom_jvp`` rule changes, they do), at the shapes the
  problem declares, with the values of their constants; arrays by value; plain numbers;
- the kernel's name and the types and tree of the call's arguments;
- the version of etverify's own code (a digest of its source files), of jax and jaxlib, the
  backend's platform and version, the compiler options, JAX's settings that change a trace
  (float64 among them) and ``XLA_FLAGS``.

Any change to one of them is another key, hence a fresh trace; a function that cannot be
traced at the declared shapes, or an object the key does not know how to read, gives no key:
that kernel is not kept. Kept only while the compilation cache is on (the command line; off
with ``ETVERIFY_COMPILE_CACHE=0``), in a folder inside it, bounded to ``MAX_BYTES`` (least
recently used out). A file that does not load, or loads and does not run, is dropped and
written again; an executable that JAX's persistent cache returned is not written (XLA:CPU
serializes such a copy without its object code).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import os
import pickle
import tempfile

import jax
import jax.numpy as jnp
import numpy as np

MAX_BYTES = 512 << 20  # the folder's bound; one kernel is some hundreds of KiB to a few MiB
_FORMAT = b"etverify-stored-kernel-1"


class _NoKey(Exception):
    """Something the key cannot be computed from (the kernel is then not kept)."""


@functools.cache
def code_version() -> str:
    """A digest of etverify's source files (their paths and contents)."""
    root = os.path.dirname(os.path.abspath(__file__))
    h = hashlib.sha256()
    for folder, dirs, files in os.walk(root):
        dirs.sort()
        for name in sorted(files):
            if name.endswith(".py"):
                path = os.path.join(folder, name)
                h.update(os.path.relpath(path, root).encode())
                with open(path, "rb") as f:
                    h.update(hashlib.sha256(f.read()).digest())
    return h.hexdigest()


def store_dir() -> str | None:
    """The folder of kept kernels, ``etverify-kernels`` inside the compilation cache's (JAX
    manages only the files at its top), or None while the compilation cache is off."""
    cache = jax.config.jax_compilation_cache_dir
    if not cache or os.environ.get("ETVERIFY_COMPILE_CACHE", "1") == "0":
        return None
    return os.path.join(cache, "etverify-kernels")


# --------------------------------------------------------------------------- content keys


def _update_array(h, x) -> None:
    a = np.asarray(x)
    if a.dtype == object:
        raise _NoKey("an object array")
    h.update(f"{a.dtype.str}{a.shape}".encode())
    h.update(np.ascontiguousarray(a).tobytes())


def _update_jaxpr(h, closed) -> None:
    h.update(str(closed.jaxpr).encode())
    for c in closed.consts:
        _update_array(h, c)


def _update_function(h, fn, shapes) -> None:
    """``fn``'s jaxpr at float64 arguments of ``shapes``, and those of its forward and
    reverse derivatives (where they exist: an output that is not a float has none)."""
    args = [jax.ShapeDtypeStruct(s, jnp.float64) for s in shapes]
    try:
        _update_jaxpr(h, jax.make_jaxpr(fn)(*args))
    except Exception as err:  # noqa: BLE001 - not traceable at these shapes: no key
        raise _NoKey(f"{fn!r} at {shapes}") from err
    for name, derivative in (
            ("jvp", lambda *a: jax.jvp(fn, a, a)),
            ("vjp", lambda *a: jax.vjp(fn, *a)[1](fn(*a)))):
        try:
            closed = jax.make_jaxpr(derivative)(*args)
        except Exception:  # noqa: BLE001 - no derivative (integer output ...): marked as such
            h.update(f"no {name}".encode())
        else:
            _update_jaxpr(h, closed)


def _lyapunov_shapes(lyap, n: int) -> dict:
    return {"V": [(n,)], **{f.name: [()] for f in dataclasses.fields(lyap) if f.name != "V"}}


def _update_fields(h, obj, shapes: dict, skip: frozenset = frozenset()) -> None:
    """Every field of the dataclass ``obj``: a function at its ``shapes``, a number, string
    or array (or a tuple of arrays) by value; anything else: no key."""
    h.update(type(obj).__qualname__.encode())
    for f in dataclasses.fields(obj):
        if f.name in skip:
            continue
        value = getattr(obj, f.name)
        h.update(f.name.encode())
        if value is None or isinstance(value, (bool, int, float, str)):
            h.update(repr(value).encode())
        elif callable(value):
            if f.name not in shapes:
                raise _NoKey(f"no shapes for {f.name}")
            _update_function(h, value, shapes[f.name])
        elif isinstance(value, (np.ndarray, jax.Array)):
            _update_array(h, value)
        elif isinstance(value, tuple) and all(isinstance(v, (np.ndarray, jax.Array, list))
                                               for v in value):
            for v in value:
                _update_array(h, v)
        else:
            raise _NoKey(f"field {f.name} of type {type(value).__name__}")


def _update_problem(h, problem) -> None:
    """What a problem's kernels may trace: plant, controller and Lyapunov data, with the
    dimensions (the claimed ``L``, ``sigma``, ``r``, the references and the disturbance
    channel are not part of it: kernels of a problem take none of them)."""
    n, m, q = int(problem.n), int(problem.m), int(problem.q)
    h.update(f"problem n={n} m={m} q={q}".encode())
    _update_function(h, problem.plant, [(n,), (m,)])
    _update_function(h, problem.controller, [(2 * n + q,)])
    _update_fields(h, problem.lyapunov, _lyapunov_shapes(problem.lyapunov, n))


def _update_whole_problem(h, problem) -> None:
    """Every field of the problem (the claimed ``L``, ``sigma``, ``r``, ``x0``, the
    disturbance channel ...) but its name, description and references, for kernels built
    from the problem object itself: :func:`problem_digest` (its plant, controller and
    Lyapunov data, traced once per problem's functions) and the other fields."""
    digest = problem_digest(problem)
    if digest is None:
        raise _NoKey("the problem's functions")
    h.update(digest.encode())
    n, m = int(problem.n), int(problem.m)
    shapes = {"lipschitz": [()], "disturbed_plant": [(n,), (m,), (int(problem.w_dim),)]}
    _update_fields(h, problem, shapes, skip=frozenset(
        {"name", "description", "references", "plant", "controller", "lyapunov"}))


def _update_reference(h, reference, n: int, q: int) -> None:
    nw = int(np.shape(reference.exo_bounds[0])[0])
    shapes = {"dynamics": [(n,), (q,)], "exo_dynamics": [(nw,)], "exo_output": [(nw,), ()],
              "initial": [()], "switch": [(nw,), ()], "next_mode": [(nw,), ()]}
    _update_fields(h, reference, shapes, skip=frozenset({"name", "description"}))


def _digest(update, *args) -> str | None:
    h = hashlib.sha256()
    try:
        update(h, *args)
    except _NoKey:
        return None
    return h.hexdigest()


def problem_digest(problem) -> str | None:
    """:func:`_update_problem`'s digest, computed once per problem's functions (the kernel
    cache's owner and key: a copy with another ``L``, ``sigma`` or ``r`` shares it)."""
    from etverify._cache import problem_kernel

    return problem_kernel("content digest", problem,
                          build=lambda: _digest(_update_problem, problem))


def whole_problem_digest(problem) -> str | None:
    """:func:`_update_whole_problem`'s digest, once per problem object."""
    from etverify._cache import kernel

    return kernel("whole content digest", problem,
                  build=lambda: _digest(_update_whole_problem, problem))


def reference_digest(reference, n: int, q: int) -> str | None:
    from etverify._cache import kernel

    return kernel("content digest", reference, int(n), int(q),
                  build=lambda: _digest(_update_reference, reference, int(n), int(q)))


def content_key(kind: str, problem=None, reference=None, *values,
                whole_problem: bool = False) -> str | None:
    """The key of kernel ``kind`` built from ``problem`` (its plant, controller, Lyapunov
    data; with ``whole_problem`` every field), ``reference`` (all of it) and plain
    ``values`` (numbers, strings, arrays), with the code and library versions; None where
    something in it cannot be read (the kernel is then not kept), and while the store is
    off (:func:`store_dir`): nothing would be kept, so nothing is traced for the key."""
    import jaxlib

    if store_dir() is None:
        return None

    h = hashlib.sha256()
    h.update(_FORMAT)
    h.update(f"{kind}|{whole_problem}|{code_version()}|{jax.__version__}|"
             f"{getattr(jaxlib, '__version__', '?')}|".encode())
    parts = []
    if problem is not None:
        parts.append(whole_problem_digest(problem) if whole_problem else
                     problem_digest(problem))
    if reference is not None:
        if problem is None:
            return None  # a reference's shapes need its problem's dimensions
        parts.append(reference_digest(reference, problem.n, problem.q))
    if any(p is None for p in parts):
        return None
    for p in parts:
        h.update(p.encode())
    try:
        for v in values:
            if v is None or isinstance(v, (bool, int, float, str)):
                h.update(repr(v).encode())
            elif isinstance(v, (np.ndarray, jax.Array)):
                _update_array(h, v)
            else:
                raise _NoKey(f"a value of type {type(v).__name__}")
    except _NoKey:
        return None
    return h.hexdigest()


# ---------------------------------------------------------------------- the stored files


# JAX's settings that change what a function traces or lowers to
_TRACE_SETTINGS = ("jax_enable_x64", "jax_default_matmul_precision", "jax_numpy_rank_promotion",
                   "jax_numpy_dtype_promotion", "jax_default_prng_impl",
                   "jax_enable_custom_prng", "jax_threefry_partitionable",
                   "jax_enable_checks", "jax_debug_nans", "jax_debug_infs",
                   "jax_use_simplified_jaxpr_constants")


def _settings() -> str:
    """The values of ``_TRACE_SETTINGS`` (float64, dtype promotion, matmul precision ...)
    and XLA's flags."""
    values = [f"{name}={getattr(jax.config, name, None)!r}" for name in _TRACE_SETTINGS]
    return "|".join(values) + "|" + os.environ.get("XLA_FLAGS", "")


def _file_key(key: str, signature, compiler_options: dict) -> str:
    device = jax.devices()[0]
    h = hashlib.sha256()
    h.update(key.encode())
    h.update(repr(signature).encode())
    h.update(repr(sorted(compiler_options.items())).encode())
    h.update(f"{device.client.platform}|{device.client.platform_version}|"
             f"{device.device_kind}|{_settings()}".encode())
    return h.hexdigest()


def _path(folder: str, key: str, signature, compiler_options: dict) -> str:
    return os.path.join(folder, _file_key(key, signature, compiler_options) + ".kernel")


def load(key: str, signature, compiler_options: dict):
    """The kept executable for ``key`` at ``signature``, or None (none kept, the store off,
    or a file that does not load)."""
    folder = store_dir()
    if folder is None:
        return None
    path = _path(folder, key, signature, compiler_options)
    try:
        with open(path, "rb") as f:
            head, payload, in_tree, out_tree = pickle.load(f)
        if head != _FORMAT:
            return None
        from jax.experimental.serialize_executable import deserialize_and_load

        compiled = deserialize_and_load(payload, in_tree, out_tree,
                                        execution_devices=jax.devices()[:1])
    except Exception:  # noqa: BLE001 - absent, truncated, from another version: not kept
        return None
    try:
        os.utime(path)  # recently used
    except OSError:
        pass
    return compiled


def discard(key: str, signature, compiler_options: dict) -> None:
    """Remove the kept file for ``key`` at ``signature`` (one that loaded but did not run)."""
    folder = store_dir()
    if folder is None:
        return
    try:
        os.unlink(_path(folder, key, signature, compiler_options))
    except OSError:
        pass


def save(key: str, signature, compiler_options: dict, compiled) -> bool:
    """Keep ``compiled`` for ``key`` at ``signature`` (written whole, then renamed into
    place); False where it was not kept (the store off, an executable that does not
    serialize, a folder that cannot be written)."""
    folder = store_dir()
    if folder is None:
        return False
    try:
        from jax.experimental.serialize_executable import serialize

        payload, in_tree, out_tree = serialize(compiled)
        data = pickle.dumps((_FORMAT, payload, in_tree, out_tree))
        os.makedirs(folder, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".part")
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            os.replace(tmp, _path(folder, key, signature, compiler_options))
        except BaseException:
            os.unlink(tmp)
            raise
    except Exception:  # noqa: BLE001 - not kept; the kernel runs all the same
        return False
    _bound_folder(folder)
    return True


def _bound_folder(folder: str) -> None:
    """Delete the least recently used kernels while the folder holds more than MAX_BYTES."""
    try:
        entries = [(e.stat().st_mtime, e.stat().st_size, e.path) for e in os.scandir(folder)
                   if e.name.endswith(".kernel")]
    except OSError:
        return
    total = sum(size for _, size, _ in entries)
    for _, size, path in sorted(entries):
        if total <= MAX_BYTES:
            break
        try:
            os.unlink(path)
            total -= size
        except OSError:
            pass
