"""How fast a sweep stops under faults: Ctrl-C, and a lost peer of a multi-process sweep.

    python benchmarks/faults.py [--n 40] [--peer-timeout 5]

1. ``etverify verify`` (the bound module and the sample baselines run beside the batch) on
   ``--n`` Case I trajectories, interrupted with SIGINT once three chunks are saved: the
   seconds from the signal to the process's exit, and its exit status (130 expected).
2. Two processes of a ``jax.distributed`` sweep; process 1 is killed (SIGKILL) right after it
   claimed a chunk: the seconds from process 0's arrival at the ``chunks`` barrier to its exit,
   against ``--peer-timeout``, and its exit status (4 expected).

Times are wall-clock on whatever machine runs it (a shared one is noisy).
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import _common

TOML = """
[problem]
name = "spring"
reference = "case1"

[initial_states]
sampling = "uniform"
lo = [-3.0, -3.0]
hi = [3.0, 3.0]

[phases]
sampling = "grid"

[sweep]
n = {n}
seed = 3
horizon = 0.5
chunk = 2

[baselines]
constant_L_sample = 4
periodic_sample = 4
certified_L_sample = 0
"""


def start(args, log: Path) -> subprocess.Popen:
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(_common.ROOT))
    with open(log, "w") as err:
        return subprocess.Popen([sys.executable, "-m", "etverify.cli", *map(str, args)],
                                stdout=subprocess.DEVNULL, stderr=err, env=env)


def wait_for(cond, proc: subprocess.Popen, log: Path, limit=600.0):
    t0 = time.monotonic()
    while not cond():
        if proc.poll() is not None or time.monotonic() - t0 > limit:
            proc.kill()
            raise SystemExit(f"ended or timed out before it was due: {log.read_text()[-500:]}")
        time.sleep(0.02)


def interrupt(tmp: Path, n: int) -> None:
    cfg = tmp / "c.toml"
    cfg.write_text(TOML.format(n=n))
    out = tmp / "interrupt"
    proc = start(["verify", cfg, "--out", out, "--quiet"], tmp / "err")
    wait_for(lambda: len(list((out / "chunks").glob("main_*.npz"))) >= 3, proc, tmp / "err")
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    proc.wait()
    print(f"SIGINT mid-verify: exit {proc.returncode} after {time.monotonic() - t0:.2f} s; "
          f"{(tmp / 'err').read_text().strip()}")


def lost_peer(tmp: Path, n: int, timeout: float) -> None:
    cfg = tmp / "c.toml"
    cfg.write_text(TOML.format(n=n).replace("constant_L_sample = 4", "constant_L_sample = 0")
                   .replace("periodic_sample = 4", "periodic_sample = 0"))
    out = tmp / "lost"
    with socket.socket() as sock:
        sock.bind(("localhost", 0))
        port = sock.getsockname()[1]
    procs = [start(["sweep", cfg, "--out", out, "--quiet", "--coordinator", f"localhost:{port}",
                    "--num-processes", 2, "--process-id", i, "--peer-timeout", timeout],
                   tmp / f"err{i}") for i in range(2)]
    cluster = out / "chunks" / "cluster"
    wait_for(lambda: any(p.read_text().strip() == "1" for p in cluster.glob("*/claims/*")),
             procs[1], tmp / "err1")
    procs[1].kill()
    procs[0].wait()
    ended = time.time()
    arrived = next(iter(cluster.glob("*/barrier/chunks.0"))).stat().st_mtime
    print(f"process 1 killed: process 0 exit {procs[0].returncode}, {ended - arrived:.2f} s "
          f"after reaching the chunks barrier (peer timeout {timeout:g} s); "
          f"{(tmp / 'err0').read_text().strip().splitlines()[-1]}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument("--peer-timeout", type=float, default=5.0)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        interrupt(Path(tmp), a.n)
        lost_peer(Path(tmp), a.n, a.peer_timeout)


if __name__ == "__main__":
    main()
