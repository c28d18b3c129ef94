"""Value numbering of a jaxpr's scalar elements: which elements compute the same real value.

Every element of every variable gets an integer key. Two elements with the same key are, as
functions of the jaxpr's inputs over the reals, the same function (the keys are built from
the operations, not from float values, so equal keys never rest on a coincidence):

- an input element is ``("in", argument, flat index)``, a literal or constant element its
  value; structural primitives (``slice``, ``squeeze``, ``reshape``, ``concatenate``,
  ``broadcast_in_dim``, ``transpose``, ``pad`` ...) move keys without making new ones, so
  ``(xt + xd)[0]`` and ``[xt; xd][0] + [xt; xd][2]`` get one key;
- an element-wise primitive's element is the primitive of its operands' keys (operands of
  ``add``, ``mul``, ``max``, ``min`` sorted: the operations commute over the reals);
- sums (``add``, ``sub`` as the sum with a negation, ``reduce_sum``, the contraction of
  ``dot_general``) are flattened and sorted: ``u . v`` and ``sum(u * v)`` get one key;
- a few identities exact over the reals: ``1 x = x``, ``x x = x^2``, ``sqrt(s)^2 = s`` for
  ``s`` a sum of squares (never negative, so ``sqrt`` is defined);
- anything else (loops, conditionals, gathers with traced indices, large arrays) gets fresh
  keys, equal to no other: it loses sharing, never soundness.

:mod:`etverify.bounds._affine_shared` uses the keys to give the affine forms of one value one
remainder symbol wherever it is computed, so that ``x1^3`` computed by a plant and again by a
controller that cancels it cancel in affine arithmetic.
"""

from __future__ import annotations

import math

import numpy as np
from jax.extend import core as jcore

# element-wise primitives whose result is a function of the operands' elements
ELEMENTWISE = frozenset({
    "add", "add_any", "sub", "mul", "div", "neg", "integer_pow", "square", "sqrt", "rsqrt",
    "cbrt", "pow", "exp", "exp2", "log", "log1p", "expm1", "sin", "cos", "tan", "asin", "acos",
    "atan", "atan2", "sinh", "cosh", "tanh", "asinh", "acosh", "atanh", "logistic", "erf",
    "erfc", "abs", "sign", "max", "min", "floor", "ceil", "round", "select_n", "clamp", "eq",
    "ne", "lt", "le", "gt", "ge", "and", "or", "not", "is_finite", "convert_element_type",
    "nextafter", "rem"})
# ... whose affine rule leaves a remainder worth a symbol of its own (the others are exact
# up to rounding, or move keys)
NONLINEAR = frozenset(ELEMENTWISE - {"add", "add_any", "sub", "neg", "select_n", "eq", "ne",
                                     "lt", "le", "gt", "ge", "and", "or", "not", "is_finite",
                                     "convert_element_type", "floor", "ceil", "round",
                                     "sign"}) | {"dot_general"}
_COMMUTATIVE = frozenset({"mul", "max", "min", "and", "or", "eq", "ne"})
STRUCTURAL = frozenset({"slice", "squeeze", "reshape", "expand_dims", "broadcast_in_dim",
                        "transpose", "concatenate", "rev", "copy", "copy_p", "pad", "split",
                        "stack"})
_IGNORED_PARAMS = frozenset({"sharding", "out_sharding", "accuracy", "weak_type"})
MAX_ELEMENTS = 4096  # larger outputs get fresh keys (the numbering is Python work per element)


class Numbering:
    """The keys of one jaxpr's elements. ``walk`` is deterministic: walking the same jaxpr
    again (after :meth:`restart`) gives the same keys, fresh ones included."""

    def __init__(self):
        self._ids: dict = {}
        self._nodes: list = []
        self._fresh = 0

    def restart(self) -> None:
        self._fresh = 0

    def node(self, key: int) -> tuple:
        return ("fresh",) if key < 0 else self._nodes[key]

    def intern(self, node: tuple) -> int:
        got = self._ids.get(node)
        if got is None:
            got = len(self._nodes)
            self._ids[node] = got
            self._nodes.append(node)
        return got

    def fresh(self, shape) -> np.ndarray:
        """Keys equal to no other (negative: interned keys are >= 0)."""
        size = int(np.prod(shape, dtype=np.int64)) if len(shape) else 1
        out = -1 - np.arange(self._fresh, self._fresh + size, dtype=np.int64)
        self._fresh += size
        return out.reshape(shape)

    # -- leaves

    def inputs(self, index: int, shape) -> np.ndarray:
        size = int(np.prod(shape, dtype=np.int64)) if len(shape) else 1
        return np.array([self.intern(("in", index, j)) for j in range(size)],
                        np.int64).reshape(shape)

    def value(self, x, shape) -> np.ndarray:
        """Keys of a literal or constant (by value); fresh where the value is not concrete."""
        try:
            arr = np.asarray(x)
        except Exception:  # a tracer captured as a constant: no value to number by
            return self.fresh(shape)
        if arr.size > MAX_ELEMENTS or arr.dtype == object:
            return self.fresh(arr.shape)
        flat = arr.reshape(-1)
        return np.array([self.intern(("lit", arr.dtype.str, flat[j].item()))
                         for j in range(flat.size)], np.int64).reshape(arr.shape)

    # -- nodes with identities

    def _sum(self, terms) -> int:
        flat = []
        for t in terms:
            node = self.node(t)
            if node[0] == "sum":
                flat.extend(node[1])
            else:
                flat.append(t)
        if len(flat) == 1:
            return flat[0]
        return self.intern(("sum", tuple(sorted(flat))))

    def nonlinear(self, key: int) -> bool:
        """Whether the affine rule of ``key``'s operation leaves a remainder beyond rounding:
        a :data:`NONLINEAR` operation, not a product with a constant; a sum is when one of
        its own terms is (a contraction's products are not equations of their own)."""
        node = self.node(key)
        if node[0] == "sum":
            return any(self._nonlinear_op(t) for t in node[1])
        return self._nonlinear_op(key)

    def _nonlinear_op(self, key: int) -> bool:
        node = self.node(key)
        if node[0] != "op" or node[1] not in NONLINEAR:
            return False
        if node[1] == "mul":
            return not any(self.node(k)[0] == "lit" for k in node[3:])
        return True

    def _is_lit(self, key: int, value: float) -> bool:
        node = self.node(key)
        return node[0] == "lit" and node[2] == value

    def _nonnegative_sum(self, key: int) -> bool:
        node = self.node(key)
        terms = node[1] if node[0] == "sum" else (key,)
        return all(self.node(t)[:3] == ("op", "integer_pow", 2) for t in terms)

    def _op(self, name: str, params: tuple, keys: tuple) -> int:
        if name in ("add", "add_any"):
            return self._sum(keys)
        if name == "sub":
            return self._sum((keys[0], self._op("neg", (), (keys[1],))))
        if name == "neg":
            node = self.node(keys[0])
            if node[:2] == ("op", "neg"):
                return node[3]
        if name == "mul":
            a, b = keys
            if self._is_lit(a, 1.0):
                return b
            if self._is_lit(b, 1.0):
                return a
            if a == b:
                return self.intern(("op", "integer_pow", 2, a))
        if name == "square":
            return self.intern(("op", "integer_pow", 2, keys[0]))
        if name == "integer_pow":
            y = dict(params)["y"]
            if y == 1:
                return keys[0]
            node = self.node(keys[0])
            if y == 2 and node[:2] == ("op", "sqrt") and self._nonnegative_sum(node[3]):
                return node[3]
            return self.intern(("op", "integer_pow", y, keys[0]))
        if name in _COMMUTATIVE:
            keys = tuple(sorted(keys))
        return self.intern(("op", name, params) + tuple(keys))

    # -- equations

    def equation(self, eqn, in_keys: list) -> list:
        """The keys of ``eqn``'s outputs from its operands' (not for call-like equations)."""
        name = eqn.primitive.name
        shapes = [tuple(v.aval.shape) for v in eqn.outvars]
        try:
            if all(math.prod(s) <= MAX_ELEMENTS for s in shapes):
                got = self._equation(eqn, name, in_keys, shapes)
                if got is not None:
                    return got
        except (ValueError, TypeError, KeyError, IndexError, AttributeError):
            pass  # parameters this numbering does not follow: fresh keys
        return [self.fresh(s) for s in shapes]

    def _equation(self, eqn, name: str, in_keys: list, shapes: list):
        params = eqn.params
        if name in ELEMENTWISE:
            if name == "convert_element_type" and \
                    np.dtype(params["new_dtype"]) == np.dtype(eqn.invars[0].aval.dtype):
                return [np.broadcast_to(in_keys[0], shapes[0]).copy()]
            p = tuple(sorted((k, repr(v)) for k, v in params.items()
                             if k not in _IGNORED_PARAMS and v is not None))
            if name == "integer_pow":
                p = (("y", int(params["y"])),)
            ops = np.broadcast_arrays(*in_keys)
            flat = [o.reshape(-1) for o in ops]
            out = np.array([self._op(name, p, tuple(int(f[j]) for f in flat))
                            for j in range(flat[0].size)], np.int64)
            return [out.reshape(shapes[0])]
        if name in STRUCTURAL:
            return self._structural(name, params, in_keys, shapes)
        if name == "reduce_sum":
            x = in_keys[0]
            axes = tuple(int(a) for a in params["axes"])
            keep = [d for d in range(x.ndim) if d not in axes]
            moved = np.transpose(x, keep + list(axes)).reshape(shapes[0] + (-1,))
            rows = moved.reshape(-1, moved.shape[-1])
            out = np.array([self._sum(tuple(int(t) for t in row)) for row in rows], np.int64)
            return [out.reshape(shapes[0])]
        if name == "dot_general":
            return [self._dot(params, in_keys[0], in_keys[1], shapes[0])]
        return None

    def _structural(self, name: str, params: dict, in_keys: list, shapes: list):
        x = in_keys[0]
        if name == "slice":
            strides = params.get("strides") or (1,) * x.ndim
            idx = tuple(slice(int(a), int(b), int(s)) for a, b, s in
                        zip(params["start_indices"], params["limit_indices"], strides))
            return [x[idx].reshape(shapes[0])]
        if name in ("squeeze", "expand_dims", "copy", "copy_p"):
            return [x.reshape(shapes[0])]
        if name == "reshape":
            if params.get("dimensions") is not None:
                return None
            return [x.reshape(shapes[0])]
        if name == "broadcast_in_dim":
            dims = tuple(int(d) for d in params["broadcast_dimensions"])
            shape = tuple(int(s) for s in params["shape"])
            expanded = np.expand_dims(x, [d for d in range(len(shape)) if d not in dims]) \
                if x.ndim < len(shape) else x
            return [np.broadcast_to(expanded, shape).copy()]
        if name == "transpose":
            return [np.transpose(x, tuple(int(p) for p in params["permutation"]))]
        if name == "concatenate":
            return [np.concatenate(in_keys, axis=int(params["dimension"]))]
        if name == "stack":
            return [np.stack(in_keys, axis=int(params["axis"]))]
        if name == "rev":
            return [np.flip(x, tuple(int(d) for d in params["dimensions"]))]
        if name == "pad":
            config = params["padding_config"]
            if any(int(lo) < 0 or int(hi) < 0 or int(mid) != 0 for lo, hi, mid in config):
                return None
            fill = int(np.asarray(in_keys[1]).reshape(-1)[0])
            return [np.pad(x, [(int(lo), int(hi)) for lo, hi, _ in config],
                           constant_values=fill)]
        if name == "split":
            axis = int(params["axis"])
            cuts = np.cumsum([int(s) for s in params["sizes"]])[:-1]
            return list(np.split(x, cuts, axis=axis))
        return None

    def _dot(self, params: dict, x: np.ndarray, y: np.ndarray, shape):
        (lc, rc), (lb, rb) = params["dimension_numbers"]
        lc, rc, lb, rb = ([int(d) for d in a] for a in (lc, rc, lb, rb))
        lfree = [d for d in range(x.ndim) if d not in lc and d not in lb]
        rfree = [d for d in range(y.ndim) if d not in rc and d not in rb]
        xa = np.transpose(x, lb + lfree + lc)
        ya = np.transpose(y, rb + rfree + rc)
        nb = len(lb)
        bshape = xa.shape[:nb]
        xf = xa.reshape((int(np.prod(bshape, dtype=np.int64)),
                         int(np.prod(xa.shape[nb:nb + len(lfree)], dtype=np.int64)), -1))
        yf = ya.reshape((xf.shape[0], int(np.prod(ya.shape[nb:nb + len(rfree)],
                                                  dtype=np.int64)), -1))
        out = np.empty((xf.shape[0], xf.shape[1], yf.shape[1]), np.int64)
        for b in range(xf.shape[0]):
            for i in range(xf.shape[1]):
                for j in range(yf.shape[1]):
                    out[b, i, j] = self._sum(tuple(
                        self._op("mul", (), (int(u), int(v)))
                        for u, v in zip(xf[b, i], yf[b, j])))
        return out.reshape(shape)


def read_keys(numbering: Numbering, kenv: dict, v) -> np.ndarray:
    """The keys of a jaxpr variable or literal."""
    if isinstance(v, jcore.Literal):
        return numbering.value(v.val, tuple(np.shape(v.val)))
    return kenv[v]
