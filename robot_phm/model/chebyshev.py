"""Chebyshev basis of the joint-error functions, on a joint angle normalised to [-1, 1].

Outside [-1, 1] (a joint beyond the range the model was fitted on) a Chebyshev series grows
like (2u)^k / 2: an order-2 term fitted on part of a joint's range extrapolates as a parabola.
The model therefore holds each error function at its value at the nearest edge of its range
(`held`): bounded wherever the arm goes, continuous at the edge; the uncertainty that holding
adds is stated separately (model.extrapolation). Measured against reverting to the range's
mean beyond the edge (`robot-phm bench generalization`): holding predicted the whole joint
space better or alike.
"""

from __future__ import annotations

import numpy as np
from numpy.polynomial import chebyshev


def normalise(theta, mid, half) -> np.ndarray:
    """Return u = (theta - mid) / half: the joint angle (rad) mapped onto [-1, 1] over its range."""
    return (np.asarray(theta, dtype=float) - mid) / half


def held(u) -> np.ndarray:
    """Return u clipped to [-1, 1]: where the model evaluates a joint beyond its range."""
    return np.clip(np.asarray(u, dtype=float), -1.0, 1.0)


def basis(u, order: int) -> np.ndarray:
    """Return T_0(u) .. T_K(u), shape (..., K+1), for u of any shape (...)."""
    return chebyshev.chebvander(np.asarray(u, dtype=float), order)


def held_basis(u, order: int) -> np.ndarray:
    """Return the basis (..., K+1) of the model's error functions: T_k at `held(u)`."""
    return basis(held(u), order)


def basis_derivative(u, order: int) -> np.ndarray:
    """Return dT_k/du for k = 0..K, shape (..., K+1)."""
    u = np.asarray(u, dtype=float)
    if order == 0:
        return np.zeros(u.shape + (1,))
    # Row k of the derivative matrix holds the Chebyshev coefficients of T_k'.
    derivative = chebyshev.chebder(np.eye(order + 1), axis=1)        # (K+1, K)
    return chebyshev.chebvander(u, order - 1) @ derivative.T


def held_basis_derivative(u, order: int) -> np.ndarray:
    """Return d/du of `held_basis` (..., K+1): zero where u lies outside [-1, 1]."""
    u = np.asarray(u, dtype=float)
    inside = (np.abs(u) <= 1.0)[..., None]
    return np.where(inside, basis_derivative(held(u), order), 0.0)
