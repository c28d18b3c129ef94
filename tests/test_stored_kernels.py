"""Kernels kept on disk across runs: keys that change with what a kernel is traced from (and
only with that), files that load in place of a trace, and a loaded kernel that computes what
a fresh one does."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from etverify import _config, _stored_kernels
from etverify._cache import clear_caches
from etverify._stored_kernels import content_key
from etverify.problem._loader import load_problem


@pytest.fixture
def store(tmp_path, monkeypatch):
    monkeypatch.setattr(_stored_kernels, "store_dir", lambda: str(tmp_path))
    return tmp_path


@pytest.fixture(scope="module")
def spring():
    return load_problem("spring")


def test_the_key_follows_the_functions_a_kernel_traces_not_the_claim(store, spring):
    key = content_key("kernel", spring)
    assert key is not None and key == content_key("kernel", spring)
    assert content_key("another kernel", spring) != key
    # r, sigma and the claimed L are not inputs of a problem's kernels ...
    assert content_key("kernel", spring.replace(r=0.02, sigma=0.5)) == key
    # ... but they are of a kernel built from the whole problem
    whole = content_key("kernel", spring, whole_problem=True)
    assert whole not in (None, key)
    assert content_key("kernel", spring.replace(r=0.02), whole_problem=True) != whole
    assert content_key("kernel", spring.replace(sigma=0.5), whole_problem=True) != whole
    # a plant that differs in one constant
    plant = spring.plant
    assert content_key("kernel", spring.replace(
        plant=lambda x, u: plant(x, u) * 1.0000001)) != key
    # the reference and plain values are part of it
    case1, case2 = spring.references["case1"], spring.references["case2"]
    k1 = content_key("kernel", spring, case1)
    k2 = content_key("kernel", spring, case2)  # a reference with jumps (switch, next mode)
    assert k1 not in (None, key) and k2 not in (None, k1)
    assert content_key("kernel", spring, case1, "box", True) != \
        content_key("kernel", spring, case1, "ball", True)


def test_constants_a_function_closes_over_are_read_by_value(store, spring):
    def plant_with(gain):
        gain = np.asarray(gain, np.float64)
        return lambda x, u: spring.plant(x, u) + gain * x

    a = content_key("kernel", spring.replace(plant=plant_with([0.0, 1e-9])))
    b = content_key("kernel", spring.replace(plant=plant_with([0.0, 2e-9])))
    c = content_key("kernel", spring.replace(plant=plant_with([0.0, 1e-9])))
    assert None not in (a, b) and a != b and a == c


def test_a_custom_derivative_rule_is_part_of_the_key(store, spring):
    def controller_with(slope):
        @jax.custom_jvp
        def soft(x):
            return jnp.tanh(x)

        soft.defjvp(lambda p, t: (soft(p[0]), slope * t[0]))
        return lambda zeta: spring.controller(zeta) + 0.0 * soft(zeta[0])

    one = content_key("kernel", spring.replace(controller=controller_with(1.0)))
    two = content_key("kernel", spring.replace(controller=controller_with(2.0)))
    assert None not in (one, two) and one != two


def test_no_key_for_a_function_that_cannot_be_traced(store, spring):
    def branching(zeta):  # a Python branch on a value: untraceable
        return spring.controller(zeta) if float(zeta[0]) > 0 else -spring.controller(zeta)

    assert content_key("kernel", spring.replace(controller=branching)) is None


def test_a_kept_kernel_is_loaded_instead_of_traced(store):
    traced = []

    def double(x):
        traced.append("double")
        return 2.0 * x + 1.0

    def other(x):  # another body under the same key: what runs tells which was used
        traced.append("other")
        return 0.0 * x

    x = jnp.arange(3.0)
    np.testing.assert_array_equal(_config.kept_jit(double, keep="k")(x), 2.0 * x + 1.0)
    assert traced == ["double"] and len(list(store.glob("*.kernel"))) == 1
    loaded = _config.kept_jit(other, keep="k")
    np.testing.assert_array_equal(loaded(x), 2.0 * x + 1.0)
    assert traced == ["double"]
    # another signature is another file: traced
    np.testing.assert_array_equal(loaded(jnp.arange(4.0)), np.zeros(4))
    assert traced == ["double", "other"] and len(list(store.glob("*.kernel"))) == 2
    # another key: traced
    np.testing.assert_array_equal(_config.kept_jit(other, keep="k2")(x), np.zeros(3))
    # no key: nothing kept
    _config.kept_jit(double)(jnp.arange(5.0))
    assert len(list(store.glob("*.kernel"))) == 3


def test_float64_and_xla_flags_are_part_of_a_file_key(monkeypatch):
    import os

    flags = os.environ.get("XLA_FLAGS", "")
    base = _stored_kernels._file_key("k", "signature", {})
    monkeypatch.setenv("XLA_FLAGS", flags + " --xla_cpu_enable_fast_math=true")
    assert _stored_kernels._file_key("k", "signature", {}) != base
    monkeypatch.setenv("XLA_FLAGS", flags)
    assert _stored_kernels._file_key("k", "signature", {}) == base
    with jax.enable_x64(False):
        assert _stored_kernels._file_key("k", "signature", {}) != base


def test_a_file_that_does_not_load_is_traced_again_and_rewritten(store):
    x = jnp.arange(3.0)
    _config.kept_jit(lambda v: v + 1.0, keep="k")(x)
    (path,) = store.glob("*.kernel")
    path.write_bytes(b"not a kernel")
    np.testing.assert_array_equal(_config.kept_jit(lambda v: v - 1.0, keep="k")(x), x - 1.0)
    np.testing.assert_array_equal(_config.kept_jit(lambda v: v * 7.0, keep="k")(x), x - 1.0)
    assert not list(store.glob("*.part"))


def test_nothing_is_kept_while_the_cache_is_off(monkeypatch, spring):
    monkeypatch.setenv("ETVERIFY_COMPILE_CACHE", "0")
    assert _stored_kernels.store_dir() is None
    assert content_key("kernel", spring) is None  # no key traced for a store that is off
    compiled = jax.jit(lambda v: v + 1.0).trace(jnp.arange(3.0)).lower().compile()
    assert _stored_kernels.save("k", "signature", {}, compiled) is False
    assert _stored_kernels.load("k", "signature", {}) is None
    f = _config.kept_jit(lambda v: v + 1.0, keep="k")
    np.testing.assert_array_equal(f(jnp.arange(3.0)), jnp.arange(3.0) + 1.0)


def test_the_folder_is_bounded_least_recently_used_out(store, monkeypatch):
    import os

    for i in range(3):
        _config.kept_jit(lambda v: v + 1.0, keep=f"k{i}")(jnp.arange(3.0))
    files = sorted(store.glob("*.kernel"), key=lambda p: p.stat().st_mtime)
    for age, path in enumerate(files):
        os.utime(path, (1000.0 + age, 1000.0 + age))
    size = files[0].stat().st_size
    monkeypatch.setattr(_stored_kernels, "MAX_BYTES", 3 * size)
    _config.kept_jit(lambda v: v + 1.0, keep="k3")(jnp.arange(3.0))
    left = set(store.glob("*.kernel"))
    assert files[0] not in left and files[1] in left and len(left) == 3


def test_a_loaded_interval_kernel_computes_what_a_fresh_one_does(store, spring, monkeypatch):
    from etverify.bounds._constants import _G0_upper

    case2 = spring.references["case2"]
    fresh = _G0_upper(spring, case2)
    assert len(list(store.glob("*.kernel"))) == 1
    loads = []
    real_load = _stored_kernels.load
    monkeypatch.setattr(_stored_kernels, "load",
                        lambda *a: loads.append(real_load(*a)) or loads[-1])
    clear_caches()  # the in-memory kernels gone: the next call finds the file
    assert _G0_upper(spring, case2) == fresh
    assert len(loads) == 1 and loads[0] is not None


_ACROSS_RUNS = """
import glob, os, sys
import jax, jax.numpy as jnp, numpy as np
import etverify
from etverify import _config, _stored_kernels
etverify.configure(compile_cache=sys.argv[1])
step = sys.argv[2]

def f(x):
    return jnp.sin(x) * 2.0 + jnp.cumsum(x ** 2)

x = jnp.linspace(0.0, 1.0, 64)
folder = _stored_kernels.store_dir()
forged_runs = None
if step in ("drop", "prime", "forge"):
    for path in glob.glob(os.path.join(folder, "*.kernel")):
        os.unlink(path)
if step in ("prime", "forge"):  # plain jit: the second process gets it from JAX's cache
    compiled = jax.jit(f).trace(x).lower().compile()
    if step == "prime":
        sys.exit()
    sig = (jax.tree.flatten(((x,), {}))[1], (jax.typeof(x),))  # kept_jit's signature
    _stored_kernels.save("k", sig, {}, compiled)
    try:
        jax.block_until_ready(_stored_kernels.load("k", sig, {})(x))
        forged_runs = True
    except jax.errors.JaxRuntimeError:
        forged_runs = False
out = np.asarray(_config.kept_jit(f, keep="k")(x))
right = bool(np.allclose(out, np.sin(np.asarray(x)) * 2 + np.cumsum(np.asarray(x) ** 2),
                         rtol=1e-12))
print(len(glob.glob(os.path.join(folder, "*.kernel"))), right, forged_runs)
"""


def test_what_jax_s_cache_answered_is_not_kept_and_a_kept_file_that_does_not_run_is_dropped(
        tmp_path):
    """Across processes (JAX's persistent cache answers a later process, not the same one):
    XLA:CPU serializes an executable that JAX's cache returned without its object code, a
    copy that loads and then fails to run. Such an executable is never kept; and a kept file
    that loads but does not run is dropped and the kernel compiled afresh."""
    import os
    import subprocess
    import sys

    script = tmp_path / "across_runs.py"
    script.write_text(_ACROSS_RUNS)
    cache = tmp_path / "cache"

    env = {k: v for k, v in os.environ.items()
           if k not in ("ETVERIFY_COMPILE_CACHE", "JAX_COMPILATION_CACHE_DIR")}

    def run(step):
        out = subprocess.run([sys.executable, str(script), str(cache), step], env=env,
                             capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, out.stderr[-2000:]
        if step == "prime":
            return None
        kept, right, forged_runs = out.stdout.split()
        return int(kept), right == "True", forged_runs

    assert run("fresh") == (1, True, "None")  # compiled, kept
    assert run("fresh") == (1, True, "None")  # loaded
    # the file lost: JAX's cache answers the kept kernel's module; its copy is not written
    assert run("drop") == (0, True, "None")
    run("prime")
    kept, right, forged_runs = run("forge")  # what keeping that copy would have written
    assert right
    if forged_runs == "False":  # as XLA:CPU does today: the file is dropped
        assert kept == 0
    else:
        assert forged_runs == "True" and kept == 1
