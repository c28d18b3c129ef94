"""Perturbations of the closed loop: a disturbance ``w`` on the plant, measurement noise ``n``
on what the trigger and the controller see, and a transmission delay ``Delta`` between an event
and the control update (docs/perturbation.md).

A :class:`Signal` is a function of time (and, for the random kind, of a per-trajectory seed):

- ``zero``; ``constant`` (``amplitude`` is the value); ``sine``
  (``amplitude sin(omega t + phase)``);
- ``random``: piecewise constant on the grid ``[k dwell, (k + 1) dwell)``, each piece's value
  uniform in ``[-amplitude, amplitude]`` (componentwise), drawn from the trajectory's seed and
  ``k`` (:meth:`Signal.piece_value`: the same values for the same seed on every run);
- ``pieces``: piecewise constant on the same grid with given values (``values[k]``, the last
  one held past the end): what a ``falsify`` witness replays;
- ``table``: like ``pieces``, but each trajectory of a batch brings its own ``K`` values
  (``|values_j| <= amplitude_j``), given to the engine at run time: what ``falsify`` searches
  over (:meth:`Signal.filled` gives the ``pieces`` signal of one trajectory's values);
- ``function``: a JAX-traceable ``t -> (dim,)`` given in a problem file (taken as smooth: its
  jumps are not located).

:class:`Perturbation` gathers the three channels; ``None`` (or zero) channels leave the loop
as the paper's, and a loop with no active channel is simulated by the engine's nominal code.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

SIGNAL_KINDS = ("zero", "constant", "sine", "random", "pieces", "function", "table")
PIECEWISE = ("random", "pieces", "table")
_FAR = 1e30  # "no boundary": finite, so that differences stay finite


class Signal(NamedTuple):
    """A perturbation signal of ``dim = len(amplitude)`` components (see the module doc).

    ``amplitude``: per component, the constant value (``constant``), the amplitude (``sine``),
    the bound (``random``, ``function``, ``table``: ``|s_j(t)| <= amplitude_j``). ``values``
    (``pieces``): the pieces' values, one tuple of ``dim`` numbers per piece; (``table``) ``K``
    rows of zeros that give the number of pieces, the values coming per trajectory at run time.
    """

    kind: str = "zero"
    amplitude: tuple = ()
    omega: float = 0.0
    phase: float = 0.0
    dwell: float = 0.0
    seed: int = 0
    function: Callable | None = None
    values: tuple = ()

    @property
    def dim(self) -> int:
        return len(self.amplitude)

    @property
    def piecewise(self) -> bool:
        """Piecewise constant with jumps on the grid ``k dwell`` (located by the engine)."""
        return self.kind in PIECEWISE

    @property
    def active(self) -> bool:
        """Not identically zero."""
        if self.kind == "zero":
            return False
        if self.kind == "pieces":
            return any(v != 0.0 for row in self.values for v in row)
        return self.kind == "function" or any(a != 0.0 for a in self.amplitude)

    def bound(self) -> np.ndarray:
        """Per component, ``sup_t |s_j(t)|`` (an upper bound)."""
        if self.kind == "zero":
            return np.zeros(self.dim)
        if self.kind == "pieces":
            return np.max(np.abs(np.asarray(self.values, np.float64)), axis=0)
        return np.abs(np.asarray(self.amplitude, np.float64))

    def rate_bound(self) -> float:
        """``sup_t ||s'(t)||`` where the signal is continuous (``inf`` for a piecewise one:
        it jumps; ``nan`` for a function, whose rate is not known)."""
        if self.kind in ("zero", "constant"):
            return 0.0
        if self.kind == "sine":
            return float(np.linalg.norm(self.amplitude)) * abs(self.omega)
        if self.piecewise:
            return math.inf
        return math.nan

    def smooth_value(self, t):
        """The value at time ``t`` of a signal that is not piecewise."""
        amp = jnp.asarray(self.amplitude, jnp.float64)
        if self.kind == "zero":
            return jnp.zeros((self.dim,), jnp.float64)
        if self.kind == "constant":
            return amp + 0.0 * t
        if self.kind == "sine":
            return amp * jnp.sin(self.omega * t + self.phase)
        if self.kind == "function":
            return jnp.asarray(self.function(t), jnp.float64).reshape((self.dim,))
        raise ValueError(f"{self.kind} is piecewise: use piece_value")

    def piece(self, t):
        """The index ``k`` with ``k dwell <= t < (k + 1) dwell`` (in the arithmetic the engine
        locates the boundaries with: :meth:`boundary`)."""
        k = jnp.floor(t / self.dwell)
        k = jnp.where(t >= (k + 1.0) * self.dwell, k + 1.0, k)
        k = jnp.where(t < k * self.dwell, k - 1.0, k)
        return jnp.maximum(k, 0.0).astype(jnp.int32)

    def boundary(self, k):
        """The end ``(k + 1) dwell`` of piece ``k``."""
        return (k + 1).astype(jnp.float64) * self.dwell

    @property
    def n_pieces(self) -> int:
        """``K``, the number of pieces of a ``pieces`` or ``table`` signal."""
        return len(self.values)

    def piece_value(self, seed, k, table=None):
        """Piece ``k``'s value: ``random``: uniform in ``[-amplitude, amplitude]`` from
        ``fold_in(PRNGKey(seed), k)`` (threefry); ``pieces``: ``values[min(k, K - 1)]``;
        ``table``: ``table[min(k, K - 1)]``, the trajectory's own ``(K, dim)`` values."""
        if self.kind in ("pieces", "table"):
            table = jnp.asarray(self.values if self.kind == "pieces" else table, jnp.float64)
            return table[jnp.minimum(k, table.shape[0] - 1)]
        key = jax.random.fold_in(jax.random.PRNGKey(jnp.asarray(seed, jnp.uint32)), k)
        unit = jax.random.uniform(key, (self.dim,), jnp.float64, minval=-1.0, maxval=1.0)
        return unit * jnp.asarray(self.amplitude, jnp.float64)

    def value(self, t, seed=0):
        """The value at time ``t`` (for a trajectory with ``seed``): the signal's definition,
        for references and replays."""
        if self.piecewise:
            return self.piece_value(seed, self.piece(jnp.asarray(t, jnp.float64)))
        return self.smooth_value(jnp.asarray(t, jnp.float64))

    def filled(self, values) -> Signal:
        """A ``table`` signal with one trajectory's ``(K, dim)`` values: the ``pieces`` signal
        that replays it."""
        rows = tuple(tuple(float(v) for v in row) for row in np.asarray(values, np.float64))
        return Signal("pieces", tuple(float(v) for v in np.max(np.abs(rows), axis=0)),
                      dwell=self.dwell, values=rows)

    def with_seed(self, seed: int) -> Signal:
        return self._replace(seed=int(seed) % 2 ** 32)

    def spec(self) -> str:
        """The command-line text of this signal (``--disturbance`` / ``--noise``)."""
        def nums(vals):
            return ",".join(repr(float(v)) for v in vals)
        if self.kind == "zero":
            return "zero"
        if self.kind == "constant":
            return f"constant:{nums(self.amplitude)}"
        if self.kind == "sine":
            return f"sine:{nums(self.amplitude)}:{self.omega!r}:{self.phase!r}"
        if self.kind == "random":
            return f"random:{nums(self.amplitude)}:{self.dwell!r}:{self.seed}"
        if self.kind == "pieces":
            return f"pieces:{self.dwell!r}:" + ";".join(nums(row) for row in self.values)
        if self.kind == "table":  # its values are per trajectory: the bound's spelling
            return f"random:{nums(self.amplitude)}:{self.dwell!r}"
        name = getattr(self.function, "__name__", "f")
        return f"function:{name}:{nums(self.amplitude)}"


class Perturbation(NamedTuple):
    """The perturbed loop's three channels (docs/perturbation.md).

    - ``disturbance``: ``w(t)`` entering the plant, ``x' = f(x, u) + E w`` or
      ``x' = f(x, u, w)`` (the problem's ``disturbance_matrix`` / ``disturbed_plant``);
    - ``noise``: ``n(t)`` added to the measured plant state: the trigger and the controller
      see ``xi + [n; 0; 0]`` (``xd`` and ``v`` are the controller's own signals);
    - ``delay``: ``Delta >= 0``; the control computed at an event reaches the plant ``Delta``
      later; while an update is in flight the trigger is not evaluated, and it is evaluated
      again at the instant the update lands (an event may fire there);
    - ``lane_delay``: each trajectory brings its own delay in ``[0, delay]`` at run time
      (what ``falsify`` searches over; :meth:`filled` gives one trajectory's perturbation).
    """

    disturbance: Signal | None = None
    noise: Signal | None = None
    delay: float = 0.0
    lane_delay: bool = False

    @property
    def searched(self) -> bool:
        """Some of its values come per trajectory at run time (a ``table`` signal or
        ``lane_delay``)."""
        return self.lane_delay or any(s is not None and s.kind == "table"
                                      for s in (self.disturbance, self.noise))

    def filled(self, disturbance=None, noise=None, delay=None) -> Perturbation:
        """One trajectory's perturbation: the ``table`` signals filled with its values
        (``(K, dim)`` each) and its delay: what replays it alone."""
        def fill(sig, values):
            return sig.filled(values) if sig is not None and sig.kind == "table" else sig
        return Perturbation(fill(self.disturbance, disturbance), fill(self.noise, noise),
                            float(self.delay if delay is None or not self.lane_delay
                                  else delay))

    @property
    def active(self) -> bool:
        return (self.delay > 0.0 or (self.disturbance is not None and self.disturbance.active)
                or (self.noise is not None and self.noise.active))

    def canonical(self) -> Perturbation:
        """The same channels with seed 0 (seeds are run-time inputs: one compilation serves
        every seed)."""
        return self._replace(
            disturbance=None if self.disturbance is None else self.disturbance.with_seed(0),
            noise=None if self.noise is None else self.noise.with_seed(0))

    def seeds(self, index) -> np.ndarray:
        """``(len(index), 2)`` uint32: each trajectory's disturbance and noise seeds,
        ``signal.seed + index`` (trajectory ``j`` of a batch replays alone with seed
        ``seed + j``)."""
        index = np.asarray(index, np.int64).reshape(-1)
        base = [0 if s is None else s.seed for s in (self.disturbance, self.noise)]
        return np.stack([(b + index) % 2 ** 32 for b in base], axis=1).astype(np.uint32)

    def flags(self) -> list[str]:
        """The command-line flags that give these channels."""
        out = []
        if self.disturbance is not None and self.disturbance.active:
            out.append(f"--disturbance {self.disturbance.spec()}")
        if self.noise is not None and self.noise.active:
            out.append(f"--noise {self.noise.spec()}")
        if self.delay > 0.0:
            out.append(f"--delay {self.delay!r}")
        return out


class StepSignals(NamedTuple):
    """What a step holds fixed: the piecewise signals' current values, the next jump of
    either (``_FAR`` if none) and the delay's in-flight update (``pending``, ``t_arrival``)."""

    w: jnp.ndarray
    n: jnp.ndarray
    boundary: jnp.ndarray
    pending: jnp.ndarray
    t_arrival: jnp.ndarray


def step_signals(perturbation: Perturbation, w_dim: int, n_dim: int, clock, seeds, pending,
                 t_arrival, tables=(None, None)) -> StepSignals:
    """The :class:`StepSignals` at time ``clock`` for a trajectory with ``seeds`` (and, for
    ``table`` signals, its own disturbance and noise ``tables``)."""
    boundary = jnp.asarray(_FAR, jnp.float64)
    vals = []
    for j, (sig, dim) in enumerate(((perturbation.disturbance, w_dim),
                                    (perturbation.noise, n_dim))):
        if sig is not None and sig.piecewise:
            k = sig.piece(clock)
            vals.append(sig.piece_value(seeds[j], k, tables[j]))
            end = sig.boundary(k)
            if sig.kind in ("pieces", "table"):  # the last piece is held: no jump after it
                end = jnp.where(k >= sig.n_pieces - 1, _FAR, end)
            boundary = jnp.minimum(boundary, end)
        else:
            vals.append(jnp.zeros((dim,), jnp.float64))
    return StepSignals(vals[0], vals[1], boundary, pending, t_arrival)


def signal_at(signal: Signal | None, dim: int, clock, held):
    """The signal's value at ``clock``: ``held`` (from :func:`step_signals`) for a piecewise
    one, ``0`` for none."""
    if signal is None or not signal.active:
        return jnp.zeros((dim,), jnp.float64)
    if signal.piecewise:
        return held
    return signal.smooth_value(clock)


def disturbance_gain(problem, perturbation: Perturbation | None) -> float | None:
    """``c_E`` with ``gamma(xt) <= c_E ||xt||`` for quadratic data ``V = xt^T P xt`` and an
    additive disturbance ``E w``, ``|w_j| <= w_max,j``: ``c_E = 2 sum_j w_max,j ||P E_j||``
    (docs/theory.md section 11). 0 without a disturbance; None where no such bound is known
    (``disturbed_plant``, or ``V`` not quadratic)."""
    dist = None if perturbation is None else perturbation.disturbance
    if dist is None or not dist.active:
        return 0.0
    P = problem.lyapunov.P
    if problem.disturbed_plant is not None or P is None:
        return None
    E = (np.eye(problem.n) if problem.disturbance_matrix is None
         else np.asarray(problem.disturbance_matrix, np.float64))
    cols = np.linalg.norm(np.asarray(P, np.float64) @ E, axis=0)
    return float(2.0 * np.sum(cols * dist.bound()))


def disturbed_ultimate_bound(problem, perturbation: Perturbation | None) -> dict:
    """The ultimate bound under an additive disturbance (docs/theory.md section 11):
    ``rho_w`` (where ``(1 - sigma) alpha3(s) >= c_E s`` from on), ``R_w = max(r, rho_w)`` and
    ``r1_w = mu(R_w)``; ``{"r1_w": None, "why": ...}`` where the theory gives none (noise, a
    delay, a non-additive disturbance or non-quadratic data: the bound r1 is then an
    observation)."""
    import jax

    r = float(problem.r)
    if perturbation is not None and (perturbation.delay > 0 or (
            perturbation.noise is not None and perturbation.noise.active)):
        return {"r1_w": None, "why": "noise or a delay: no ultimate bound is derived"}
    c_E = disturbance_gain(problem, perturbation)
    if c_E is None:
        return {"r1_w": None, "why": "no disturbance gain (disturbed_plant, or V not "
                "quadratic)"}
    lyap = problem.lyapunov
    one_minus = 1.0 - float(problem.sigma)
    with jax.ensure_compile_time_eval():
        def excess(s):  # vectorised over the radii s
            s = np.asarray(s, np.float64)
            return one_minus * np.asarray(lyap.alpha3(jnp.asarray(s)), np.float64) - c_E * s

        rho = 0.0
        if c_E > 0.0:  # alpha3 grows faster than linearly: the last crossing, refined on grids
            grid = np.geomspace(1e-12, 1e12, 1201)
            bad = np.nonzero(excess(grid) < 0)[0]
            if bad.size:
                lo, hi = grid[bad[-1]], grid[min(bad[-1] + 1, grid.size - 1)]
                for _ in range(4):
                    fine = np.linspace(lo, hi, 4097)
                    k = np.nonzero(excess(fine) < 0)[0][-1]
                    lo, hi = fine[k], fine[min(k + 1, fine.size - 1)]
                rho = float(hi)
        R_w = max(r, rho)
        return {"c_E": c_E, "rho_w": rho, "R_w": R_w,
                "r1_w": float(lyap.mu(jnp.float64(R_w)))}


def inter_event_bound_model(problem, perturbation: Perturbation | None, R_max: float) -> dict:
    """Whether the perturbation model admits a positive lower bound on the inter-event times
    over event states ``||xt|| in [r, R_max]`` (docs/perturbation.md, "Which noise models have
    a positive inter-event bound"): ``{"positive_bound": bool, "why": str, ...}``.

    No positive bound exists for measurement noise that jumps (``random``, ``pieces``,
    ``table``: piecewise constant, any dwell) with no delay when the noise alone can fire the
    trigger: ``N = L(r)^T 2 n_max >= Delta_r = min_{s in [r, R_max]} sigma alpha3(s) /
    beta(s)`` (``L(r)`` is the smallest ``L_i`` an event can have; the minimum is taken on
    a grid of 4097 radii). Then a jump right after an event fires the trigger again, and the
    gaps are as short as a jump can follow an event. A delay ``Delta > 0`` bounds every gap
    by ``Delta``; rate-bounded noise, a bounded disturbance, or jumps too small to fire the
    trigger leave a positive bound (``certify`` computes one: docs/certify.md)."""
    if perturbation is None or not perturbation.active:
        return {"positive_bound": True, "why": "the unperturbed loop (Theorems 1-3)"}
    if perturbation.delay > 0.0 and not perturbation.lane_delay:
        return {"positive_bound": True, "why": f"every gap is at least the delay "
                f"{perturbation.delay:g} s"}
    noise = perturbation.noise
    if noise is None or not noise.active or not noise.piecewise:
        return {"positive_bound": True, "why": "no noise that jumps: the noise's rate (or its "
                "absence) bounds the flow's share of each gap below as in Theorem 1"}
    r = float(problem.r)
    with jax.ensure_compile_time_eval():
        L_r = np.asarray(problem.lipschitz(jnp.float64(r)), np.float64)[:problem.n]
        radii = np.linspace(r, max(float(R_max), r), 4097)
        thr = np.asarray(jax.vmap(problem.trigger_threshold)(jnp.asarray(radii)), np.float64)
    N = float(2.0 * np.sum(L_r * noise.bound()))
    k = int(np.argmin(thr))
    Delta_r = float(thr[k])
    out = {"N": N, "Delta_r": Delta_r, "s_at_Delta_r": float(radii[k])}
    if N >= Delta_r:
        return {"positive_bound": False, **out,
                "why": f"piecewise-constant noise that jumps: a jump alone adds up to N = "
                       f"L(r)^T 2 n_max = {N:.4g} to L_i^T |e_m|, at least the threshold "
                       f"Delta_r = {Delta_r:.4g} at ||xt|| = {radii[k]:.4g}, so a jump right "
                       "after an event fires the trigger again and the gaps are as short as a "
                       "jump can follow an event"}
    return {"positive_bound": True, **out,
            "why": f"the noise's jumps add at most N = {N:.4g} to L_i^T |e_m|, below the "
                   f"threshold Delta_r = {Delta_r:.4g}: the flow must supply Delta_r - N > 0"}
