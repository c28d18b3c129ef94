"""The test suite's JAX set-up: what the command line does before any computation."""

import os

import etverify

# The commands keep JAX's persistent compilation cache; the tests (the in-process command
# lines and the child processes) leave it off, so that a run reads and writes nothing outside
# the test folders and compiles what it tests.
os.environ.setdefault("ETVERIFY_COMPILE_CACHE", "0")
etverify.configure()
