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
- a **heartbeat**: each process rewrites ``alive/<id>`` (a counter) every ``peer_timeout / 10``
  seconds from a background thread; a peer whose counter has not changed for ``peer_timeout``
  seconds while another waits for it is **lost** (:class:`PeerLost`);
- a **claim** of chunk ``c`` of a stage is the file ``claims/<stage>.<c>``, created with
  ``O_CREAT | O_EXCL``: exactly one process creates it, and that process computes the chunk;
- a **barrier** ``name``: each process creates ``barrier/<name>.<id>`` and polls until every
  process's file is there; it waits as long as the missing processes are alive (a slow share is
  no fault) and raises :class:`PeerLost` naming the first one lost.

A lost or missing peer ends the sweep of every survivor with one line and exit status
:data:`EXIT_PEER_LOST`; the chunks saved so far stay, and a rerun with any number of processes
resumes from them.
"""

from __future__ import annotations

import atexit
import dataclasses
import os
import secrets
import shutil
import socket
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from etverify.errors import InputError
from etverify.fileio import atomic_write_text

PEER_TIMEOUT_S = 60.0  # a peer silent this long (no heartbeat, or not joined) is lost
EXIT_PEER_LOST = 4  # the exit status of a survivor (a rerun resumes from the saved chunks)


class BarrierTimeout(RuntimeError):
    """A barrier (or the session's rendezvous) timed out: some process did not arrive."""


class PeerLost(BarrierTimeout):
    """A peer process died, stopped or never joined: ``process`` (its id) and why."""

    def __init__(self, process: int, num_processes: int, why: str):
        self.process = process
        super().__init__(f"process {process} of {num_processes} lost ({why}); the chunks "
                         "saved so far are kept: re-run the sweep (any number of processes) "
                         "to resume")


@dataclass(frozen=True)
class Cluster:
    """This process's place in a multi-process sweep.

    ``jax_distributed``: whether it joined through :func:`jax.distributed.initialize` (False
    when JAX had already run in this process: the explicit id and count are used, and the
    processes coordinate through the shared folder alone, which is all the sweep needs)."""

    process_id: int
    num_processes: int
    jax_distributed: bool = False
    peer_timeout_s: float = PEER_TIMEOUT_S
    joined: Session | None = None  # the session met before jax.distributed (connect_cluster)

    def session(self, folder: Path) -> Session:
        """Meet the other processes in ``folder`` (see the module doc) and return the session
        whose claims and barriers the sweep uses (the one :func:`connect_cluster` met already,
        when it met them in the same folder)."""
        folder = Path(folder)
        if self.joined is not None and self.joined.root.parent == folder.absolute():
            return self.joined
        if self.process_id == 0:
            token = _lead_session(folder, self.num_processes, self.peer_timeout_s)
        else:
            token = _join_session(folder, self.process_id, self.num_processes,
                                  self.peer_timeout_s)
        return Session(self, folder.absolute() / token)


class Session:
    """The claims, barriers and heartbeats of one multi-process sweep run, as files under
    ``root``; the heartbeat thread starts with the session (and ends with the process)."""

    def __init__(self, cluster: Cluster, root: Path):
        self.cluster = cluster
        self.root = root
        self._next: dict[str, int] = {}  # per stage: the first chunk not yet tried here
        self._alive = root / "alive"
        self._alive.mkdir(parents=True, exist_ok=True)
        self._beat(0)
        self._stopped = threading.Event()
        threading.Thread(target=self._heart, name="etverify-heartbeat", daemon=True).start()

    def _beat(self, count: int) -> None:
        try:
            atomic_write_text(self._alive / str(self.cluster.process_id), f"{count}\n")
        except OSError:  # a full disk: the next beat tries again
            pass

    def _heart(self) -> None:
        period = max(0.05, min(5.0, self.cluster.peer_timeout_s / 10))
        count = 0
        while not self._stopped.wait(period):
            count += 1
            self._beat(count)

    def close(self) -> None:
        """Stop this process's heartbeat (its peers then count it lost if they wait for it)."""
        self._stopped.set()

    def _watch(self, peers):
        """A check that raises :class:`PeerLost` for the first of ``peers`` whose heartbeat
        has not changed for the peer timeout (time measured here: no clock is shared)."""
        seen = {p: (None, time.monotonic()) for p in peers}
        timeout = self.cluster.peer_timeout_s

        def check(waiting_for):
            now = time.monotonic()
            for p in waiting_for:
                try:
                    beat = (self._alive / str(p)).read_text()
                except OSError:
                    beat = None
                last, since = seen[p]
                if beat != last:
                    seen[p] = (beat, now)
                elif now - since > timeout:
                    raise PeerLost(p, self.cluster.num_processes,
                                   f"no heartbeat for {timeout:g} s")
        return check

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
        """Wait until every process has reached the barrier ``name``, as long as those it
        waits for are alive (:class:`PeerLost` otherwise); ``timeout_s``: wait at most that
        long in all (:class:`BarrierTimeout`)."""
        folder = self.root / "barrier"
        folder.mkdir(parents=True, exist_ok=True)
        atomic_write_text(folder / f"{name}.{self.cluster.process_id}", "")
        paths = {p: folder / f"{name}.{p}" for p in range(self.cluster.num_processes)}
        watch = self._watch([p for p in paths if p != self.cluster.process_id])

        def arrived():
            missing = [p for p, path in paths.items() if not path.exists()]
            watch(missing)
            return not missing

        _poll(arrived, float("inf") if timeout_s is None else timeout_s,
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
        _poll(acknowledge, timeout_s, "")
    except BarrierTimeout:
        raise PeerLost(min(waiting), num_processes,
                       f"processes {sorted(waiting)} did not join within {timeout_s:g} s: "
                       f"start one per id with the same sweep and the output folder "
                       f"{folder.parent.parent} on a shared file system") from None
    return token


def _join_session(folder: Path, process_id: int, num_processes: int, timeout_s: float) -> str:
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
        return _poll(acknowledged, timeout_s, "")
    except BarrierTimeout:
        raise PeerLost(0, num_processes,
                       f"process {process_id} found no process 0 answering within "
                       f"{timeout_s:g} s: start it with the same sweep and the output folder "
                       f"{folder.parent.parent} on a shared file system") from None


def coordinator_address(text: str) -> str:
    """``HOST:PORT`` of process 0's coordination service, checked (the host resolves, the port
    is an integer in [1, 65535]) before ``jax.distributed`` is joined: a bad address is one
    line, not an abort of the process."""
    host, sep, port = text.rpartition(":")
    accepted = "HOST:PORT, a host name or address that resolves and a port in [1, 65535]"
    if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise InputError("coordinator", accepted, text)
    try:
        socket.getaddrinfo(host.strip("[]"), int(port))
    except (OSError, UnicodeError) as exc:
        raise InputError("coordinator", accepted, f"{text} ({exc})") from None
    return text


def connect_cluster(coordinator: str | None = None, num_processes: int | None = None,
                    process_id: int | None = None, *, folder: str | os.PathLike | None = None,
                    peer_timeout_s: float = PEER_TIMEOUT_S) -> Cluster:
    """Join the ``jax.distributed`` cluster of a multi-process sweep.

    Arguments left None come from the environment: ``JAX_COORDINATOR_ADDRESS`` (host:port of
    process 0's coordination service), ``JAX_NUM_PROCESSES``, ``JAX_PROCESS_ID``, else from
    what :func:`jax.distributed.initialize` detects by itself (Slurm, Open MPI, Cloud TPU...).
    When ``jax.distributed`` is already initialised, its cluster is used. Call this before
    any JAX computation: :func:`jax.distributed.initialize` refuses to run once JAX's backend
    exists. If it does exist already, the explicit process id and count (flags or environment)
    are used without ``jax.distributed`` (the sweep's claims and barriers are files; a note
    says so on stderr); without them that is an input error.

    ``folder`` (the sweep's ``OUT/chunks/cluster``) with an explicit id and count: the
    processes meet there first (the session of the module doc), so that a missing peer is
    :class:`PeerLost` after ``peer_timeout_s`` rather than an abort inside
    ``jax.distributed``. JAX's recoverable mode is turned on (``jax_enable_recoverability``:
    a task that dies does not terminate the others), and every process other than 0 leaves
    ``jax.distributed`` once its backend knows its place (nothing the sweep runs spans two
    processes), so that process 0 dying does not terminate it either: each survivor then
    learns of the loss from the heartbeats and ends with one line.
    """
    import math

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

    if not (isinstance(peer_timeout_s, (int, float)) and math.isfinite(peer_timeout_s)
            and peer_timeout_s > 0):
        raise InputError("peer-timeout", "a number of seconds > 0", peer_timeout_s)
    if jax.distributed.is_initialized():
        return Cluster(jax.process_index(), jax.process_count(), jax_distributed=True,
                       peer_timeout_s=peer_timeout_s)
    coordinator = coordinator or os.environ.get("JAX_COORDINATOR_ADDRESS") or None
    num_processes = env_int("JAX_NUM_PROCESSES", num_processes)
    process_id = env_int("JAX_PROCESS_ID", process_id)
    if num_processes is not None and num_processes < 1:
        raise InputError("num-processes", "an integer >= 1", num_processes)
    if process_id is not None and num_processes is not None and not (
            0 <= process_id < num_processes):
        raise InputError("process-id", f"an integer in [0, {num_processes})", process_id)
    if num_processes == 1:
        return Cluster(0, 1, peer_timeout_s=peer_timeout_s)
    if coordinator is not None:
        coordinator_address(coordinator)
    joined = None
    if folder is not None and num_processes is not None and process_id is not None:
        joined = Cluster(process_id, num_processes,
                         peer_timeout_s=peer_timeout_s).session(Path(folder))
    accepted = ("a coordinator address, the number of processes and this process's id "
                "(flags, JAX_COORDINATOR_ADDRESS / JAX_NUM_PROCESSES / JAX_PROCESS_ID, or a "
                "cluster jax detects)")
    jax.config.update("jax_enable_recoverability", True)
    try:
        jax.distributed.initialize(coordinator_address=coordinator,
                                   num_processes=num_processes, process_id=process_id,
                                   initialization_timeout=max(1, math.ceil(peer_timeout_s)),
                                   heartbeat_timeout_seconds=max(10, math.ceil(
                                       2 * peer_timeout_s)))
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
        return _with_session(Cluster(process_id, num_processes, jax_distributed=False,
                                     peer_timeout_s=peer_timeout_s), joined)
    cluster = Cluster(jax.process_index(), jax.process_count(), jax_distributed=True,
                      peer_timeout_s=peer_timeout_s)  # (the backend spans the processes now)
    if cluster.process_id != 0:
        jax.distributed.shutdown()  # (recoverable: no barrier) process 0 may now die alone
    else:
        atexit.register(jax.distributed.shutdown)
    return _with_session(cluster, joined)


def _with_session(cluster: Cluster, joined: Session | None) -> Cluster:
    if joined is None:
        return cluster
    cluster = dataclasses.replace(cluster, joined=joined)
    joined.cluster = cluster
    return cluster
