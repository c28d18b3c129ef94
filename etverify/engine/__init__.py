"""The rollout engine: the event-triggered closed loop simulated as jitted, vmapped lanes of a
``lax.while_loop`` (RK4 steps, events located to ``event_tol``), sharded over the devices.
"""

from ._config import L_POLICIES as L_POLICIES
from ._config import EngineConfig as EngineConfig
from ._config import Rollout as Rollout
from ._driver import constant_L_event_buffer as constant_L_event_buffer
from ._driver import default_chunk as default_chunk
from ._driver import simulate as simulate
from ._driver import trace_length_for as trace_length_for
from ._integrators import rk4_step as rk4_step

__all__ = [
    "constant_L_event_buffer",
    "default_chunk",
    "EngineConfig",
    "L_POLICIES",
    "rk4_step",
    "Rollout",
    "simulate",
    "trace_length_for",
]
