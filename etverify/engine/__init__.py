"""The rollout engine: the event-triggered closed loop simulated as jitted, vmapped lanes of a
``lax.while_loop`` (RK4 steps, events located to ``event_tol``), sharded over the devices.
"""

from etverify.engine._config import L_POLICIES, EngineConfig, Rollout
from etverify.engine._driver import (
    constant_L_event_buffer,
    default_chunk,
    simulate,
    trace_length_for,
)
from etverify.engine._integrators import rk4_step

__all__ = [
    "EngineConfig",
    "L_POLICIES",
    "Rollout",
    "constant_L_event_buffer",
    "default_chunk",
    "rk4_step",
    "simulate",
    "trace_length_for",
]
