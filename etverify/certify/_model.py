"""The closed loop as certify encloses it, in ``z = (xt, xd, w)`` (:mod:`etverify.loop`)."""

from __future__ import annotations

from etverify.bounds._interpreter import natural_inclusion
from etverify.loop import ClosedLoop

# ================================================================ the model in z = (xt, xd, w)


class _Model:
    """Natural interval inclusions of the held-control flow ``z'``, ``gamma(xi)``, ``xi'`` (in
    coordinates ``z = [xt; xd; w]``), the static rule's threshold and ``L(R)``."""

    def __init__(self, problem, reference):
        loop = ClosedLoop(problem, reference)
        self.loop = loop
        self.zdot = natural_inclusion(loop.flow_z)
        self.threshold = natural_inclusion(lambda s: loop.trigger.threshold(s))
        self.control = natural_inclusion(loop.control_z)
        self.xi_dot = natural_inclusion(loop.xi_rate_z)
        self.lipschitz = natural_inclusion(lambda R: problem.lipschitz(R))
