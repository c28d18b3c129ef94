"""Multi-process sweeps: joining ``jax.distributed`` and sharing chunks through the output folder.

Every process of a multi-process sweep runs the same command with the same output folder, which
``docs/sweep_format.md`` requires to be a shared file system. ``jax.distributed`` (its public
API: :func:`jax.distributed.initialize`, :func:`jax.process_index`, :func:`jax.process_count`)
gives each process its place; the chunks are independent, so no computation spans two processes
(the engine shards a chunk over ``jax.local_devices()`` only). The public API has no key-value
store, so the chunk claims and the barriers are files in ``OUT/chunks/cluster/``:

- a **session**: process 0 clears what an earlier run left there and names a fresh random token;
  every other process writes its own random nonce to ``join.<id>`` and waits for process 0's
  ``ack.<id>`` carrying that nonce and the token (a file left by an earlier run carries another
  nonce and is ignored). Everything below lives under ``cluster/<token>/``;
- a **claim** of chunk ``c`` of a stage is the file ``claims/<stage>.<c>``, created with
  ``O_CREAT | O_EXCL``: exactly one process creates it, and that process computes the chunk;
- a **barrier** ``name``: each process creates ``barrier/<name>.<id>`` and polls until every
  process's file is there (or the timeout passes: :class:`BarrierTimeout`).
"""

from __future__ import annotations

import atexit
import os
import secrets
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from etverify.errors import InputError
from etverify.fileio import atomic_write_text

JOIN_TIMEOUT_S = 300.0  # the session's rendezvous (jax.distributed's own default is 300 s too)
BARRIER_TIMEOUT_S = 7 * 24 * 3600.0  # a barrier waits for the slowest process's share


class BarrierTimeout(RuntimeError):
    """A barrier (or the session's rendezvous) timed out: some process did not arrive."""


@dataclass(frozen=True)
class Cluster:
    """This process's place in a multi-process sweep.

    ``jax_distributed``: whether it joined through :func:`jax.distributed.initialize` (False
    when JAX had already run in this process: the explicit id and count are used, and the
    processes coordinate through the shared folder alone, which is all the sweep needs)."""

    process_id: int
    num_processes: int
    jax_distributed: bool = False
    join_timeout_s: float = JOIN_TIMEOUT_S
    barrier_timeout_s: float = BARRIER_TIMEOUT_S

    def session(self, folder: Path) -> Session:
        """Meet the other processes in ``folder`` (see the module doc) and return the session
        whose claims and barriers the sweep uses."""
        folder = Path(folder)
        if self.process_id == 0:
            token = _lead_session(folder, self.num_processes, self.join_timeout_s)
        else:
            token = _join_session(folder, self.process_id, self.join_timeout_s)
        return Session(self, folder / token)


class Session:
    """The claims and barriers of one multi-process sweep run, as files under ``root``."""

    def __init__(self, cluster: Cluster, root: Path):
        self.cluster = cluster
        self.root = root
        self._next: dict[str, int] = {}  # per stage: the first chunk not yet tried here

    def claim(self, stage: str, n_chunks: int) -> int | None:
        """The next chunk of ``stage`` that no process has claimed (None: all are taken)."""
        folder = self.root / "claims"
        folder.mkdir(parents=True, exist_ok=True)
        c = self._next.get(stage, 0)
        while c < n_chunks:
            try:
                fd = os.open(folder / f"{stage}.{c:05d}", os.O_CREAT | os.O_EXCL | os.O_WRONLY,
                             0o644)
            except FileExistsError:
                c += 1
                continue
            os.write(fd, f"{self.cluster.process_id}\n".encode())
            os.close(fd)
            self._next[stage] = c + 1
            return c
        self._next[stage] = c
        return None

    def barrier(self, name: str, timeout_s: float | None = None) -> None:
        """Wait until every process has reached the barrier ``name``."""
        folder = self.root / "barrier"
        folder.mkdir(parents=True, exist_ok=True)
        atomic_write_text(folder / f"{name}.{self.cluster.process_id}", "")
        paths = [folder / f"{name}.{p}" for p in range(self.cluster.num_processes)]
        timeout = self.cluster.barrier_timeout_s if timeout_s is None else timeout_s
        _poll(lambda: all(p.exists() for p in paths), timeout,
              f"barrier {name!r}: not every process of {self.cluster.num_processes} arrived")


def _poll(ready, timeout_s: float, what: str):
    """Call ``ready()`` until it returns a true value (returned), waiting 10 ms growing to
    0.5 s between calls; :class:`BarrierTimeout` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    wait = 0.01
    while True:
        value = ready()
        if value:
            return value
        if time.monotonic() > deadline:
            raise BarrierTimeout(f"{what} within {timeout_s:g} s")
        time.sleep(wait)
        wait = min(0.5, wait * 1.5)


def _lead_session(folder: Path, num_processes: int, timeout_s: float) -> str:
    """Process 0: clear an earlier run's files, name a token, acknowledge every join."""
    shutil.rmtree(folder, ignore_errors=True)  # a join written meanwhile is written again
    token = secrets.token_hex(8)
    (folder / token).mkdir(parents=True, exist_ok=True)
    waiting = set(range(1, num_processes))

    def acknowledge():
        for p in sorted(waiting):
            try:
                nonce = (folder / f"join.{p}").read_text().strip()
            except OSError:
                continue
            if nonce:
                atomic_write_text(folder / f"ack.{p}", f"{nonce} {token}\n")
                waiting.discard(p)
        return not waiting

    try:
        _poll(acknowledge, timeout_s, f"process 0: processes {sorted(waiting)} did not join")
    except BarrierTimeout as exc:
        raise InputError("num-processes", f"that many processes running the same sweep with "
                         f"the output folder {folder.parent.parent} (a shared file system)",
                         str(exc)) from None
    return token


def _join_session(folder: Path, process_id: int, timeout_s: float) -> str:
    """Any other process: announce a nonce until process 0 acknowledges it with its token."""
    nonce = secrets.token_hex(8)
    join, ack = folder / f"join.{process_id}", folder / f"ack.{process_id}"

    def acknowledged():
        try:
            words = ack.read_text().split()
        except OSError:
            words = []
        if len(words) == 2 and words[0] == nonce:
            return words[1]
        try:
            if not join.exists():  # (again, if process 0 cleared the folder after it)
                atomic_write_text(join, nonce + "\n")
        except OSError:  # the folder is being cleared: next time
            pass
        return None

    try:
        return _poll(acknowledged, timeout_s, f"process {process_id}: no process 0 answered")
    except BarrierTimeout as exc:
        raise InputError("out", "the same output folder for every process (a shared file "
                         "system) and a process 0 running the same sweep", str(exc)) from None


def connect_cluster(coordinator: str | None = None, num_processes: int | None = None,
                    process_id: int | None = None) -> Cluster:
    """Join the ``jax.distributed`` cluster of a multi-process sweep.

    Arguments left None come from the environment: ``JAX_COORDINATOR_ADDRESS`` (host:port of
    process 0's coordination service), ``JAX_NUM_PROCESSES``, ``JAX_PROCESS_ID``, else from
    what :func:`jax.distributed.initialize` detects by itself (Slurm, Open MPI, Cloud TPU...).
    When ``jax.distributed`` is already initialised, its cluster is used. Call this before
    any JAX computation: :func:`jax.distributed.initialize` refuses to run once JAX's backend
    exists. If it does exist already, the explicit process id and count (flags or environment)
    are used without ``jax.distributed`` (the sweep's claims and barriers are files; a note
    says so on stderr); without them that is an input error.
    """
    import jax

    def env_int(name, value):
        if value is not None:
            return int(value)
        text = os.environ.get(name)
        if text is None or text == "":
            return None
        try:
            return int(text)
        except ValueError:
            raise InputError(name, "an integer", text) from None

    if jax.distributed.is_initialized():
        return Cluster(jax.process_index(), jax.process_count(), jax_distributed=True)
    coordinator = coordinator or os.environ.get("JAX_COORDINATOR_ADDRESS") or None
    num_processes = env_int("JAX_NUM_PROCESSES", num_processes)
    process_id = env_int("JAX_PROCESS_ID", process_id)
    if num_processes is not None and num_processes < 1:
        raise InputError("num-processes", "an integer >= 1", num_processes)
    if process_id is not None and num_processes is not None and not (
            0 <= process_id < num_processes):
        raise InputError("process-id", f"an integer in [0, {num_processes})", process_id)
    if num_processes == 1:
        return Cluster(0, 1)
    accepted = ("a coordinator address, the number of processes and this process's id "
                "(flags, JAX_COORDINATOR_ADDRESS / JAX_NUM_PROCESSES / JAX_PROCESS_ID, or a "
                "cluster jax detects)")
    try:
        jax.distributed.initialize(coordinator_address=coordinator,
                                   num_processes=num_processes, process_id=process_id)
    except (ValueError, TypeError) as exc:
        raise InputError("distributed", accepted, str(exc)) from None
    except RuntimeError as exc:
        if "must be called before" not in str(exc):  # e.g. no coordinator answered
            raise InputError("distributed", accepted, str(exc)) from None
        # JAX ran in this process already (its backend exists): jax.distributed cannot join
        if num_processes is None or process_id is None:
            raise InputError("distributed", "--num-processes and --process-id (JAX has run "
                             "already in this process, so jax.distributed cannot detect "
                             "them)", str(exc)) from None
        print(f"sweep: process {process_id}: JAX has run already, jax.distributed not joined; "
              "the processes coordinate through the output folder", file=sys.stderr)
        return Cluster(process_id, num_processes, jax_distributed=False)
    atexit.register(jax.distributed.shutdown)
    return Cluster(jax.process_index(), jax.process_count(), jax_distributed=True)
