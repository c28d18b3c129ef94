"""JAX configuration that every verdict depends on: float64, and one host device per core.

Imported first by ``etverify/__init__``. On CPU, XLA runs batched loops faster as several host
devices (one per core, sharded with shard_map) than as one device using its own threads, so
unless JAX's backends already exist or the user chose a device count (``XLA_FLAGS``'s
``--xla_force_host_platform_device_count``, ``JAX_NUM_CPU_DEVICES`` or the
``jax_num_cpu_devices`` option), we ask for as many CPU devices as there are cores. Only the
backend's creation reads this, so the order of imports does not matter.
"""

from __future__ import annotations

import os

import jax

jax.config.update("jax_enable_x64", True)


def _backends_exist() -> bool:
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):  # private API moved: assume the worst
        return True


def _use_every_core() -> None:
    chosen = ("xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", "")
              or os.environ.get("JAX_NUM_CPU_DEVICES")
              or getattr(jax.config, "jax_num_cpu_devices", -1) not in (-1, None))
    if chosen or _backends_exist():
        return
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    jax.config.update("jax_num_cpu_devices", max(1, int(cores or 1)))


_use_every_core()
