"""The shapes of a problem's functions, checked once by abstract evaluation (``jax.eval_shape``).

A problem file can be wrong in ways its dataclass cannot see: a controller that returns a
scalar where the plant has two inputs (broadcast silently into both), a claimed ``L(R)`` of the
wrong length, a plant that returns ``n - 1`` derivatives, a Python ``if`` on an array value.
Each surfaced later as a traceback from deep inside the engine or the bound module, or not at
all. Here every function is traced once on abstract float64 arguments of the documented
shapes (nothing is computed) and a mismatch is an :class:`~etverify.errors.InputError` naming
the field, the shapes expected and what came back, or the user's line that failed.
"""

from __future__ import annotations

import math
import traceback
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from etverify._cache import kernel
from etverify._config import require_x64
from etverify.errors import InputError

_OWN_DIRS = (Path(jax.__file__).resolve().parent, Path(__file__).resolve().parents[1])
_TRACE_ERRORS = (jax.errors.TracerBoolConversionError, jax.errors.ConcretizationTypeError,
                 jax.errors.TracerIntegerConversionError, jax.errors.TracerArrayConversionError)


def _arg(*shape):
    return jax.ShapeDtypeStruct(shape, jnp.float64)


def _where(exc: BaseException) -> str:
    """``file:line`` of the innermost frame outside JAX and etverify (the user's code)."""
    frames = [f for f in traceback.extract_tb(exc.__traceback__)
              if not any(Path(f.filename).resolve().is_relative_to(d) for d in _OWN_DIRS)]
    return f"{frames[-1].filename}:{frames[-1].lineno}: " if frames else ""


def _abstract(field: str, signature: str, fn, *args):
    """``jax.eval_shape(fn, *args)``, or an InputError naming ``field`` and the failure."""
    try:
        return jax.eval_shape(fn, *args)
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - any failure inside the user's function
        lines = str(exc).strip().splitlines()
        got = f"{_where(exc)}{type(exc).__name__}: {lines[0] if lines else ''}"
        if isinstance(exc, _TRACE_ERRORS):
            raise InputError(field, f"a JAX-traceable function {signature} (no Python if, "
                             "while, float() or int() on array values: use jnp.where)",
                             got) from None
        raise InputError(field, f"a function {signature}", got) from None


def _one_array(field: str, signature: str, out, shape: tuple):
    """``out`` must be one floating array of ``shape`` (a scalar: ``()``)."""
    leaves = jax.tree.leaves(out)
    got = [f"{tuple(v.shape)} {v.dtype}" for v in leaves]
    if len(leaves) != 1 or tuple(leaves[0].shape) != shape or not jnp.issubdtype(
            leaves[0].dtype, jnp.floating):
        raise InputError(field, f"a function {signature} (a float array of that shape)",
                         got[0] if len(got) == 1 else got)


def _check(problem) -> bool:
    n, m, q = problem.n, problem.m, problem.q
    dxi = 2 * n + q
    for name, value, least in (("n", n, 1), ("m", m, 1), ("q", q, 0)):
        if not (isinstance(value, (int, np.integer)) and value >= least):
            raise InputError(name, f"an integer >= {least}", value)

    def expect(field, signature, shape, fn, *args):
        _one_array(field, signature, _abstract(field, signature, fn, *args), shape)

    expect("plant", f"f(x: ({n},), u: ({m},)) -> ({n},)", (n,), problem.plant, _arg(n), _arg(m))
    signature = f"gamma(xi: (2n + q = {dxi},)) -> u: ({m},)"
    u = _abstract("controller", signature, problem.controller, _arg(dxi))
    _check_input_count(problem, u, signature)
    _one_array("controller", signature, u, (m,))
    expect("lipschitz", f"L(R: ()) -> (2n + q = {dxi},)", (dxi,),
           problem.lipschitz, _arg())
    lyap = problem.lyapunov
    expect("lyapunov.V", f"V(xt: ({n},)) -> ()", (), lyap.V, _arg(n))
    for part in ("alpha1", "alpha2", "alpha3", "beta", "alpha1_inv", "alpha2_inv"):
        expect(f"lyapunov.{part}", f"{part}(s: ()) -> ()", (), getattr(lyap, part), _arg())
    for ref_name, ref in problem.references.items():
        field = f"references[{ref_name!r}]"
        w_lo, w_hi = (np.asarray(b, np.float64) for b in ref.exo_bounds)
        if w_lo.ndim != 1 or w_hi.shape != w_lo.shape or np.any(w_lo > w_hi):
            raise InputError(f"{field}.exo_bounds", "a box (lo, hi) of the exosystem state w",
                             (w_lo.tolist(), w_hi.tolist()))
        nw = w_lo.shape[0]
        expect(f"{field}.dynamics", f"f_r(xd: ({n},), v: ({q},)) -> ({n},)", (n,),
               ref.dynamics, _arg(n), _arg(q))
        expect(f"{field}.exo_dynamics", f"s(w: ({nw},)) -> ({nw},) (w as in exo_bounds)",
               (nw,), ref.exo_dynamics, _arg(nw))
        expect(f"{field}.exo_output", f"v(w: ({nw},), mode: ()) -> ({q},)", (q,),
               ref.exo_output, _arg(nw), _arg())
        signature = f"initial(phase: ()) -> (xd0: ({n},), w0: ({nw},), mode0: ())"
        out = _abstract(f"{field}.initial", signature, ref.initial, _arg())
        if not (isinstance(out, (tuple, list)) and len(out) == 3):
            raise InputError(f"{field}.initial", f"a function {signature}",
                             type(out).__name__)
        for part, shape in zip(out, ((n,), (nw,), ())):
            _one_array(f"{field}.initial", signature, part, shape)
        for part in ("switch", "next_mode"):
            fn = getattr(ref, part)
            if fn is not None:
                expect(f"{field}.{part}", f"{part}(w: ({nw},), mode: ()) -> ()", (), fn,
                       _arg(nw), _arg())
    return True


def _check_input_count(problem, u, signature: str) -> None:
    """A controller returning ``k != m`` inputs to a plant that also takes ``k`` (it traced
    with ``m`` too, say by indexing ``u[0]``) may as well be a wrong ``m``: say so."""
    leaves = jax.tree.leaves(u)
    if len(leaves) != 1 or leaves[0].ndim != 1 or leaves[0].shape[0] in (0, problem.m):
        return
    k = int(leaves[0].shape[0])
    try:
        out = jax.eval_shape(problem.plant, _arg(problem.n), _arg(k))
    except Exception:  # noqa: BLE001 - the plant does not take k inputs: the controller is wrong
        return
    if tuple(getattr(out, "shape", ())) == (problem.n,):
        inputs = f"{k} input" + ("s" if k != 1 else "")
        raise InputError("controller", f"a function {signature}, or m = {k} if the design has "
                         f"{inputs} (the plant also takes u: ({k},))",
                         f"({k},) {leaves[0].dtype}")


def check_problem_functions(problem) -> None:
    """Raise :class:`InputError` where a function of ``problem`` does not trace to the
    documented shapes (docs/own-problem.md, section 1); checked once per problem object."""
    require_x64()
    kernel("checked_shapes", problem, build=lambda: _check(problem))


def _first_outside(values: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """``(sample, component)`` of the first value outside ``[lo, hi]`` beyond a pad of
    ``1e-9 (1 + |value|)`` (the float evaluation's rounding), or not finite; or None."""
    pad = 1e-9 * (1.0 + np.abs(values))
    bad = ~np.isfinite(values) | (values < lo - pad) | (values > hi + pad)
    if not np.any(bad):
        return None
    i, j = np.argwhere(bad)[0]
    return int(i), int(j)


def check_reference_box(problem, reference, t_lo: float, t_hi: float,
                        max_samples: int = 1 << 15) -> None:
    """Raise :class:`InputError` if the reference leaves its box (A3) at a sampled time.

    ``Reference.bounds`` (``[xd; v]``) and ``exo_bounds`` (``w``) are claims the bound module
    and ``certify`` build on (the rate bound, the cells' enclosures are intersected with
    them): a box that the reference leaves makes their results unsound without a sign. The
    states ``initial(t)`` at times ``t`` in ``[t_lo, t_hi]`` (every 10 ms, or a quarter of
    the dwell time, at most ``max_samples`` times) must lie in the boxes: a sample outside
    is a counterexample to the claim, named with its time. Sampling cannot prove the claim;
    checked once per reference and time range."""
    require_x64()
    t_lo, t_hi = float(t_lo), float(t_hi)

    def build():
        spacing = min(1e-2, 0.25 * float(reference.dwell_time))
        count = int(min(max_samples, max(2, np.ceil((t_hi - t_lo) / spacing) + 1)))
        t = np.linspace(t_lo, t_hi, count)

        def states(theta):
            xd, w, mode = reference.initial(theta)
            return jnp.concatenate([xd, reference.exo_output(w, mode)]), w, mode

        xv, w, mode = (np.asarray(a) for a in jax.jit(jax.vmap(states))(t))
        name = next((k for k, v in problem.references.items() if v is reference),
                    reference.name)
        if reference.has_jumps:
            _check_jumps(reference, f"references[{name!r}]", t, w, mode)
        for values, box, field, label in (
                (xv, reference.bounds, "bounds", "[xd; v]"),
                (w, reference.exo_bounds, "exo_bounds", "w")):
            lo, hi = (np.asarray(b, np.float64) for b in box)
            hit = _first_outside(values, lo, hi)
            if hit is not None:
                i, j = hit
                raise InputError(
                    f"references[{name!r}].{field}",
                    f"a box holding {label} at every reference time (A3; sampled in "
                    f"[{t_lo:g}, {t_hi:g}])",
                    f"{label}[{j}] = {values[i, j]:.9g} at t = {t[i]:.9g}, outside "
                    f"[{lo[j]:.9g}, {hi[j]:.9g}]")
        # in its box, but does initial() follow the reference's own dynamics?
        _check_flow(reference, problem.n, f"references[{name!r}]", t_lo, t_hi)
        return True

    kernel("reference_box_checked", reference, problem.n, t_lo, t_hi, build=build)


def check_finite_at_reference(problem, reference, t_lo: float, t_hi: float,
                              samples: int = 64) -> None:
    """Raise :class:`InputError` if the controller or the plant is NaN or infinite at the
    reference's own states (``xt = 0``, ``[xd; v]`` at ``samples`` times in
    ``[t_lo, t_hi]``): the closed loop runs there, and every bound and certificate would
    only spend its budget on non-finite values before saying so. Checked once per reference
    and time range."""
    require_x64()
    t_lo, t_hi = float(t_lo), float(t_hi)
    n = problem.n

    def build():
        t = np.linspace(t_lo, t_hi, samples)

        def values(theta):
            xd, w, mode = reference.initial(theta)
            v = reference.exo_output(w, mode)
            xi = jnp.concatenate([jnp.zeros(n), xd, v])
            u = problem.controller(xi)
            return u, problem.plant(xd, u)

        u, f = (np.asarray(a) for a in jax.jit(jax.vmap(values))(jnp.asarray(t)))
        for name, vals in (("controller", u), ("plant", f)):
            bad = ~np.isfinite(vals.reshape(len(t), -1))
            if np.any(bad):
                i = int(np.nonzero(np.any(bad, axis=1))[0][0])
                raise InputError(
                    name, "finite values at the reference's own states (xt = 0)",
                    f"{vals.reshape(len(t), -1)[i].tolist()} at t = {t[i]:.6g}: the "
                    "problem's functions are NaN or infinite there")
        return True

    kernel("finite_at_reference", reference, problem.controller, problem.plant, t_lo, t_hi,
           build=build)


def _check_flow(reference, n: int, field: str, t_lo: float, t_hi: float,
                samples: int = 64, steps: int = 256) -> None:
    """``initial(t)`` is the reference's state at reference time ``t``: the engine starts
    from ``initial(phase)`` and integrates ``dynamics`` and ``exo_dynamics``, while certify and
    the bound module enclose the reference over a cell of times from ``initial`` at its ends,
    so the two must agree. At ``samples`` times ``t`` in ``[t_lo, t_hi - D]``, RK4 with
    ``steps`` and ``2 steps`` steps over ``D = min(0.5, t_hi - t_lo, T_v / 2)`` from
    ``initial(t)`` (with jumps, the mode read from ``initial`` at each step's end) is compared
    with ``initial(t + D)``: ``w`` always, ``xd`` where the mode does not change in the window (a
    jump of ``v`` inside a step is not resolved). A difference above ``1e-6 (1 + |value|)``
    plus ten times the two integrations' difference (their error estimate) refutes it."""
    delta = min(0.5, t_hi - t_lo, 0.5 * float(reference.dwell_time))
    if not delta > 0:
        return

    jumps = reference.has_jumps

    def build():
        # the engine's own RK4 step (lazily: the engine imports the problem layer)
        from etverify.engine import rk4_step

        def flow(phase, delta, count):
            h = delta / count

            def step(k, carry):
                y, changed, mode, mode0 = carry
                y = rk4_step(lambda z: jnp.concatenate([
                    reference.dynamics(z[:n], reference.exo_output(z[n:], mode)),
                    reference.exo_dynamics(z[n:])]), y, h)
                # the mode (only an input with jumps has more than one) read once per step, at
                # its end: initial() may be costly (a user's may integrate), and xd is not
                # compared over a window in which it changes
                if jumps:
                    mode = reference.initial(phase + (k + 1) * h)[2]
                return y, changed | (mode != mode0), mode, mode0

            xd0, w0, mode0 = reference.initial(phase)
            y, changed, _, _ = jax.lax.fori_loop(
                0, count, step, (jnp.concatenate([xd0, w0]), jnp.asarray(False), mode0, mode0))
            return (y[:n], y[n:]), changed

        def both(phase, delta):
            coarse, _ = flow(phase, delta, steps)
            fine, changed = flow(phase, delta, 2 * steps)
            xd1, w1, _ = reference.initial(phase + delta)
            return coarse, fine, (xd1, w1), changed

        return jax.jit(jax.vmap(both, in_axes=(0, None)))

    run = kernel("reference_flow", reference, n, steps, build=build)
    t = np.linspace(t_lo, t_hi - delta, samples)
    coarse, fine, target, changed = jax.tree.map(np.asarray, run(t, delta))
    changed = np.asarray(changed, bool)
    for part, label in ((0, "xd"), (1, "w")):
        got, want = fine[part], target[part]
        tol = 1e-6 * (1.0 + np.abs(want)) + 10.0 * np.abs(coarse[part] - fine[part])
        bad = ~(np.abs(got - want) <= tol)
        if part == 0:
            bad &= ~changed[:, None]
        if np.any(bad):
            i, j = np.argwhere(bad)[0]
            raise InputError(
                f"{field}.initial",
                "initial(t) the reference's state at time t, as dynamics and exo_dynamics "
                f"move it (sampled: integrated over {delta:.3g} s from initial(t) for t in "
                f"[{t_lo:g}, {t_hi - delta:g}])",
                f"{label}[{j}] = {got[i, j]:.9g} integrated from t = {t[i]:.9g} to "
                f"{t[i] + delta:.9g}, but initial({t[i] + delta:.9g}) gives {want[i, j]:.9g}")


def _check_jumps(reference, field: str, t: np.ndarray, w: np.ndarray, mode: np.ndarray):
    """(A5)'s claims against the sampled modes: each switch seen between two samples changes
    ``v`` by at most ``jump_size`` in every component (``exo_output`` at the later sample's
    ``w`` with the two modes: ``w`` is continuous), and two switches are no closer than
    ``dwell_time`` (their sample intervals, ``t[a] .. t[b + 1]``, bound the gap from above).
    ``certify`` adds ``J_v`` to ``|e_v|`` per jump and counts ``floor(T / T_v) + 1`` jumps
    in a window of length ``T``: smaller claims would make its bound unsound."""
    switches = np.nonzero(mode[1:] != mode[:-1])[0]
    if not switches.size:
        return
    out = jax.jit(jax.vmap(reference.exo_output))
    k = switches + 1
    after = np.asarray(out(jnp.asarray(w[k]), jnp.asarray(mode[k])))
    before = np.asarray(out(jnp.asarray(w[k]), jnp.asarray(mode[switches])))
    jump = np.abs(after - before).max(axis=1)
    claim = float(reference.jump_size)
    worst = int(np.argmax(jump))
    if not jump[worst] <= claim * (1 + 1e-9) + 1e-12:
        raise InputError(
            f"{field}.jump_size",
            f"at least every jump of v (J_v of (A5), each component; sampled in "
            f"[{t[0]:g}, {t[-1]:g}])",
            f"{claim:g}, but v jumps by {jump[worst]:.9g} at t in "
            f"[{t[switches[worst]]:.9g}, {t[k[worst]]:.9g}]")
    if switches.size > 1:
        gap_upper = t[switches[1:] + 1] - t[switches[:-1]]
        i = int(np.argmin(gap_upper))
        if gap_upper[i] < float(reference.dwell_time) * (1 - 1e-9):
            raise InputError(
                f"{field}.dwell_time",
                f"at most the time between two jumps of v (T_v of (A5); sampled in "
                f"[{t[0]:g}, {t[-1]:g}])",
                f"{float(reference.dwell_time):g}, but v jumps at t in "
                f"[{t[switches[i]]:.9g}, {t[switches[i] + 1]:.9g}] and in "
                f"[{t[switches[i + 1]]:.9g}, {t[switches[i + 1] + 1]:.9g}]")


def _power_of_two_above(R: float) -> float:
    """``R`` rounded up to a power of two (the sampled checks' radius: the claims are global,
    so a wider range checks more, and many nearby radii share one sample and its cache)."""
    R = float(R)
    return 2.0 ** math.ceil(math.log2(R)) if R > 0 and math.isfinite(R) else R


def _tracking_error_sample(rng, n: int, lo: float, hi: float, samples: int):
    """Unit directions and norms of sampled tracking errors: ``samples`` uniform directions
    with norms log-uniform in ``[lo, hi]``, then the axes (both signs) and the diagonal at
    ``hi``."""
    norms = np.exp(rng.uniform(np.log(lo), np.log(hi), samples))
    dirs = rng.standard_normal((samples, n))
    extra = np.concatenate([np.eye(n), -np.eye(n), np.ones((1, n)) / np.sqrt(n)])
    dirs = np.concatenate([dirs / np.linalg.norm(dirs, axis=1, keepdims=True), extra])
    return dirs, np.concatenate([norms, np.full(len(extra), hi)])


def check_lyapunov_sandwich(problem, R_max: float, samples: int = 4096) -> None:
    """Raise :class:`InputError` where the Lyapunov data contradict themselves at a sampled
    tracking error: ``alpha1(||xt||) <= V(xt) <= alpha2(||xt||)`` (A1) fails,
    ``alpha1_inv``, ``alpha2_inv`` do not invert ``alpha1``, ``alpha2`` (to 1e-6 relative), or
    an alpha is not class K at the sampled norms (:func:`_check_class_k`).
    ``bounds`` and ``certify`` build on them (the box of ``S(R)`` from ``mu(R)``, the ball
    ``alpha1^{-1}(V_bar)`` that certify's cover of the event states fills): an ``alpha1``
    above ``V`` shrinks that ball below the states it must hold. The norms are log-uniform in
    ``[r / 100, R_max]``, the directions uniform, plus the axes and the diagonal at ``R_max``
    (fixed seed). Sampling can only refute the data. ``R_max`` is rounded up to a power of two
    (the alphas are global claims, so a wider range checks more) and the evaluation is jitted
    once per problem: ``bounds`` asks at a dozen radii, which then cost a few ms each."""
    require_x64()
    R_max = _power_of_two_above(R_max)

    def build():
        n = problem.n
        rng = np.random.default_rng(0)
        lo = max(float(problem.r) * 1e-2, 1e-300)
        hi = max(R_max, lo)
        dirs, norms = _tracking_error_sample(rng, n, lo, hi, samples)
        xt = dirs * norms[:, None]
        s_, V, a1, a2, a3, i1, i2 = (np.asarray(v, np.float64)
                                     for v in _lyapunov_values(problem)(xt))
        slack = 1e-9 * (np.abs(V) + 1e-300)
        for field, bad, text in (
                ("alpha1", ~(a1 <= V + slack), "alpha1(||xt||) = {a1:.9g} > V(xt) = {V:.9g}"),
                ("alpha2", ~(V <= a2 + slack), "V(xt) = {V:.9g} > alpha2(||xt||) = {a2:.9g}"),
                ("alpha1_inv", ~(np.abs(i1 - s_) <= 1e-6 * s_),
                 "alpha1_inv(alpha1(s)) = {i1:.9g}, s = {s:.9g}"),
                ("alpha2_inv", ~(np.abs(i2 - s_) <= 1e-6 * s_),
                 "alpha2_inv(alpha2(s)) = {i2:.9g}, s = {s:.9g}")):
            if np.any(bad):
                k = int(np.argmax(bad))
                got = text.format(a1=a1[k], a2=a2[k], V=V[k], i1=i1[k], i2=i2[k], s=s_[k])
                raise InputError(
                    f"lyapunov.{field}",
                    "Lyapunov data with alpha1(||xt||) <= V(xt) <= alpha2(||xt||) and "
                    f"alpha1_inv, alpha2_inv their inverses (A1; sampled for ||xt|| in "
                    f"[{lo:.3g}, {hi:.3g}])",
                    f"{got} at xt = [{', '.join(f'{v:.6g}' for v in xt[k])}]")
        _check_class_k(s_, {"alpha1": a1, "alpha2": a2, "alpha3": a3}, lo, hi)
        return True

    kernel("lyapunov_sandwich_checked", problem, R_max, build=build)


def _check_class_k(s: np.ndarray, values: dict, lo: float, hi: float) -> None:
    """The alphas are class K (A1): ``> 0`` for ``s > 0`` and non-decreasing, at the sampled
    norms (sorted; a drop beyond ``1e-9`` relative, the evaluation's rounding, refutes it).
    ``alpha3 <= 0`` would make the trigger's threshold ``<= 0`` (it fires at once) and a
    decreasing ``alpha1`` would make ``alpha1^{-1}(V_bar)`` miss states of the sublevel set."""
    order = np.argsort(s, kind="stable")
    s = s[order]
    for field, a in values.items():
        a = a[order]
        bad = np.flatnonzero(~(a > 0) & (s > 0))
        if bad.size:
            k = int(bad[0])
            raise InputError(f"lyapunov.{field}",
                             f"a class-K function, > 0 for s > 0 (A1; sampled for s in "
                             f"[{lo:.3g}, {hi:.3g}])", f"{field}({s[k]:.9g}) = {a[k]:.9g}")
        drop = np.flatnonzero(a[1:] < a[:-1] * (1 - 1e-9))
        if drop.size:
            k = int(drop[0])
            raise InputError(f"lyapunov.{field}",
                             f"a class-K function, non-decreasing (A1; sampled for s in "
                             f"[{lo:.3g}, {hi:.3g}])",
                             f"{field}({s[k + 1]:.9g}) = {a[k + 1]:.9g} < "
                             f"{field}({s[k]:.9g}) = {a[k]:.9g}")


def check_beta(problem, reference, R_max: float, samples: int = 4096) -> None:
    """Raise :class:`InputError` where ``beta`` is below what the trigger's derivation needs at
    a sampled state (eqn:beta as used, docs/theory.md section 2).

    The decrease between events rests on ``|dV/dxt . Df| <= beta(||xt||) ||Df||`` for the
    changes ``Df = f(x, gamma(xi')) - f(x, gamma(xi))`` that holding the control makes
    (``L(R)`` bounds ``||Df||``, eqn:lip_gamma). ``beta(s) >= max ||dV/dxt||`` (the paper's
    eqn:beta) implies it; a plant affine in ``u`` needs only the part of ``dV/dxt`` along the
    input directions (the spring's ``2 ||P B|| s``). Two kinds of samples, at tracking errors
    with norms log-uniform in ``[r, R_max]`` (random directions, the axes and the diagonal)
    and reference states uniform in the reference's box:

    - the infinitesimal changes ``Df = (df/du) w``: the sup over ``w`` of
      ``|dV/dxt . Df| / ||Df||`` is the norm of ``dV/dxt`` projected on the range of
      ``df/du`` (from its singular vectors, directions whose singular value is below
      ``1e-10`` of the largest dropped, which can only lower it);
    - finite changes: ``xi' = xi + e``, ``e`` random at scales ``1e-3 .. 1`` of the box
      (the reference part kept in the box), where ``||Df||`` is above ``1e-5`` of ``||f||``
      (below that the difference is mostly rounding).

    The 64 worst tracking-error directions are then searched around (three rounds of 64
    perturbations, shrinking). A ratio above ``1 + 1e-7`` is a counterexample; sampling cannot
    prove the claim. ``R_max`` is rounded up to a power of two; once per problem, reference
    and radius."""
    require_x64()
    R_max = _power_of_two_above(R_max)

    def build():
        n, q = problem.n, problem.q
        rng = np.random.default_rng(1)
        lo = max(float(problem.r), 1e-300)
        hi = max(R_max, lo)
        ref_lo, ref_hi = (np.asarray(b, np.float64) for b in reference.bounds)
        span = np.concatenate([np.full(n, 2.0 * hi), ref_hi - ref_lo])

        def draw(dirs, norms, ref=None):
            k = len(norms)
            xt = dirs / np.linalg.norm(dirs, axis=1, keepdims=True) * norms[:, None]
            if ref is None:
                ref = ref_lo + rng.uniform(size=(k, n + q)) * (ref_hi - ref_lo)
            xi = np.concatenate([xt, ref], axis=1)
            # the event state xi' = xi + e, in S(R): ||xt'|| <= R_max, [xd'; v'] in the box
            scale = np.exp(rng.uniform(np.log(1e-3), 0.0, (k, 1)))
            moved = xi + rng.standard_normal((k, 2 * n + q)) * scale * span
            size = np.linalg.norm(moved[:, :n], axis=1, keepdims=True)
            moved[:, :n] *= np.minimum(1.0, hi / np.maximum(size, 1e-300))
            moved[:, n:] = np.clip(moved[:, n:], ref_lo, ref_hi)
            return xi, moved

        ratios = _beta_ratios(problem)

        def evaluate(xi, moved):
            return np.stack([np.asarray(v, np.float64)
                             for v in ratios(xi, moved)])

        xi, moved = draw(*_tracking_error_sample(rng, n, lo, hi, samples))
        ratio, need = evaluate(xi, moved)
        per = samples // 64
        for width in (0.1, 0.01, 0.001):  # local search around the worst directions
            best = np.argsort(ratio)[-64:]
            base = np.repeat(xi[best], per, axis=0)
            s_ = np.linalg.norm(base[:, :n], axis=1)
            step = base[:, :n] + width * s_[:, None] * rng.standard_normal((len(base), n))
            xi2, moved2 = draw(step, s_, base[:, n:])
            ratio2, need2 = evaluate(xi2, moved2)
            xi, moved, ratio, need = (np.concatenate([a, b]) for a, b in
                                      ((xi, xi2), (moved, moved2), (ratio, ratio2),
                                       (need, need2)))
        if np.max(ratio) > 1.0 + 1e-7:
            k = int(np.argmax(ratio))
            s = float(np.linalg.norm(xi[k, :n]))
            with jax.ensure_compile_time_eval():
                b = float(problem.lyapunov.beta(jnp.float64(s)))
            raise InputError(
                "lyapunov.beta",
                "beta(||xt||) >= |dV/dxt . Df| / ||Df|| for the changes Df = f(x, u') - "
                "f(x, u) of the plant's rate with the control (eqn:beta; ||dV/dxt|| always "
                f"suffices; sampled for ||xt|| in [{lo:.3g}, {hi:.3g}])",
                f"beta({s:.6g}) = {b:.9g}, but |dV/dxt . Df| / ||Df|| = {need[k]:.9g} at xt = "
                f"[{', '.join(f'{v:.6g}' for v in xi[k, :n])}], [xd; v] = "
                f"[{', '.join(f'{v:.6g}' for v in xi[k, n:])}]")
        return True

    kernel("beta_checked", problem, reference, R_max, build=build)


def _beta_ratios(problem):
    """Jitted ``(xi, xi') (batch, 2n+q) -> (ratio, need)`` per sample: ``need`` the larger of
    the infinitesimal and the finite ``|dV/dxt . Df| / ||Df||`` (see :func:`check_beta`),
    ``ratio = need / beta(||xt||)``; built once per problem."""
    n = problem.n
    lyap = problem.lyapunov
    grad_V = jax.grad(lyap.V)
    d_plant_du = jax.jacfwd(problem.plant, argnums=1)

    def ratio(xi, moved):
        xt = xi[:n]
        x = xt + xi[n:2 * n]
        s = jnp.sqrt(jnp.sum(xt * xt))
        a = grad_V(xt)
        u = problem.controller(xi)
        G = jnp.reshape(d_plant_du(x, u), (n, -1))
        U, sv, _ = jnp.linalg.svd(G, full_matrices=False)
        keep = sv > 1e-10 * jnp.max(sv)
        along = jnp.sqrt(jnp.sum(jnp.where(keep, U.T @ a, 0.0) ** 2))
        f0 = problem.plant(x, u)
        df = problem.plant(x, problem.controller(moved)) - f0
        size = jnp.sqrt(jnp.sum(df * df))
        resolved = size > 1e-5 * (jnp.sqrt(jnp.sum(f0 * f0)) + size) + 1e-300
        finite = jnp.where(resolved, jnp.abs(jnp.dot(a, df)) / jnp.where(resolved, size, 1.0),
                           0.0)
        b = lyap.beta(s)
        need = jnp.fmax(along, finite)  # a NaN finite change leaves the infinitesimal one
        # a NaN from the plant's own Jacobian or rate is not beta's fault: not counted; no
        # input direction at all (need 0) is nothing to bound; beta <= 0, inf or NaN where
        # there is something to bound is a contradiction (an infinite ratio)
        over = jnp.where(jnp.isfinite(b) & (b > 0), need / jnp.where(b > 0, b, 1.0), jnp.inf)
        counted = jnp.isfinite(need) & (need > 0)
        return jnp.where(counted, over, 0.0), jnp.where(counted, need, 0.0)

    return kernel("beta_ratios", problem,
                  build=lambda: jax.jit(jax.vmap(ratio)))


def _lyapunov_values(problem):
    """Jitted ``xt (batch, n) -> (||xt||, V, alpha1, alpha2, alpha3, alpha1_inv(alpha1),
    alpha2_inv(alpha2))``, built once per problem (every sample has the same shape)."""
    lyap = problem.lyapunov

    def values(x):
        s = jnp.sqrt(jnp.sum(x * x))
        a1, a2 = lyap.alpha1(s), lyap.alpha2(s)
        return (s, lyap.V(x), a1, a2, lyap.alpha3(s), lyap.alpha1_inv(a1),
                lyap.alpha2_inv(a2))

    return kernel("lyapunov_values", problem, build=lambda: jax.jit(jax.vmap(values)))


def check_claim_values(problem) -> None:
    """Raise :class:`InputError` unless the claimed ``L(R)`` is finite and ``>= 0`` at
    ``R = r`` (eqn:lip_gamma: a negative component would make the trigger's weighted error
    negative, so that it never fires). Evaluated, so called where JAX runs anyway (the
    engine), not at load; once per problem object."""
    def build():
        with jax.ensure_compile_time_eval():
            L = np.asarray(problem.lipschitz(jnp.float64(problem.r)), np.float64)
        if not (np.all(np.isfinite(L)) and np.all(L >= 0)):
            raise InputError("lipschitz", "finite values >= 0 (eqn:lip_gamma)",
                             f"L(r = {problem.r:g}) = {L.tolist()}")
        return True

    kernel("checked_claim", problem, build=build)
