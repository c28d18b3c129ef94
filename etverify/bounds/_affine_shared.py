"""Affine arithmetic where one value computed twice is one form, its remainder one symbol.

An affine form's non-linear remainder is an interval (its ``err``), so a value computed in
two places (the spring's plant computes ``x1^3`` and its controller computes it again to
cancel it) carries two independent remainders, and ``-x1^3 + x1^3`` encloses to ``[-2 err,
2 err]`` instead of 0. Here the jaxpr's elements are value-numbered first
(:mod:`etverify.bounds._numbering`): an element whose key was computed before takes the
earlier element's form, where the key is computed more than once and its operation leaves a
remainder (:meth:`Numbering.nonlinear <etverify.bounds._numbering.Numbering.nonlinear>`: a
non-linear primitive, or a sum with such a term); the first such element moves its
remainder ``err`` into a symbol of its own (one of ``MAX_SHARED`` extra columns of ``h``), so
that every use of the value shares it and the two cubes cancel exactly. A jaxpr with no
such key is evaluated as it is.

Soundness: the key says that the two elements are one real function of the inputs, so at
every point of the box they have one value ``x``. The stored form ``c + h . eps + delta``
holds ``x`` for some ``delta`` in ``[-err, err]`` (the rule's guarantee), a function of the
point; naming it ``err eps_s`` with a symbol ``eps_s`` of its own in ``[-1, 1]`` used by no
other value, every form built from it holds the exact result when ``eps_s = delta / err``,
as affine arithmetic asks of any symbol. Forms are replaced by the stored one, never
combined with it, so nothing else about them needs to agree.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax.extend import core as jcore

from etverify.bounds._affine import Affine
from etverify.bounds._affine_rules import AFFINE_RULES, _is_abstract, _no_affine_rule
from etverify.bounds._jaxpr import CALL_PRIMITIVES, bind_eqn, call_body
from etverify.bounds._numbering import STRUCTURAL, Numbering, read_keys

MAX_SHARED = 16  # extra symbols at most (each one a column of every form's h)


def _read(env: dict, v):
    return v.val if isinstance(v, jcore.Literal) else env[v]


def _walk(numbering: Numbering, jaxpr, consts, args, arg_keys, visit):
    """Walk ``jaxpr`` computing every element's keys and, with ``args`` given, its values by
    the affine rules (as :func:`etverify.bounds._affine_rules.eval_jaxpr_affine`). After each
    equation that computes new keys (not a structural move, not a call: their bodies are
    walked), ``visit(outvals, out_keys)`` may replace its results (``outvals`` None when
    keys only). Returns ``(outvals, out_keys)`` of the jaxpr."""
    kenv = dict(zip(jaxpr.constvars, [numbering.value(c, np.shape(c)) for c in consts]))
    kenv.update(zip(jaxpr.invars, arg_keys))
    env = None
    if args is not None:
        env = dict(zip(jaxpr.constvars, consts))
        env.update(zip(jaxpr.invars, args))
    for eqn in jaxpr.eqns:
        in_keys = [read_keys(numbering, kenv, v) for v in eqn.invars]
        name = eqn.primitive.name
        invals = None if env is None else [_read(env, v) for v in eqn.invars]
        abstract = invals is not None and any(_is_abstract(x) for x in invals)
        body = call_body(eqn) if name in CALL_PRIMITIVES else None
        outvals = None
        if body is not None:
            vals, out_keys = _walk(numbering, body[0], body[1], invals if abstract else None,
                                   in_keys, visit)
            if env is not None:
                outvals = vals if abstract else bind_eqn(eqn, invals)
                if not eqn.primitive.multiple_results:
                    outvals = outvals[0] if abstract else outvals
        else:
            out_keys = numbering.equation(eqn, in_keys)
            if env is not None:
                if not abstract:
                    outvals = bind_eqn(eqn, invals)
                elif name in AFFINE_RULES:
                    outvals = AFFINE_RULES[name](*invals, **eqn.params)
                else:
                    outvals = _no_affine_rule(eqn, invals)
            if name not in STRUCTURAL:
                multiple = eqn.primitive.multiple_results
                got = visit(None if outvals is None else
                            (list(outvals) if multiple else [outvals]), out_keys)
                if got is not None and env is not None:
                    outvals = got if multiple else got[0]
        kenv.update(zip(eqn.outvars, out_keys))
        if env is not None:
            if eqn.primitive.multiple_results:
                env.update(zip(eqn.outvars, outvals))
            else:
                env[eqn.outvars[0]] = outvals
    out_keys = [read_keys(numbering, kenv, v) for v in jaxpr.outvars]
    outs = None if env is None else [_read(env, v) for v in jaxpr.outvars]
    return outs, out_keys


class SharedPlan:
    """What the keys-only walk found for one jaxpr: ``symbols``, key -> column of its
    remainder symbol (counted from the box's own ``K``), for the keys that a non-linear
    operation computes more than once (at most ``MAX_SHARED``): the elements of those keys
    take one form. Only a shared remainder gains from one form: two forms of a linear value
    are alike up to rounding, so replacing them would only make the kernel larger."""

    def __init__(self, closed, box_shape):
        self.numbering = Numbering()
        self.closed = closed
        self.box_shape = tuple(box_shape)
        self.K0 = int(np.prod(self.box_shape)) if self.box_shape else 1
        counts: dict = {}

        def count(_outvals, out_keys):
            for keys in out_keys:
                for k in np.asarray(keys).reshape(-1).tolist():
                    counts[k] = counts.get(k, 0) + 1

        self._walk_keys(count)
        # by the key's own operation, not the equation's: sqrt(s)^2 is the sum s of squares
        shared = [k for k, n in counts.items()
                  if n >= 2 and k >= 0 and self.numbering.nonlinear(k)]
        self.symbols = {k: self.K0 + i for i, k in enumerate(shared[:MAX_SHARED])}
        self.K = self.K0 + len(self.symbols)

    def _arg_keys(self):
        return [self.numbering.inputs(0, self.box_shape)]

    def _walk_keys(self, visit):
        self.numbering.restart()
        return _walk(self.numbering, self.closed.jaxpr, self.closed.consts, None,
                     self._arg_keys(), visit)

    def evaluate(self, box_form: Affine) -> list:
        """The jaxpr's outputs on the input form ``box_form`` (``K0`` symbols), shared."""
        extra = self.K - self.K0
        if extra:
            pad = jnp.zeros(box_form.h.shape[:-1] + (extra,), box_form.h.dtype)
            box_form = Affine(box_form.c, jnp.concatenate([box_form.h, pad], -1),
                              box_form.err)
        stored: dict = {}
        symbols = self.symbols

        def share(outvals, out_keys):
            if outvals is None:
                return None
            return [_shared(v, keys, symbols, stored)
                    if isinstance(v, Affine) else v for v, keys in zip(outvals, out_keys)]

        self.numbering.restart()
        outs, _ = _walk(self.numbering, self.closed.jaxpr, self.closed.consts, [box_form],
                        self._arg_keys(), share)
        return outs


def _shared(form: Affine, keys, symbols, stored) -> Affine:
    """``form`` with each element whose key was stored replaced by the stored form, and each
    first element of a key in ``symbols`` stored (its remainder moved into its symbol
    first)."""
    flat = np.asarray(keys).reshape(-1).tolist()
    if not any(k in symbols for k in flat):
        return form
    shape, K = form.shape, form.K
    c = jnp.reshape(form.c, (-1,))
    h = jnp.reshape(form.h, (-1, K))
    e = jnp.reshape(form.err, (-1,))
    for i, k in enumerate(flat):
        if k not in symbols:
            continue
        if k in stored:
            sc, sh, se = stored[k]
            c, h, e = c.at[i].set(sc), h.at[i].set(sh), e.at[i].set(se)
            continue
        # no form has used this column yet: it was 0
        h = h.at[i, symbols[k]].set(e[i])
        e = e.at[i].set(0.0)
        stored[k] = (c[i], h[i], e[i])
    return Affine(jnp.reshape(c, shape), jnp.reshape(h, shape + (K,)), jnp.reshape(e, shape))
