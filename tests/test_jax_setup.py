"""etverify's JAX settings (etverify/_jax_setup.py), each in a fresh interpreter: they are read
only when JAX's backends are created."""

from __future__ import annotations

import json
import os
import subprocess
import sys

PROBE = ("import json, jax, etverify; print(json.dumps({'x64': jax.config.jax_enable_x64, "
         "'devices': len(jax.devices())}))")


def _settings(**env_changes):
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_NUM_CPU_DEVICES")}
    env.update(env_changes, JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True,
                         timeout=120, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_defaults_are_float64_and_one_device_per_core():
    got = _settings()
    assert got["x64"] is True
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    assert got["devices"] == cores


def test_the_users_device_count_is_kept():
    assert _settings(XLA_FLAGS="--xla_force_host_platform_device_count=3")["devices"] == 3
    assert _settings(JAX_NUM_CPU_DEVICES="1")["devices"] == 1
