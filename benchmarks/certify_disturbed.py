"""The shortest simulated inter-event gaps under an additive disturbance, against certify's bound.

    python benchmarks/certify_disturbed.py [--w 0.5] [--dwell 0.01] [--n 512] [--batches 4]
        [--x0-box=4.5,4.5:5,5] [--phases 0:0.1] [--horizon 1] [--certified T]

Simulates ``--batches`` batches of ``--n`` trajectories of the spring (Case I) from random
states of the region, each under a random piecewise-constant disturbance within
``|w| <= --w`` (``Signal("random", (w,), dwell, seed)``, a new seed per batch; the engine's
``random`` signal draws a value per piece and trajectory), and one batch under each constant
disturbance ``+w`` and ``-w``. Prints the minimum gap of each batch and overall, and with
``--certified T`` whether every gap is at least ``T`` (``etverify certify --disturbance
random:W:DWELL`` over the same region gives ``T``). A measurement: the gaps are upper bounds of
the true minimum over the region, nothing here is a certificate.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from etverify.engine import EngineConfig, simulate
from etverify.loop import Perturbation, Signal
from etverify.problem import load_problem


def _range(text: str) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = text.split(":")
    return (np.array([float(v) for v in lo.split(",")]),
            np.array([float(v) for v in hi.split(",")]))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--w", type=float, default=0.5)
    ap.add_argument("--dwell", type=float, default=0.01)
    ap.add_argument("--n", type=int, default=512)
    ap.add_argument("--batches", type=int, default=4)
    ap.add_argument("--x0-box", default="4.5,4.5:5,5")
    ap.add_argument("--phases", default="0:0.1")
    ap.add_argument("--horizon", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--certified", type=float, default=None)
    args = ap.parse_args(argv)
    problem = load_problem("spring")
    lo, hi = _range(args.x0_box)
    (p_lo,), (p_hi,) = _range(args.phases)
    rng = np.random.default_rng(args.seed)
    signals = [(f"random seed {args.seed + 1000 * b}",
                Signal("random", (args.w,), dwell=args.dwell, seed=args.seed + 1000 * b))
               for b in range(args.batches)]
    signals += [(f"constant {s:+g}", Signal("constant", (s,))) for s in (args.w, -args.w)]
    rows = []
    for label, sig in signals:
        x0 = rng.uniform(lo, hi, (args.n, len(lo)))
        ph = rng.uniform(p_lo, p_hi, args.n)
        config = EngineConfig(horizon=args.horizon, perturbation=Perturbation(sig))
        ro = simulate(problem, "case1", x0, ph, config)
        gaps = np.diff(np.asarray(ro.event_times), axis=1)
        rows.append({"signal": label, "min_gap": float(np.nanmin(gaps))})
        print(f"{label}: min gap {rows[-1]['min_gap']:.6g} s over {args.n} trajectories")
    observed = min(r["min_gap"] for r in rows)
    out = {"w": args.w, "dwell": args.dwell, "observed_min": observed, "batches": rows}
    if args.certified is not None:
        out["certified"] = args.certified
        out["sound"] = bool(observed >= args.certified)
        out["ratio"] = observed / args.certified
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
