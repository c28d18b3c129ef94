"""The perturbation of a run as the command line and the sweep's TOML give it
(docs/perturbation.md): ``--disturbance SPEC``, ``--noise SPEC``, ``--delay SECONDS`` or a
``[perturbation]`` table with the same keys, validated against the problem into a
:class:`~etverify.loop.Perturbation`.

A SPEC is one of (numbers ``A`` are one per component, or one for all):

- ``zero``;
- ``constant:A``: the value ``A``;
- ``sine:A:OMEGA[:PHASE]``: ``A sin(OMEGA t + PHASE)`` (``A >= 0``; rad/s, rad);
- ``random:B:DWELL[:SEED]``: piecewise constant on ``[k DWELL, (k + 1) DWELL)``, each piece
  uniform in ``[-B, B]`` (``B >= 0``, ``DWELL > 0``), seeded: trajectory ``j`` of a batch uses
  ``SEED + j`` (default seed 0);
- ``pieces:DWELL:V0;V1;...``: piecewise constant with the given values (each ``V`` one number
  per component; the last is held): a falsifying witness's signal;
- ``function:NAME[:B]``: ``NAME(t)``, a JAX-traceable function of ``t`` defined in the problem
  file (``--problem file.py:...``; for a built-in problem, its module), or
  ``function:FILE.py:NAME[:B]``; it must return ``dim`` numbers. ``B``: its bound (checked
  on 1025 times of the horizon; default: the largest value seen there).
"""

from __future__ import annotations

import importlib
import importlib.util
import math
from pathlib import Path

import numpy as np

from etverify.errors import InputError
from etverify.loop import Perturbation, Signal

_FUNCTION_SAMPLES = 1025


def _numbers(text: str, dim: int, field: str, what: str, nonneg: bool) -> tuple:
    try:
        vals = [float(v) for v in text.split(",") if v.strip() != ""]
    except ValueError:
        raise InputError(field, f"{what}: 1 or {dim} comma-separated numbers", text) from None
    if len(vals) == 1:
        vals = vals * dim
    if len(vals) != dim or not all(math.isfinite(v) for v in vals):
        raise InputError(field, f"{what}: 1 or {dim} finite numbers", text)
    if nonneg and any(v < 0 for v in vals):
        raise InputError(field, f"{what} >= 0", text)
    return tuple(vals)


def _positive(text: str, field: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise InputError(field, f"{what}: a number > 0", text) from None
    if not (math.isfinite(value) and value > 0):
        raise InputError(field, f"{what}: a finite number > 0", text)
    return value


def _finite(text: str, field: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise InputError(field, f"{what}: a number", text) from None
    if not math.isfinite(value):
        raise InputError(field, f"{what}: a finite number", text)
    return value


def parse_signal(text, dim: int, field: str, horizon: float, problem_spec: str = "spring"
                 ) -> Signal | None:
    """The :class:`~etverify.loop.Signal` of a SPEC (module doc) with ``dim`` components, or
    None for ``None``/``"zero"``. Raises :class:`InputError` naming ``field``."""
    if text is None:
        return None
    if not isinstance(text, str) or not text.strip():
        raise InputError(field, "a signal: zero, constant:A, sine:A:OMEGA[:PHASE], "
                         "random:B:DWELL[:SEED], pieces:DWELL:V0;V1;... or function:NAME[:B]",
                         text)
    kind, _, rest = text.strip().partition(":")
    parts = rest.split(":") if rest else []
    usage = {"zero": "zero", "constant": "constant:A", "sine": "sine:A:OMEGA[:PHASE]",
             "random": "random:B:DWELL[:SEED]", "pieces": "pieces:DWELL:V0;V1;...",
             "function": "function:NAME[:B] or function:FILE.py:NAME[:B]"}
    if kind not in usage:
        raise InputError(field, f"a signal kind from {tuple(usage)}", text)
    if kind == "zero":
        if parts:
            raise InputError(field, "zero (no parameters)", text)
        return None
    if kind == "constant":
        if len(parts) != 1:
            raise InputError(field, usage[kind], text)
        return Signal("constant", _numbers(parts[0], dim, field, "the value A", False))
    if kind == "sine":
        if len(parts) not in (2, 3):
            raise InputError(field, usage[kind], text)
        return Signal("sine", _numbers(parts[0], dim, field, "the amplitude A", True),
                      omega=_finite(parts[1], field, "OMEGA"),
                      phase=_finite(parts[2], field, "PHASE") if len(parts) == 3 else 0.0)
    if kind == "random":
        if len(parts) not in (2, 3):
            raise InputError(field, usage[kind], text)
        seed = 0
        if len(parts) == 3:
            try:
                seed = int(parts[2])
            except ValueError:
                raise InputError(field, "SEED: an integer >= 0", text) from None
            if seed < 0:
                raise InputError(field, "SEED: an integer >= 0", text)
        return Signal("random", _numbers(parts[0], dim, field, "the bound B", True),
                      dwell=_positive(parts[1], field, "DWELL"), seed=seed % 2 ** 32)
    if kind == "pieces":
        if len(parts) != 2:
            raise InputError(field, usage[kind], text)
        dwell = _positive(parts[0], field, "DWELL")
        rows = tuple(_numbers(row, dim, field, "each piece's value", False)
                     for row in parts[1].split(";") if row.strip())
        if not rows:
            raise InputError(field, "pieces: at least one value", text)
        return Signal("pieces", tuple(float(v) for v in np.max(np.abs(rows), axis=0)),
                      dwell=dwell, values=rows)
    return _function_signal(parts, dim, field, horizon, problem_spec, text)


def _function_signal(parts, dim, field, horizon, problem_spec, text) -> Signal:
    """``function:NAME[:B]`` / ``function:FILE.py:NAME[:B]``: look the function up, check its
    shape and bound on a grid of the horizon."""
    import jax
    import jax.numpy as jnp

    if parts and parts[0].endswith(".py"):
        if len(parts) < 2:
            raise InputError(field, "function:FILE.py:NAME[:B]", text)
        module, name, bound_text = _file_module(parts[0], field), parts[1], parts[2:]
    else:
        if not parts:
            raise InputError(field, "function:NAME[:B]", text)
        module, name, bound_text = _problem_module(problem_spec, field), parts[0], parts[1:]
    if len(bound_text) > 1:
        raise InputError(field, "function:NAME[:B]", text)
    fn = getattr(module, name, None)
    if not callable(fn):
        raise InputError(field, f"a function named {name!r} in {module.__name__}", text)
    times = jnp.linspace(0.0, float(horizon), _FUNCTION_SAMPLES)
    try:
        values = np.asarray(jax.jit(jax.vmap(lambda t: jnp.asarray(fn(t), jnp.float64)))(times))
    except Exception as exc:  # the user's function failed: one line
        raise InputError(field, f"a JAX-traceable function of t ({type(exc).__name__}: "
                         f"{exc})", name) from None
    if values.shape not in ((_FUNCTION_SAMPLES, dim),) and not (
            dim == 1 and values.shape == (_FUNCTION_SAMPLES,)):
        raise InputError(field, f"a function of t returning {dim} numbers", values.shape[1:])
    if not np.all(np.isfinite(values)):
        raise InputError(field, "a function with finite values over the horizon", name)
    seen = np.max(np.abs(values.reshape(_FUNCTION_SAMPLES, dim)), axis=0)
    if bound_text:
        bound = _numbers(bound_text[0], dim, field, "the bound B", True)
        if np.any(seen > np.asarray(bound)):
            raise InputError(field, f"a function within its bound {bound_text[0]} (it reaches "
                             f"{np.max(seen):.6g})", name)
    else:
        bound = tuple(float(v) for v in seen)
    return Signal("function", bound, function=fn)


def _file_module(path_text: str, field: str):
    path = Path(path_text)
    if not path.is_file():
        raise InputError(field, "an existing FILE.py", path_text)
    name = f"etverify_user_problem_{abs(hash(path.resolve()))}"
    import sys

    if name in sys.modules:  # the problem loader's import of the same file
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except Exception as exc:
        raise InputError(field, f"a Python file that imports cleanly ({type(exc).__name__}: "
                         f"{exc})", path_text) from None
    sys.modules[name] = module
    return module


def _problem_module(problem_spec: str, field: str):
    if ":" in problem_spec and problem_spec.rsplit(":", 1)[0].endswith(".py"):
        return _file_module(problem_spec.rsplit(":", 1)[0], field)
    return importlib.import_module(f"etverify.problem.{problem_spec}")


def parse_delay(value, field: str, horizon: float) -> float:
    """``Delta`` in ``[0, horizon)`` (0 or None: no delay)."""
    if value is None:
        return 0.0
    try:
        delay = float(value)
    except (TypeError, ValueError):
        raise InputError(field, "a number of seconds in [0, horizon)", value) from None
    if isinstance(value, bool) or not math.isfinite(delay) or delay < 0:
        raise InputError(field, "a number of seconds >= 0", value)
    if delay >= horizon:
        raise InputError(field, f"a delay smaller than the horizon {horizon:g} s", value)
    return delay


def perturbation_of(problem, disturbance=None, noise=None, delay=None, *, horizon: float,
                    problem_spec: str = "spring", names=None) -> Perturbation | None:
    """The validated :class:`~etverify.loop.Perturbation` (None when nothing is perturbed).
    ``names`` maps ``disturbance``, ``noise``, ``delay`` to the fields an error names
    (default: the flags)."""
    names = {"disturbance": "disturbance", "noise": "noise", "delay": "delay",
             **(names or {})}
    pert = Perturbation(
        parse_signal(disturbance, problem.w_dim, names["disturbance"], horizon, problem_spec),
        parse_signal(noise, problem.n, names["noise"], horizon, problem_spec),
        parse_delay(delay, names["delay"], horizon))
    return pert if pert.active else None


DEFAULT_PIECES = 8


def search_space_of(problem, disturbance=None, noise=None, delay=None, *, horizon: float,
                    pieces: int = DEFAULT_PIECES, problem_spec: str = "spring"
                    ) -> Perturbation | None:
    """The perturbation ``falsify`` searches over (docs/falsify.md, "Under a perturbation"):
    a ``random:B[:DWELL[:SEED]]`` SPEC is a bound, ``|w_j| <= B_j``, and becomes a ``table``
    signal of ``pieces`` values on the grid ``k DWELL`` (default ``DWELL = horizon /
    pieces``; the last piece held; the seed is not used); a delay ``D`` is searched in
    ``[0, D]``; other SPECs are fixed signals, the same for every candidate. None when
    nothing is perturbed."""
    if isinstance(pieces, bool) or not isinstance(pieces, int) or pieces < 1:
        raise InputError("pieces", "an integer K >= 1", pieces)

    def bound(text, dim, field):
        if isinstance(text, str) and text.strip().partition(":")[0] == "random":
            parts = text.strip().split(":")[1:]
            if len(parts) == 1:  # random:B, the dwell from the number of pieces
                text = f"random:{parts[0]}:{float(horizon) / pieces!r}"
            sig = parse_signal(text, dim, field, horizon, problem_spec)
            return Signal("table", sig.amplitude, dwell=sig.dwell,
                          values=((0.0,) * dim,) * pieces)
        return parse_signal(text, dim, field, horizon, problem_spec)

    pert = Perturbation(bound(disturbance, problem.w_dim, "disturbance"),
                        bound(noise, problem.n, "noise"), parse_delay(delay, "delay", horizon))
    pert = pert._replace(lane_delay=pert.delay > 0.0)
    return pert if pert.active else None


def add_search_arguments(parser) -> None:
    """``--pieces K`` and ``--realizations``: ``falsify``'s search over the signals."""
    parser.add_argument(
        "--pieces", type=int, default=DEFAULT_PIECES, metavar="K",
        help="with --disturbance/--noise random:B[:DWELL] (a bound |w_j| <= B_j): search the "
        f"values of K pieces of length DWELL (default K = {DEFAULT_PIECES}, DWELL = horizon / "
        "K; the last piece held), an integer >= 1; with --delay D the delay is searched in "
        "[0, D]; the witness's replay names them as pieces:DWELL:V0;V1;... and --delay")
    parser.add_argument(
        "--realizations", action="store_true",
        help="instead of searching the pieces, give every candidate its own realization of "
        "the random signals (candidate j seeded SEED + j) and the fixed --delay")


def add_perturbation_arguments(parser) -> None:
    """``--disturbance``, ``--noise``, ``--delay`` (docs/perturbation.md)."""
    parser.add_argument(
        "--disturbance", default=None, metavar="SPEC",
        help="disturbance w on the plant (x' = f(x, u) + E w, the problem's channel; spring: a "
        "force on x2): zero, constant:A, sine:A:OMEGA[:PHASE], random:B:DWELL[:SEED] (piecewise "
        "constant, uniform in [-B, B], trajectory j seeded SEED + j), pieces:DWELL:V0;V1;... or "
        "function:NAME[:B] (NAME(t) in the problem file); numbers: one per component or one "
        "for all (docs/perturbation.md)")
    parser.add_argument(
        "--noise", default=None, metavar="SPEC",
        help="measurement noise n on the plant state: the trigger and the controller see "
        "x + n (same SPEC forms as --disturbance, n components)")
    parser.add_argument(
        "--delay", default=None, metavar="SECONDS",
        help="transmission delay Delta in [0, horizon) between an event and the control "
        "update; the trigger waits while an update is in flight and is checked again when it "
        "lands (default 0)")


def perturbation_from_args(args, problem, horizon: float) -> Perturbation | None:
    """The :class:`~etverify.loop.Perturbation` of the flags of
    :func:`add_perturbation_arguments`."""
    return perturbation_of(problem, getattr(args, "disturbance", None),
                           getattr(args, "noise", None), getattr(args, "delay", None),
                           horizon=horizon, problem_spec=getattr(args, "problem", "spring"))
