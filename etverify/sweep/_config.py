"""A sweep's configuration: the TOML file, its validation and the sampled initial states.

:class:`SweepConfig` is read from TOML by :func:`load_config` (flags override the file),
checked by :func:`validate` and, against the problem it names, by :func:`resolve_problem`;
:func:`sample_initial_states` draws the batch of initial states and phases from the seed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from etverify.errors import InputError
from etverify.loop import L_POLICIES
from etverify.verdicts import jsonable

X0_SAMPLINGS = ("uniform", "grid", "list")
PHASE_SAMPLINGS = ("grid", "random")


# =================================================================================== config


@dataclass(frozen=True)
class SweepConfig:
    """A resolved sweep (see ``experiments/case1.toml`` for the TOML layout).

    **Arguments:**
    - ``problem``, ``reference`` (a TOML file without ``[problem] reference``: the problem's
      first, filled in once the problem is loaded); ``sigma``, ``r``, ``gain``: design
      overrides (None: the problem's own values).
    - ``n``: trajectories; ``seed``: the sampling seed.
    - ``x0_sampling``: ``"uniform"`` (iid in the box ``x0_lo..x0_hi``), ``"grid"`` (the tensor
      grid with ``k`` points per axis, ``k**n == N``, endpoints included) or ``"list"`` (rows
      cycle through ``x0_points``).
    - ``phase_sampling``: ``"grid"`` (``lo + (hi - lo) i / N``) or ``"random"`` (uniform);
      phases in radians (= seconds of reference time), on ``[phase_lo, phase_hi)``.
    - ``horizon``, ``step`` (s), ``L_policy``, ``max_events``: the engine settings.
    - ``chunk``: trajectories per saved chunk (memory is bounded by it).
    - ``out``: the output folder.
    - ``constant_L_sample``, ``certified_L_sample``, ``periodic_sample``: trajectories (evenly
      spaced in the batch) used for the constant-L rates, the certified-L rates and the
      periodic baseline; 0 disables. ``periodic_rel_tol``: relative width of the final bisection
      bracket of the sampling period.
    - ``theorem_T``: compute the theorem's T (the bound module; some seconds); ``bounds_rtol``:
      its branch-and-bound tolerance; ``T_grid``: radii at which T is computed (each
      trajectory uses the grid point at or above its own ``||xt(t_0)||``).
    - ``reference_set``: ``verify``'s set W for the L(R) check: ``"trajectory"`` (default:
      the reference along its own trajectory over the sweep's phases and horizon, the states
      it really visits), ``"ball"`` (the paper's ``||[xd; v]|| <= d``) or ``"box"``.
    - ``trigger``: the checked batch's triggering rule (``"static"``, eqn:trig_con;
      ``"dynamic"`` with ``eta_rate``, ``theta``; ``"petc"`` with ``trigger_period`` and
      ``trigger_sigma_check`` (None: the problem's ``sigma``);
      docs/theory.md section 10); a parameter the rules do not read is None.
      ``compare_triggers``: rules run on the same sample besides it, for the comparison in
      the report (None: none).
    - ``disturbance``, ``noise`` (SPEC strings), ``delay`` (seconds): the ``[perturbation]``
      table (docs/perturbation.md; None: absent). The report then also compares the loop
      without them on the same sample.
    """

    problem: str = "spring"
    reference: str = "case1"
    sigma: float | None = None
    r: float | None = None
    gain: tuple | None = None
    n: int = 1024
    seed: int = 0
    x0_sampling: str = "uniform"
    x0_lo: tuple = (-5.0, -5.0)
    x0_hi: tuple = (5.0, 5.0)
    x0_points: tuple | None = None
    phase_sampling: str = "grid"
    phase_lo: float = 0.0
    phase_hi: float = 2 * math.pi
    horizon: float = 10.0
    step: float = 1e-3
    L_policy: str = "adaptive"
    max_events: int = 4096
    chunk: int = 1024
    out: str = "sweep-out"
    constant_L_sample: int = 256
    certified_L_sample: int = 0
    periodic_sample: int = 256
    periodic_rel_tol: float = 0.02
    theorem_T: bool = True
    bounds_rtol: float = 0.1
    T_grid: int = 32
    reference_set: str = "trajectory"
    trigger: str = "static"
    eta_rate: float | None = None
    theta: float | None = None
    trigger_period: float | None = None
    trigger_sigma_check: float | None = None
    compare_triggers: tuple | None = None
    disturbance: str | None = None
    noise: str | None = None
    delay: float | None = None

    def trigger_spec(self, rule: str | None = None):
        """The :class:`~etverify.loop.TriggerSpec` of the checked rule, or of
        ``rule`` (one of the compared rules) with the config's parameters."""
        from etverify.loop import trigger_spec

        rule = self.trigger if rule is None else rule
        return trigger_spec(rule, self.eta_rate, self.theta, self.trigger_period,
                            self.trigger_sigma_check,
                            rules_using=(self.trigger,) + (self.compare_triggers or ()))

    def to_dict(self) -> dict:
        d = jsonable(dataclasses.asdict(self))
        for key in PERTURBATION_FIELDS:  # absent: the summary of an unperturbed sweep as before
            if d[key] is None:
                d.pop(key)
        return d

    def perturbation(self, problem):
        """The validated :class:`~etverify.loop.Perturbation` of the ``[perturbation]`` table
        (None: unperturbed)."""
        from etverify.sweep._perturbation import perturbation_of

        return perturbation_of(problem, self.disturbance, self.noise, self.delay,
                               horizon=self.horizon, problem_spec=self.problem,
                               names={k: f"perturbation.{k}" for k in PERTURBATION_FIELDS})

    def fingerprint(self) -> str:
        """A hash of everything that determines the results (not ``out`` or ``chunk``... the
        chunk size is included: chunk files are only reused with the same chunking)."""
        d = self.to_dict()
        d.pop("out")
        if d["trigger_sigma_check"] is None:  # the field came later: old folders stay valid
            d.pop("trigger_sigma_check")
        text = json.dumps(d, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


# TOML layout: table -> {key: (SweepConfig field, kind)}
_TOML = {
    "problem": {"name": ("problem", "str"), "reference": ("reference", "str"),
                "sigma": ("sigma", "float"), "r": ("r", "float"), "gain": ("gain", "floats")},
    "initial_states": {"sampling": ("x0_sampling", "str"), "lo": ("x0_lo", "floats"),
                       "hi": ("x0_hi", "floats"), "points": ("x0_points", "points")},
    "phases": {"sampling": ("phase_sampling", "str"), "lo": ("phase_lo", "float"),
               "hi": ("phase_hi", "float")},
    "sweep": {"n": ("n", "int"), "seed": ("seed", "int"), "horizon": ("horizon", "float"),
              "step": ("step", "float"), "L_policy": ("L_policy", "str"),
              "max_events": ("max_events", "int"), "chunk": ("chunk", "int"),
              "out": ("out", "str")},
    "baselines": {"constant_L_sample": ("constant_L_sample", "int"),
                  "certified_L_sample": ("certified_L_sample", "int"),
                  "periodic_sample": ("periodic_sample", "int"),
                  "periodic_rel_tol": ("periodic_rel_tol", "float")},
    "bounds": {"theorem_T": ("theorem_T", "bool"), "rtol": ("bounds_rtol", "float"),
               "T_grid": ("T_grid", "int"), "reference_set": ("reference_set", "str")},
    "trigger": {"rule": ("trigger", "str"), "eta_rate": ("eta_rate", "float"),
                "theta": ("theta", "float"), "period": ("trigger_period", "float"),
                "sigma_check": ("trigger_sigma_check", "float"),
                "compare": ("compare_triggers", "rules")},
    "perturbation": {"disturbance": ("disturbance", "str"), "noise": ("noise", "str"),
                     "delay": ("delay", "float")},
}
PERTURBATION_FIELDS = ("disturbance", "noise", "delay")
# The [trigger] parameters (SweepConfig field -> TriggerSpec name).
_TRIGGER_PARAMS = {"eta_rate": "eta_rate", "theta": "theta", "trigger_period": "period",
                   "trigger_sigma_check": "sigma_check"}
# Keys a config file must give (the rest default).
REQUIRED = (("problem", "name"), ("initial_states", "sampling"),
            ("phases", "sampling"), ("sweep", "n"), ("sweep", "seed"))
# A config without [problem] reference takes the problem's first, as every command does; it is
# written into the config once the problem is loaded (with_default_reference).
FIRST_REFERENCE = ""


def _convert(key: str, kind: str, value: Any):
    def bad(accepted):
        raise InputError(key, accepted, value)

    if kind == "str":
        if not isinstance(value, str):
            bad("a string")
        return value
    if kind == "bool":
        if not isinstance(value, bool):
            bad("true or false")
        return value
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            bad("an integer")
        return int(value)
    if kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            bad("a number")
        if not math.isfinite(float(value)):
            bad("a finite number")
        return float(value)
    if kind == "floats":
        if not isinstance(value, (list, tuple)) or not value:
            bad("a list of numbers")
        return tuple(_convert(key, "float", v) for v in value)
    if kind == "rules":
        from etverify.loop import parse_rules

        if isinstance(value, str):
            bad("a list of rule names, e.g. [\"static\", \"dynamic\"]")
        return parse_rules(value, key)
    if kind == "points":
        if not isinstance(value, (list, tuple)) or not value:
            bad("a list of points (lists of numbers)")
        return tuple(_convert(key, "floats", v) for v in value)
    raise AssertionError(kind)


def config_from_dict(data: dict, overrides: dict | None = None) -> SweepConfig:
    """A validated :class:`SweepConfig` from a parsed TOML document and flag overrides
    (``{field: value}``, None values ignored). Raises :class:`InputError` naming the key."""
    if not isinstance(data, dict):
        raise InputError("config", "a TOML table", type(data).__name__)
    values: dict = {}
    for table, value in data.items():
        if table not in _TOML:
            raise InputError(table, f"one of the tables {sorted(_TOML)}", "unknown table")
        if not isinstance(value, dict):
            raise InputError(table, "a table ([" + table + "])", value)
        for key, v in value.items():
            if key not in _TOML[table]:
                raise InputError(f"{table}.{key}", f"one of the keys {sorted(_TOML[table])}",
                                 "unknown key")
            fname, kind = _TOML[table][key]
            values[fname] = _convert(f"{table}.{key}", kind, v)
    for table, key in REQUIRED:
        if key not in data.get(table, {}):
            raise InputError(f"{table}.{key}", "a value (the key is missing)")
    values.setdefault("reference", FIRST_REFERENCE)
    overrides = {k: v for k, v in (overrides or {}).items() if v is not None}
    if "trigger" in overrides and overrides["trigger"] != values.get("trigger", "static"):
        # --trigger names another rule than the file's [trigger] table: the table's
        # parameters of rules no longer run are dropped (the flags' own are checked).
        from etverify.loop import USES

        rules = (overrides["trigger"],) + tuple(overrides.get(
            "compare_triggers", values.get("compare_triggers")) or ())
        used = {p for r in rules for p in USES.get(r, ())}  # (a bad rule: validate says so)
        for fname, pname in _TRIGGER_PARAMS.items():
            if pname not in used:
                values.pop(fname, None)
    values.update(overrides)
    return validate(SweepConfig(**values))


def _toml_key(fname: str) -> str:
    for table, keys in _TOML.items():
        for key, (f, _) in keys.items():
            if f == fname:
                return f"{table}.{key}"
    return fname


def validate(cfg: SweepConfig) -> SweepConfig:
    """Check ranges that do not need the problem; :func:`resolve_problem` checks the rest."""
    def need(ok, fname, accepted, got):
        if not ok:
            raise InputError(_toml_key(fname), accepted, got)

    need(cfg.n >= 1, "n", "an integer >= 1", cfg.n)
    need(cfg.chunk >= 1, "chunk", "an integer >= 1", cfg.chunk)
    need(cfg.max_events >= 1, "max_events", "an integer >= 1", cfg.max_events)
    need(cfg.horizon > 0, "horizon", "a number > 0", cfg.horizon)
    need(cfg.step > 0, "step", "a number > 0", cfg.step)
    need(cfg.seed >= 0, "seed", "an integer >= 0 (the sampling seed)", cfg.seed)
    need(cfg.L_policy in L_POLICIES, "L_policy", f"one of {L_POLICIES}", cfg.L_policy)
    need(cfg.x0_sampling in X0_SAMPLINGS, "x0_sampling", f"one of {X0_SAMPLINGS}",
         cfg.x0_sampling)
    need(cfg.phase_sampling in PHASE_SAMPLINGS, "phase_sampling", f"one of {PHASE_SAMPLINGS}",
         cfg.phase_sampling)
    need(cfg.phase_lo <= cfg.phase_hi, "phase_lo", f"a number <= phases.hi = {cfg.phase_hi}",
         cfg.phase_lo)
    if cfg.x0_sampling in ("uniform", "grid"):
        # Lengths are checked against the problem (check_dims), which can tell which is wrong.
        bad = [i for i, (a, b) in enumerate(zip(cfg.x0_lo, cfg.x0_hi)) if a > b]
        need(not bad, "initial_states.lo", "lo <= hi in every coordinate of the box",
             f"lo = {list(cfg.x0_lo)} > hi = {list(cfg.x0_hi)}")
    else:
        need(cfg.x0_points is not None, "x0_points", "a list of points for sampling = 'list'",
             None)
    for fname in ("constant_L_sample", "certified_L_sample", "periodic_sample"):
        need(getattr(cfg, fname) >= 0, fname, "an integer >= 0", getattr(cfg, fname))
    need(0 < cfg.periodic_rel_tol < 1, "periodic_rel_tol", "a number in (0, 1)",
         cfg.periodic_rel_tol)
    need(cfg.bounds_rtol > 0, "bounds_rtol", "a number > 0", cfg.bounds_rtol)
    need(cfg.T_grid >= 2, "T_grid", "an integer >= 2", cfg.T_grid)
    need(cfg.reference_set in ("trajectory", "ball", "box"), "reference_set",
         "'trajectory', 'ball' or 'box'", cfg.reference_set)
    return _validated_trigger(cfg)


def _validated_trigger(cfg: SweepConfig) -> SweepConfig:
    """The [trigger] table checked (trigger_spec, field names as the TOML spells them) and
    made canonical: the parameters the rules read get their defaults, the others None (so
    that equal rules give equal fingerprints)."""
    from etverify.loop import USES, trigger_spec

    names = {"rule": "trigger.rule", "eta_rate": "trigger.eta_rate", "theta": "trigger.theta",
             "period": "trigger.period", "sigma_check": "trigger.sigma_check",
             "only": "only with trigger.rule = '{rule}' or '{rule}' in trigger.compare"}
    compare = cfg.compare_triggers
    rules = (cfg.trigger,) + tuple(compare or ())
    spec = trigger_spec(cfg.trigger, cfg.eta_rate, cfg.theta, cfg.trigger_period,
                        cfg.trigger_sigma_check, names=names,
                        rules_using=rules if cfg.trigger in USES else None)
    used = {p for r in rules for p in USES[r]}
    canon = {f: (getattr(spec, p) if p in used else None) for f, p in _TRIGGER_PARAMS.items()}
    if compare is not None:
        compare = tuple(compare)
        if cfg.trigger not in compare:  # the checked rule is always one of those compared
            compare = (cfg.trigger,) + compare
    return dataclasses.replace(cfg, **canon, compare_triggers=compare)


def load_config(path: str | os.PathLike, overrides: dict | None = None) -> SweepConfig:
    """Read and validate a sweep config file (TOML); :class:`InputError` on any problem."""
    try:
        with open(path, "rb") as handle:
            data = tomllib.load(handle)
    except FileNotFoundError:
        raise InputError("CONFIG", "a readable TOML file", f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError("CONFIG", "a readable TOML file", f"{path}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError("CONFIG", "a well-formed TOML file", f"{path}: {exc}") from None
    _problem_file_beside(data, Path(path).parent)
    return config_from_dict(data, overrides)


def _problem_file_beside(data: dict, folder: Path) -> None:
    """A ``problem.name = "file.py:NAME"`` that names no file from the working directory but
    one beside the config is read as that one (the path is rewritten, so that replay
    commands and the summary name a file that exists); the working directory wins where
    both exist."""
    name = data.get("problem", {}).get("name") if isinstance(data.get("problem"), dict) \
        else None
    if not isinstance(name, str) or ":" not in name:
        return
    file_part, attr = name.rsplit(":", 1)
    if file_part.endswith(".py") and not Path(file_part).is_file() \
            and (folder / file_part).is_file():
        data["problem"]["name"] = f"{folder / file_part}:{attr}"


def resolve_problem(cfg: SweepConfig):
    """The problem and reference a config names (validated against the problem)."""
    from etverify.problem import load_problem

    try:
        problem = load_problem(cfg.problem, gain=None if cfg.gain is None else list(cfg.gain),
                               sigma=cfg.sigma, r=cfg.r)
    except InputError as exc:
        field_ = {"gain": "problem.gain", "sigma": "problem.sigma", "r": "problem.r"}.get(
            exc.field, "problem.name" if exc.field in ("problem", "spec") else exc.field)
        raise InputError(field_, exc.accepted, exc.got) from None
    try:
        reference = problem.reference(with_default_reference(cfg, problem).reference)
    except InputError as exc:
        raise InputError("problem.reference", exc.accepted, exc.got) from None
    check_dims(cfg, problem)
    return problem, reference


def with_default_reference(cfg: SweepConfig, problem) -> SweepConfig:
    """``cfg`` with the problem's first reference where the config names none."""
    if cfg.reference != FIRST_REFERENCE:
        return cfg
    return dataclasses.replace(cfg, reference=next(iter(problem.references)))


def check_dims(cfg: SweepConfig, problem) -> None:
    n = problem.n
    if cfg.x0_sampling in ("uniform", "grid"):
        if len(cfg.x0_lo) != n:
            raise InputError("initial_states.lo", f"{n} numbers (the plant state)",
                             list(cfg.x0_lo))
        if len(cfg.x0_hi) != n:
            raise InputError("initial_states.hi", f"{n} numbers (the plant state)",
                             list(cfg.x0_hi))
    if cfg.x0_sampling == "grid":
        k = round(cfg.n ** (1.0 / n))
        if k ** n != cfg.n:
            raise InputError("sweep.n", f"a perfect {n}-th power for a grid of initial states",
                             cfg.n)
    if cfg.x0_sampling == "list":
        bad = [p for p in cfg.x0_points if len(p) != n]
        if bad:
            raise InputError("initial_states.points", f"points of {n} numbers", list(bad[0]))


# ================================================================================= sampling


def sample_initial_states(cfg: SweepConfig, n_state: int) -> tuple[np.ndarray, np.ndarray]:
    """``(x0s (N, n), phases (N,))`` from the config's sampling rules and seed."""
    N = cfg.n
    if cfg.x0_sampling == "uniform":
        rng = np.random.default_rng([cfg.seed, 0])
        lo, hi = np.asarray(cfg.x0_lo, np.float64), np.asarray(cfg.x0_hi, np.float64)
        x0s = lo + (hi - lo) * rng.random((N, n_state))
    elif cfg.x0_sampling == "grid":
        k = round(N ** (1.0 / n_state))
        axes = [np.linspace(a, b, k) for a, b in zip(cfg.x0_lo, cfg.x0_hi)]
        x0s = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, n_state)
    else:
        pts = np.asarray(cfg.x0_points, np.float64)
        x0s = pts[np.arange(N) % len(pts)]
    if cfg.phase_sampling == "grid":
        phases = cfg.phase_lo + (cfg.phase_hi - cfg.phase_lo) * (np.arange(N) / N)
    else:
        rng = np.random.default_rng([cfg.seed, 1])
        phases = cfg.phase_lo + (cfg.phase_hi - cfg.phase_lo) * rng.random(N)
    return np.ascontiguousarray(x0s, np.float64), np.ascontiguousarray(phases, np.float64)


def sample_indices(N: int, m: int) -> np.ndarray:
    """``min(m, N)`` trajectory indices evenly spread over ``0..N-1``."""
    if m <= 0:
        return np.zeros(0, np.int64)
    if m >= N:
        return np.arange(N)
    return np.unique(np.round(np.linspace(0, N - 1, m)).astype(np.int64))
