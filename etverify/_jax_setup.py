"""JAX configuration that every verdict depends on: float64, and one host device per core.

Imported first by ``etverify/__init__``. On CPU, XLA runs batched loops faster as several host
devices (one per core, sharded with shard_map) than as one device using its own threads, so
when JAX has not been imported yet we ask for as many host devices as there are cores. A user's
own ``XLA_FLAGS`` setting of the device count is left alone.
"""

from __future__ import annotations

import os
import sys

if "jax" not in sys.modules:
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        os.environ["XLA_FLAGS"] = (
            f"{flags} --xla_force_host_platform_device_count={max(1, int(cores or 1))}".strip()
        )

import jax

jax.config.update("jax_enable_x64", True)
