"""User problems for the tests: the spring whose controller gain does not match its Lyapunov
data ((A1) fails), and factories that raise. Imports a module beside it (beside_gains.py)."""

import numpy as np
from beside_gains import WRONG_LYAPUNOV_GAIN

from etverify.problem._lyapunov import quadratic_lyapunov
from etverify.problem.spring import A, B, make_spring

_RIGHT = make_spring()
# V from A + B K_wrong, controller with K = (-20, -20): dV/dxt G + alpha3 > 0 somewhere.
MISMATCHED = _RIGHT.replace(
    name="mismatched",
    lyapunov=quadratic_lyapunov(A + np.outer(B, WRONG_LYAPUNOV_GAIN), np.eye(2), B,
                                field_name="K"))


def make(K=(-20.0, -20.0)):
    """A factory: a wrong-length gain raises a plain ValueError from numpy (not an InputError)."""
    K = np.asarray(K, dtype=np.float64)
    return make_spring(K=np.reshape(K, (2,)))


def broken():
    raise RuntimeError("the user's factory fails")
