"""The largest ``||xt||`` after the first entry into the r-ball over a region: uniform samples
against a search near the reference's own states.

    PYTHONPATH=. python benchmarks/reach_excursion.py [--problems spring/case1,spring/case2]
        [--n 16384] [--search 32768] [--rounds 6] [--seed 1]

A sound ultimate bound over a region (``etverify reach``) is at least the true supremum of
``||xt(t)||`` after the first entry over every trajectory of the region. Uniform samples of
``x(0)`` rarely start within a few ``r`` of the reference (in the built-in box [-5, 5]^2, with
r = 0.0154, one sample in about 80000 starts within 1.3 r of ``xd(phi)``), yet those starts
are in the region, and they are the ones found to leave the ball farthest after their first
entry. So this script, for each region (its
experiment file's), prints:

- the largest value over ``--n`` uniform trajectories (``etverify.reach._check.simulate_region``,
  as benchmarks/reach.py samples them);
- the largest found by ``etverify.reach._excursion.search_excursion`` (what ``etverify reach
  --search K`` runs): half of ``--search`` starts uniform, half ``x(0) = xd(phi) + xt0`` with
  ``||xt0||`` in ``[r, 1.3 r]``, then ``--rounds - 1`` rounds of a quarter as many around the
  best so far, only starts inside the region's box and phases;
- the best start replayed by the independent simulator of the test suite
  (tests/reach_simulator.py: its own RK4 steps and event logic) at two step sizes;
- the ratio of the searched value to the uniform one: what a certified bound must be at least,
  over the sampled maximum.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import _common
import numpy as np

from etverify._config import configure


def replay(problem, reference, best, steps=(1e-4, 2.5e-5)):
    """The best start's largest ``||xt||`` after its entry, by the independent simulator."""
    sys.path.insert(0, str(_common.ROOT / "tests"))
    from reach_simulator import simulate_windows

    x0, ph = np.array([best["x0"]]), np.array([best["phase"]])
    out = {}
    for step in steps:
        w = simulate_windows(problem, reference, x0, ph, horizon=1.0, window=0.05, step=step)
        entry = float(w["t_entry"][0])
        norm = np.asarray(w["xt_norm_max"])[0]
        starts = 0.05 * np.arange(len(norm))
        # windows that begin after the entry (the entry's own window may hold earlier points)
        after = norm[starts >= entry]
        out[f"{step:g}"] = {"t_entry": entry, "max_after_entry": float(np.max(after))}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--problems", default="spring/case1,spring/case2")
    ap.add_argument("--n", type=int, default=16384, help="uniform trajectories")
    ap.add_argument("--search", type=int, default=32768,
                    help="starts in the first round (half uniform, half near the reference)")
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    configure(compile_cache=True)
    from etverify.reach._check import simulate_region
    from etverify.reach._excursion import search_excursion

    rows = []
    for item in args.problems.split(","):
        problem, reference, region = _common.experiment(item)
        r = float(problem.r)
        t0 = time.perf_counter()
        ro = simulate_region(problem, reference, region, args.n, seed=0, trace=False)
        ok = np.isfinite(ro.t_first_entry)
        uniform = float(np.max(ro.xt_max_after_entry[ok]))
        print(f"{item}: {args.n} uniform trajectories: largest after entry {uniform:.6g} "
              f"({uniform / r:.4f} r), {time.perf_counter() - t0:.0f} s", flush=True)
        t0 = time.perf_counter()
        best = search_excursion(problem, reference, region, args.search, rounds=args.rounds,
                                seed=args.seed).to_dict()
        check = replay(problem, reference, best)
        ratio = best["value"] / uniform
        print(f"{item}: searched {best['value']:.6g} ({best['value'] / r:.4f} r) from "
              f"{best['trajectories']} trajectories ({time.perf_counter() - t0:.0f} s), x(0) = "
              f"{best['x0']}, phase {best['phase']:.6f}; independent "
              f"simulator {json.dumps(check)}; searched / uniform = {ratio:.4f} (a sound bound "
              f"at 1.25 x the uniform maximum would be {1.25 * uniform:.6g})", flush=True)
        rows.append({"problem": item, "r": r, "uniform_n": args.n, "uniform_max": uniform,
                     "searched": best, "independent": check, "searched_over_uniform": ratio})
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
