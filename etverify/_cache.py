"""One cache of compiled kernels, kept with the objects they were built for.

A kernel (a jitted function, a table computed once) is stored on its *owner*, the problem,
reference or function it was traced from, so it is freed with the owner: no module-level
dictionary holds problems alive. Other objects the kernel depends on are part of its key by
identity and held by the entry, so that their ids stay unique while it lives; plain values
(ints, strings, floats, tuples of them, NamedTuple configs) are part of the key by value.
:func:`clear_caches` drops every kernel and JAX's own in-memory caches.
"""

from __future__ import annotations

import inspect
import weakref
from collections.abc import Callable
from typing import Any

_STORE = "_etverify_kernels"
_OWNERS: weakref.WeakSet = weakref.WeakSet()  # owners that carry a store, for clear_caches
_VALUE_TYPES = (int, float, str, bool, bytes, type(None))


def _key(x, held: list):
    """``x`` as part of a key: plain values as they are, tuples (NamedTuple configs included)
    item by item, any other object by identity (appended to ``held``)."""
    if isinstance(x, _VALUE_TYPES):
        return x
    if isinstance(x, tuple):
        return (type(x).__name__,) + tuple(_key(item, held) for item in x)
    held.append(x)
    return ("id", id(x))


def _owner_and_key(kind: str, owner: Any, depends: tuple, held: list):
    """Where a kernel is stored and its key (objects the key names by identity go to
    ``held``)."""
    if inspect.ismethod(owner):  # its __dict__ is its function's, shared by every instance
        owner, depends = owner.__self__, (owner.__func__,) + depends
    return owner, (kind,) + tuple(_key(d, held) for d in depends)


def kernel(kind: str, owner: Any, *depends: Any, build: Callable[[], Any]):
    """The kernel ``kind`` of ``owner`` for the objects or values ``depends``, made by
    ``build()`` the first time it is asked for."""
    held: list = []
    owner, key = _owner_and_key(kind, owner, depends, held)
    store = getattr(owner, "__dict__", None)
    if not isinstance(store, dict):  # no instance dict (a builtin, slots, a class): not cached
        return build()
    store = store.setdefault(_STORE, {})
    if not store:
        _OWNERS.add(owner)
    entry = store.get(key)
    if entry is None:
        entry = store[key] = (tuple(held), build())
    return entry[1]


def forget(kind: str, owner: Any, *depends: Any) -> None:
    """Drop the kernel ``kind`` of ``owner`` for ``depends`` (as :func:`kernel` keys it), so
    that its compiled code and traces can be freed; the next request builds it again."""
    owner, key = _owner_and_key(kind, owner, depends, [])
    store = getattr(owner, "__dict__", None)
    if isinstance(store, dict):
        store.get(_STORE, {}).pop(key, None)


def _problem_depends(problem: Any, depends: tuple) -> tuple:
    return (problem.plant, problem.lyapunov, problem.n, problem.q) + tuple(depends)


def problem_kernel(kind: str, problem: Any, *depends: Any, build: Callable[[], Any]):
    """A kernel of the functions a problem's kernels trace (plant, controller, Lyapunov data),
    not of the problem object, so that a copy with another claimed ``L``, ``sigma`` or ``r``
    (``problem.replace(...)``) reuses it; owned by the controller."""
    return kernel(kind, problem.controller, *_problem_depends(problem, depends), build=build)


def forget_problem_kernel(kind: str, problem: Any, *depends: Any) -> None:
    """:func:`forget` for a :func:`problem_kernel`."""
    forget(kind, problem.controller, *_problem_depends(problem, depends))


def clear_caches() -> None:
    """Drop every compiled kernel etverify keeps, and JAX's in-memory compilation caches."""
    import jax

    for owner in list(_OWNERS):
        vars(owner).pop(_STORE, None)
    _OWNERS.clear()
    jax.clear_caches()
