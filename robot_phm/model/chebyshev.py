"""Chebyshev basis of the joint-error functions, on a joint angle normalised to [-1, 1]."""

from __future__ import annotations

import numpy as np
from numpy.polynomial import chebyshev


def normalise(theta, mid, half) -> np.ndarray:
    """Return u = (theta - mid) / half: the joint angle (rad) mapped onto [-1, 1] over its range."""
    return (np.asarray(theta, dtype=float) - mid) / half


def basis(u, order: int) -> np.ndarray:
    """Return T_0(u) .. T_K(u), shape (..., K+1), for u of any shape (...)."""
    return chebyshev.chebvander(np.asarray(u, dtype=float), order)


def basis_derivative(u, order: int) -> np.ndarray:
    """Return dT_k/du for k = 0..K, shape (..., K+1)."""
    u = np.asarray(u, dtype=float)
    if order == 0:
        return np.zeros(u.shape + (1,))
    # Row k of the derivative matrix holds the Chebyshev coefficients of T_k'.
    derivative = chebyshev.chebder(np.eye(order + 1), axis=1)        # (K+1, K)
    return chebyshev.chebvander(u, order - 1) @ derivative.T
