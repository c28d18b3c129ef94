"""The test suite's JAX set-up: what the command line does before any computation."""

import os

import etverify

# The commands keep JAX's persistent compilation cache in the user's folder; the tests (the
# in-process command lines and the child processes) leave that off, so that a run reads and
# writes nothing outside its own folders (the run's own cache: pytest_configure below).
os.environ.setdefault("ETVERIFY_COMPILE_CACHE", "0")
etverify.configure()


def pytest_configure(config):
    """One JAX compilation cache for the run, in a temporary folder of its own that its
    workers share, so that a kernel several tests build alike compiles once per run (the
    kept-kernel store stays off: ``ETVERIFY_COMPILE_CACHE=0``; child processes keep no cache)."""
    if hasattr(config, "workerinput"):  # a worker: the controller chose the folder
        folder = os.environ.get("ETVERIFY_TEST_JAX_CACHE")
    else:
        import tempfile

        folder = tempfile.mkdtemp(prefix="etverify-test-jax-cache-")
        os.environ["ETVERIFY_TEST_JAX_CACHE"] = folder
        config._etverify_jax_cache = folder
    if folder:
        import jax
        from jax.experimental.compilation_cache import compilation_cache

        jax.config.update("jax_compilation_cache_dir", folder)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        compilation_cache.reset_cache()


def pytest_unconfigure(config):
    folder = getattr(config, "_etverify_jax_cache", None)
    if folder:
        import shutil

        shutil.rmtree(folder, ignore_errors=True)
