"""Where a function may jump: the premise of every Jacobian bound.

The certified ``L(R)`` (eqn:lip_gamma) and the constants ``P1``, ``P2`` are suprema of a
Jacobian over a set, turned into bounds on differences by the mean value theorem along a
segment. That needs the function continuous along the segment: ``jnp.sign(xt1)`` in a
controller has Jacobian 0 everywhere it exists, while ``gamma`` changes by 1 across
``xt1 = 0`` for any ``|e|``, so no finite ``L`` holds and a Jacobian bound would certify one.

:func:`jump_sites` walks a function's jaxpr (nested calls, ``cond``, loops included) and
names every equation through which a float result can step as the chosen argument moves:
``sign``, ``floor``, ``ceil``, ``round``, ``rem`` of a dependent operand, and any float result
computed from a dependent comparison or integer (``jnp.where`` on a condition, a boolean
turned into a number, an index). Continuous primitives (``abs``, ``max``, ``min``, ``clamp``,
``sqrt``...) are not sites. The test is conservative: ``jnp.where(x > 0, x, 0)`` is
continuous but is a site (whether its branches meet on the switching set is not decided
here); guards that cannot switch on finite values (``x != x``, a comparison with an infinite
constant) are not.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.extend import core as jcore

from etverify.bounds._jaxpr import call_body, sub_jaxprs

_STEP_FUNCTIONS = frozenset({"sign", "floor", "ceil", "round", "rem", "nextafter"})
_COMPARISONS = frozenset({"lt", "gt", "le", "ge", "eq", "ne"})
MAX_SITES = 8


def _source(eqn) -> str:
    try:  # the innermost frame outside jax, "file.py:12 (fn)"
        from jax.extend import source_info_util

        return source_info_util.summarize(eqn.source_info)
    except Exception:  # noqa: BLE001 - the caller's place then
        return ""


def _is_float(v) -> bool:
    return jnp.issubdtype(v.aval.dtype, jnp.inexact)


def _constant_on_finite(eqn) -> bool:
    """``x != x``, ``x == x`` (NaN tests) and comparisons with an infinite literal: constant
    wherever the operands are finite."""
    a, b = eqn.invars[:2]
    if not isinstance(a, jcore.Literal) and a is b:
        return True
    for v in (a, b):
        if isinstance(v, jcore.Literal):
            try:
                val = float(v.val)
            except (TypeError, ValueError):
                continue
            if val in (float("inf"), float("-inf")):
                return True
    return False


def _walk(jaxpr, dep: list[bool], step: list[bool], sites: list[str], where: str = ""):
    """Forward data flow over ``jaxpr``: per variable, ``dep`` (depends on the argument) and
    ``step`` (a boolean or integer value that may switch as it moves); appends sites to
    ``sites`` and returns the outputs' ``(dep, step)``. ``where``: the calling equation's
    place, for equations inside a library function (whose own frames are jax's)."""
    D: dict = {}
    S: dict = {}
    for v in jaxpr.constvars:
        D[v], S[v] = False, False
    for v, d, s in zip(jaxpr.invars, dep, step):
        D[v], S[v] = d, s

    def rd(v):
        if isinstance(v, jcore.Literal):
            return False, False
        return D.get(v, False), S.get(v, False)

    for eqn in jaxpr.eqns:
        ins = [rd(v) for v in eqn.invars]
        d_in = [a for a, _ in ins]
        s_in = [b for _, b in ins]
        name = eqn.primitive.name
        at = _source(eqn) or where or "?"
        outs = None
        if name == "cond":
            if d_in[0] or s_in[0]:
                sites.append(f"cond on a switching index at {at}")
            res = [_walk(br, d_in[1:], s_in[1:], sites, at) for br, _ in sub_jaxprs(eqn)]
            outs = [(any(r[0][k] for r in res), any(r[1][k] for r in res))
                    for k in range(len(eqn.outvars))]
        elif name in ("while", "scan"):
            outs = _loop(eqn, d_in, s_in, sites, at)
        else:
            body = call_body(eqn)
            if body is not None:
                od, os_ = _walk(body[0], d_in, s_in, sites, at)
                outs = list(zip(od, os_))
            else:  # other sub-jaxprs (not a call's body): every input may matter
                for sub, _ in sub_jaxprs(eqn):
                    k = len(sub.invars)
                    _walk(sub, [any(d_in)] * k, [any(s_in)] * k, sites, at)
        if outs is None:
            d, s = any(d_in), any(s_in)
            float_out = any(_is_float(v) for v in eqn.outvars)
            if name in _STEP_FUNCTIONS and d:
                sites.append(f"{name} at {at}")
                s_out = False
            elif name in _COMPARISONS:
                s_out = s or (d and not _constant_on_finite(eqn))
            elif s and float_out:
                what = "jnp.where on a switching condition" if name == "select_n" else name
                sites.append(f"{what} at {at}")
                s_out = False
            else:
                # float -> integer (a truncation) switches; integers and booleans carry it
                s_out = s or (d and not float_out and name not in ("is_finite",))
            outs = [(d, s_out)] * len(eqn.outvars)
        for v, (d, s) in zip(eqn.outvars, outs):
            D[v], S[v] = d, s
    res = [rd(v) for v in jaxpr.outvars]
    return [a for a, _ in res], [b for _, b in res]


def _loop(eqn, d_in, s_in, sites, at):
    """``while`` / ``scan``: the carry's flags to a fixed point, then the body's sites once."""
    p = eqn.params
    if eqn.primitive.name == "while":
        body, cond = p["body_jaxpr"].jaxpr, p["cond_jaxpr"].jaxpr
        nb, nc = p["body_nconsts"], p["cond_nconsts"]
        consts_c = list(zip(d_in[:nc], s_in[:nc]))
        consts_b = list(zip(d_in[nc:nc + nb], s_in[nc:nc + nb]))
        carry = list(zip(d_in[nc + nb:], s_in[nc + nb:]))
        for _ in range(len(carry) + 1):
            args = consts_b + carry
            od, os_ = _walk(body, [a for a, _ in args], [b for _, b in args], [])
            new = [(a or c, b or e) for (a, b), c, e in zip(carry, od, os_)]
            if new == carry:
                break
            carry = new
        args = consts_b + carry
        _walk(body, [a for a, _ in args], [b for _, b in args], sites, at)
        args_c = consts_c + carry
        _, cs = _walk(cond, [a for a, _ in args_c], [b for _, b in args_c], sites, at)
        if cs[0]:
            sites.append(f"while loop ending on a switching condition at {at}")
        return carry
    body = p["jaxpr"].jaxpr
    nconst, ncarry = p["num_consts"], p["num_carry"]
    flags = list(zip(d_in, s_in))
    consts, carry, xs = flags[:nconst], flags[nconst:nconst + ncarry], flags[nconst + ncarry:]
    for _ in range(ncarry + 1):
        args = consts + carry + xs
        od, os_ = _walk(body, [a for a, _ in args], [b for _, b in args], [])
        new = [(a or c, b or e) for (a, b), c, e in zip(carry, od[:ncarry], os_[:ncarry])]
        if new == carry:
            break
        carry = new
    args = consts + carry + xs
    od, os_ = _walk(body, [a for a, _ in args], [b for _, b in args], sites, at)
    return carry + list(zip(od[ncarry:], os_[ncarry:]))


def jump_sites(fn, args, argnum: int) -> tuple[str, ...]:
    """The equations of ``fn(*args)`` through which a float output may jump as
    ``args[argnum]`` moves (module docstring), each as ``"what at file:line (function)"``;
    at most :data:`MAX_SITES`, in order, without repeats. ``()``: continuous in that
    argument wherever its primitives are."""
    closed = jax.make_jaxpr(fn)(*args)
    flat = [len(jax.tree.leaves(a)) for a in args]
    start = sum(flat[:argnum])
    n_in = len(closed.jaxpr.invars)
    dep = [start <= k < start + flat[argnum] for k in range(n_in)]
    sites: list[str] = []
    _walk(closed.jaxpr, dep, [False] * n_in, sites)
    unique = tuple(dict.fromkeys(sites))
    return unique[:MAX_SITES]
