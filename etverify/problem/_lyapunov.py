"""Quadratic Lyapunov data (section sec:sim) and the trigger weight scale of quadratic data."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from etverify.errors import InputError
from etverify.problem._sums import ordered_sum
from etverify.problem._types import Lyapunov


def trigger_weight_scale(lyapunov: Lyapunov, sigma: float) -> float:
    """The scale ``w`` with ``W_i = w L_i`` for quadratic data, where ``beta(s) s / alpha3(s)``
    is constant: eqn:trig_con then reads ``W_i^T |e| >= ||xt||`` (the paper's
    ``W_i = 2 ||P B|| L_i / (sigma a)``)."""
    with jax.ensure_compile_time_eval():
        return float(lyapunov.beta(1.0) / (sigma * lyapunov.alpha3(1.0)))


def solve_lyapunov(A: np.ndarray, H: np.ndarray) -> np.ndarray:
    """Solve ``P A + A^T P = -H`` for symmetric ``P`` (Kronecker form; small ``n`` only)."""
    A = np.asarray(A, dtype=np.float64)
    H = np.asarray(H, dtype=np.float64)
    n = A.shape[0]
    eye = np.eye(n)
    # vec(P A) = (A^T kron I) vec(P), vec(A^T P) = (I kron A^T) vec(P), column-major vec.
    M = np.kron(A.T, eye) + np.kron(eye, A.T)
    P = np.linalg.solve(M, -H.reshape(-1, order="F")).reshape(n, n, order="F")
    return 0.5 * (P + P.T)


def quadratic_lyapunov(A_tilde, H, B, field_name: str = "gain K") -> Lyapunov:
    """Quadratic Lyapunov data ``V = xt^T P xt`` with ``P A~ + A~^T P = -H`` (section sec:sim).

    ``alpha1 = lambda_min(P) s^2``, ``alpha2 = lambda_max(P) s^2``, ``alpha3 = a s^2`` with
    ``a = lambda_min(H)``, and ``beta(s) = 2 ||Pi_B P|| s`` for a plant affine in ``u`` with
    the constant input matrix ``B``, ``Pi_B`` the orthogonal projector on its range: a change
    of the held control moves the plant's rate along ``range(B)`` only, so eqn:beta as the
    trigger uses it (``|dV/dxt . Df| <= beta ||Df||``, with ``L`` bounding ``||Df||``) needs
    only the part of ``dV/dxt = 2 P xt`` in that range. For a ``B`` with orthonormal columns
    (the spring's ``[0; 1]``) this is the paper's ``2 ||P B|| s``; ``2 ||P B|| s`` itself would
    be too small for a ``B`` shorter than 1 (``B = [0; 0.5]`` halves it) and larger than
    needed for a longer one, since ``||Df|| = ||B du||`` carries ``B``'s length. Raises
    :class:`InputError` when ``A~`` is not Hurwitz, because then ``P`` is not positive
    definite.
    """
    A_tilde = np.asarray(A_tilde, dtype=np.float64)
    H = np.asarray(H, dtype=np.float64)
    B = np.asarray(B, dtype=np.float64).reshape(A_tilde.shape[0], -1)
    eig_A = np.linalg.eigvals(A_tilde)
    if not np.all(eig_A.real < 0):
        raise InputError(
            field_name,
            "a value making A + B K Hurwitz (all eigenvalues with negative real part), "
            "so that P is positive definite",
            f"eigenvalues {np.round(eig_A, 6).tolist()}",
        )
    eig_H = np.linalg.eigvalsh(0.5 * (H + H.T))
    if not np.all(eig_H > 0):
        raise InputError("H", "a symmetric positive definite matrix", eig_H.tolist())
    P = solve_lyapunov(A_tilde, H)
    eig_P = np.linalg.eigvalsh(P)
    if not np.all(eig_P > 0):
        raise InputError(field_name, "a Hurwitz closed loop (P positive definite)", eig_P.tolist())
    lam_min, lam_max = float(eig_P[0]), float(eig_P[-1])
    a = float(eig_H[0])
    basis, singular, _ = np.linalg.svd(B, full_matrices=False)
    basis = basis[:, singular > 1e-12 * max(float(singular.max(initial=0.0)), 1e-300)]
    pb_norm = float(np.linalg.norm(basis.T @ P, 2)) if basis.size else 0.0  # ||Pi_B P||

    return Lyapunov(
        V=lambda xt: ordered_sum(ordered_sum(xt[:, None] * P * xt[None, :])),  # P: numpy, no
        # JAX array at definition time (a problem is defined before JAX is configured)
        alpha1=lambda s: lam_min * s**2,
        alpha2=lambda s: lam_max * s**2,
        alpha3=lambda s: a * s**2,
        beta=lambda s: 2.0 * pb_norm * s,
        alpha1_inv=lambda y: jnp.sqrt(y / lam_min),
        alpha2_inv=lambda y: jnp.sqrt(y / lam_max),
        P=P,
        H=H,
        a=a,
    )
