"""etverify's JAX set-up (etverify/_config.py), each case in a fresh interpreter: importing
etverify changes nothing in JAX, and ``etverify.configure()`` sets float64 and the devices."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

PROBE = ("import json, jax, etverify; {before}"
         "print(json.dumps({{'x64': jax.config.jax_enable_x64, 'devices': len(jax.devices())}}))")


def _run(code: str, **env_changes) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_NUM_CPU_DEVICES",
                                                            "JAX_ENABLE_X64")}
    env.update(env_changes, JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=120, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


def test_import_creates_no_backend_and_changes_no_setting():
    # xla_bridge is private JAX API: used here, in a test, only to observe; never in etverify
    code = ("import json, jax; x64 = jax.config.jax_enable_x64; import etverify, etverify.cli, "
            "etverify.sweep, etverify.certify, etverify.figures, etverify.bounds, "
            "etverify.engine, etverify.problem; from jax._src import xla_bridge; "
            "print(json.dumps({'backends': xla_bridge.backends_are_initialized(), "
            "'x64_changed': jax.config.jax_enable_x64 != x64}))")
    got = _run(code)
    assert got == {"backends": False, "x64_changed": False}


def test_no_private_jax_api_in_the_package():
    root = os.path.join(os.path.dirname(__file__), "..", "etverify")
    hits = []
    for folder, _, files in os.walk(root):
        for name in files:
            if name.endswith(".py"):
                path = os.path.join(folder, name)
                with open(path) as f:
                    if "jax._src" in f.read():
                        hits.append(path)
    assert hits == []


def test_configure_gives_float64_and_one_device_per_core():
    got = _run(PROBE.format(before="etverify.configure(); "))
    assert got == {"x64": True, "devices": _cores()}


@pytest.mark.slow
def test_the_users_device_count_is_kept():
    before = "etverify.configure(); "
    assert _run(PROBE.format(before=before),
                XLA_FLAGS="--xla_force_host_platform_device_count=3")["devices"] == 3
    assert _run(PROBE.format(before=before), JAX_NUM_CPU_DEVICES="1")["devices"] == 1
    assert _run(PROBE.format(before=before + "etverify.configure(cpu_devices=1); "))[
        "devices"] == _cores()  # asked twice: a count already set (by the first call) is kept


def test_configure_after_jax_ran_keeps_the_devices_and_turns_on_float64():
    got = _run(PROBE.format(before="jax.numpy.zeros(1); etverify.configure(); "))
    assert got == {"x64": True, "devices": 1}


@pytest.mark.slow
def test_a_library_entry_point_turns_on_float64():
    code = ("import json, jax, etverify; p = etverify.load_problem('spring'); "
            "ro = etverify.simulate(p, 'case1', [[5.0, -1.0]], [0.0], "
            "etverify.EngineConfig(horizon=0.05)); "
            "print(json.dumps({'x64': jax.config.jax_enable_x64, "
            "'dtype': str(ro.xt_final.dtype)}))")
    assert _run(code) == {"x64": True, "dtype": "float64"}


def _counting_build():
    """A kernel builder that makes a fresh object and counts its calls."""
    built = []

    def build():
        built.append(1)
        return object()

    return built, build


def test_kernels_live_with_their_problem_and_clear_caches_drops_them():
    import gc
    import weakref

    import numpy as np

    import etverify
    from etverify import _cache
    from etverify.bounds import certified_d

    spring = etverify.load_problem("spring")
    copy = spring.replace(sigma=0.5)  # same functions: the same kernels
    built, build = _counting_build()

    a = _cache.problem_kernel("probe", spring, 3, build=build)
    b = _cache.problem_kernel("probe", copy, 3, build=build)
    c = _cache.problem_kernel("probe", spring, 4, build=build)
    assert a is b and a is not c and len(built) == 2
    # an owner is freed with its kernels, even one that refers to it (no global dict holds it)
    owner = type("Owner", (), {})()
    alive = weakref.ref(owner)
    _cache.kernel("probe", owner, build=lambda o=owner: (lambda: o))  # the kernel refers to it
    del owner
    gc.collect()
    assert alive() is None
    # a bound method's __dict__ is its function's, shared by every instance: keyed by instance
    pendulum = etverify.load_problem("pendulum")
    mu_s = _cache.kernel("mu", spring.lyapunov.mu, build=lambda: spring.lyapunov.mu(1.0))
    mu_p = _cache.kernel("mu", pendulum.lyapunov.mu, build=lambda: pendulum.lyapunov.mu(1.0))
    assert float(mu_s) == float(spring.lyapunov.mu(1.0)) != float(mu_p)
    assert float(mu_p) == float(pendulum.lyapunov.mu(1.0))
    assert np.isfinite(certified_d(spring.reference("case1")))
    assert "_etverify_kernels" in vars(spring.reference("case1"))
    etverify.clear_caches()
    assert "_etverify_kernels" not in vars(spring.reference("case1"))
    assert "_etverify_kernels" not in vars(spring.controller)
    assert _cache.problem_kernel("probe", spring, 3, build=build) is not a


def test_forget_drops_one_kernel_and_the_next_request_builds_it_again():
    import etverify
    from etverify import _cache

    spring = etverify.load_problem("spring")
    built, build = _counting_build()
    a = _cache.problem_kernel("probe_forget", spring, 3, build=build)
    other = _cache.problem_kernel("probe_forget", spring, 4, build=build)
    _cache.forget_problem_kernel("probe_forget", spring, 3)
    _cache.forget_problem_kernel("probe_forget", spring, 5)  # never built: nothing to drop
    again = _cache.problem_kernel("probe_forget", spring, 3, build=build)
    assert again is not a and len(built) == 3
    assert _cache.problem_kernel("probe_forget", spring, 4, build=build) is other
    # a method's kernel is keyed by its instance (as kernel() keys it)
    mu = spring.lyapunov.mu
    first = _cache.kernel("probe_mu", mu, build=build)
    _cache.forget("probe_mu", mu)
    assert _cache.kernel("probe_mu", mu, build=build) is not first


def test_interval_jit_hands_memory_back_after_each_compile_only(monkeypatch):
    import jax.numpy as jnp

    from etverify import _config

    calls = []
    monkeypatch.setattr(_config, "release_freed_memory", lambda: calls.append(1))
    f = _config.interval_jit(lambda x: x * 2.0)
    assert float(f(jnp.float64(1.5))) == 3.0
    f(jnp.float64(2.0))  # the same shape: no compile
    assert len(calls) == 1
    assert f(jnp.ones(3)).shape == (3,)  # a new shape compiles again
    assert len(calls) == 2
    assert float(f(1.5)) == 3.0  # a Python float (weakly typed): plain jit, its own compile
    assert len(calls) == 3
