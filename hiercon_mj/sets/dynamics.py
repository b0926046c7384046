"""The middle layer's double integrator and its N-step prediction matrices.

State ``x = (px, py, vx, vy)`` [m, m, m/s, m/s], input ``u = (Δvx, Δvy)`` [m/s per step], period ``T`` [s]::

    x[k+1] = A x[k] + B u[k],   A = [[I, T I], [0, I]],   B = [[0], [I]]
"""

from __future__ import annotations

import numpy as np


def double_integrator(period: float) -> tuple[np.ndarray, np.ndarray]:
    """``(A (4, 4), B (4, 2))`` for period ``period`` [s].

    Raises:
        ValueError: non-positive period.
    """
    if not period > 0:
        raise ValueError(f"`period` must be positive, got {period!r}")
    A = np.eye(4)
    A[0, 2] = A[1, 3] = period
    B = np.zeros((4, 2))
    B[2, 0] = B[3, 1] = 1.0
    return A, B


def prediction_matrices(period: float, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """``(Phi (N+1, 4, 4), Gamma (N+1, 4, 2N))`` with ``x[k] = Phi[k] x[0] + Gamma[k] U``.

    ``U = (u[0], ..., u[N-1])`` stacked, shape ``(2N,)``.

    Raises:
        ValueError: ``horizon < 1``.
    """
    if horizon < 1:
        raise ValueError(f"`horizon` must be at least 1, got {horizon!r}")
    A, B = double_integrator(period)
    N = horizon
    Phi = np.zeros((N + 1, 4, 4))
    Gamma = np.zeros((N + 1, 4, 2 * N))
    Phi[0] = np.eye(4)
    for k in range(N):
        Phi[k + 1] = A @ Phi[k]
        Gamma[k + 1] = A @ Gamma[k]
        Gamma[k + 1][:, 2 * k : 2 * k + 2] += B
    return Phi, Gamma
