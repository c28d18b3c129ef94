"""The test suite's JAX set-up: what the command line does before any computation."""

import etverify

etverify.configure()
