"""Multi-process sweeps: joining a ``jax.distributed`` cluster and sharing chunks over it."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

from etverify.errors import InputError


@dataclass
class Cluster:
    """This process's place in a multi-process (``jax.distributed``) sweep.

    Every process runs the same sweep with the same output folder (a shared file system):
    each simulates the chunks it claims from a counter of the coordination service, writing
    them to ``OUT/chunks/``; after a barrier, process 0 reads every chunk back (computing any
    that is missing) and writes the outputs. The chunks are the same as in a one-process run,
    so the outputs are identical."""

    process_id: int
    num_processes: int
    client: Any = None
    timeout_s: float = 7 * 24 * 3600.0
    prefix: str = "etverify-sweep"

    def barrier(self, name: str) -> None:
        self.client.wait_at_barrier(f"{self.prefix}/{name}", int(self.timeout_s * 1000))

    def claim(self, stage: str) -> int:
        """The next chunk index of ``stage`` (0, 1, ... over all processes together)."""
        return int(self.client.key_value_increment(f"{self.prefix}/{stage}", 1)) - 1


def connect_cluster(coordinator: str | None = None, num_processes: int | None = None,
                    process_id: int | None = None) -> Cluster:
    """Join the ``jax.distributed`` cluster of a multi-process sweep.

    Arguments left None come from the environment: ``JAX_COORDINATOR_ADDRESS`` (host:port of
    process 0's coordination service), ``JAX_NUM_PROCESSES``, ``JAX_PROCESS_ID``, else from
    what ``jax.distributed.initialize`` detects by itself (Slurm, Open MPI, Cloud TPU...).
    When ``jax.distributed.initialize`` was already called, its cluster is used.

    Each process simulates on its own devices (``jax.local_devices()``): the chunks are
    independent, no computation spans two processes. ``etverify`` runs JAX at import, so the
    backend of a command-line process is already local: then only the coordination service of
    ``jax.distributed`` is started (the same ``jax.distributed`` state and arguments).
    """
    import atexit

    import jax

    try:
        from jax._src import distributed as jdist
        from jax._src import xla_bridge
    except ImportError as exc:  # pragma: no cover - JAX moved its internals
        raise RuntimeError(f"this JAX has no jax.distributed state: {exc}") from None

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

    coordinator = coordinator or os.environ.get("JAX_COORDINATOR_ADDRESS") or None
    num_processes = env_int("JAX_NUM_PROCESSES", num_processes)
    process_id = env_int("JAX_PROCESS_ID", process_id)
    if num_processes is not None and num_processes < 1:
        raise InputError("num-processes", "an integer >= 1", num_processes)
    if process_id is not None and num_processes is not None and not (
            0 <= process_id < num_processes):
        raise InputError("process-id", f"an integer in [0, {num_processes})", process_id)
    state = jdist.global_state
    if state.client is None:
        if num_processes == 1:
            return Cluster(0, 1)
        kwargs = dict(coordinator_address=coordinator, num_processes=num_processes,
                      process_id=process_id)
        try:
            if not xla_bridge.backends_are_initialized():
                jax.distributed.initialize(**kwargs)
            else:
                state.initialize(**kwargs)  # the coordination service only
                atexit.register(jax.distributed.shutdown)
        except (ValueError, TypeError) as exc:
            raise InputError("distributed", "a coordinator address, the number of processes "
                             "and this process's id (flags, JAX_COORDINATOR_ADDRESS / "
                             "JAX_NUM_PROCESSES / JAX_PROCESS_ID, or a cluster jax detects)",
                             str(exc)) from None
    if len(jax.devices()) != len(jax.local_devices()):
        _engine_on_local_devices()
    return Cluster(int(state.process_id), int(state.num_processes), state.client)


class _LocalDevicesJax:
    """``jax`` as the engine sees it in a multi-process run whose backend spans the cluster:
    ``devices()`` is this process's devices (the engine shards each chunk over
    ``jax.devices()``; a chunk must stay on this process's devices)."""

    def __init__(self, module):
        self._module = module

    def devices(self, *args, **kwargs):
        return self._module.local_devices(*args, **kwargs)

    def __getattr__(self, name):
        return getattr(self._module, name)


def _engine_on_local_devices() -> None:
    # Needed only when jax.distributed.initialize ran before the backend existed; with
    # jax.local_devices() in engine.simulate / engine._compiled this would go.
    from etverify import engine

    if not isinstance(engine.jax, _LocalDevicesJax):
        engine.jax = _LocalDevicesJax(engine.jax)
