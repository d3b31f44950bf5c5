"""Where a model is valid, and how much less it knows beyond that.

A model's validity range is, per joint, the span of the angles it was fitted on (its layout's
normalisation range: the data's span + 1 %). Beyond it the error functions are held at the
edge's value (model.chebyshev.held), which keeps them bounded; what holding cannot know is how
the function goes on. The stated extra uncertainty of each error component is the gap between
holding and continuing at the edge's slope, |f'(edge)| x the distance beyond the edge: zero at
the edge, growing linearly with the distance, and zero for a component the data showed no
angle dependence in (a model of order 0 says nothing about angle dependence anywhere).
"""

from __future__ import annotations

import numpy as np

from .layout import ParameterLayout


def beyond_range(layout: ParameterLayout, q) -> np.ndarray:
    """Return how far each joint lies beyond the validity range (N, n) rad, 0 inside."""
    q = np.asarray(q, dtype=float)
    return np.maximum(layout.joint_lower - q, 0.0) + np.maximum(q - layout.joint_upper, 0.0)


def edge_slopes(layout: ParameterLayout, coefficients) -> np.ndarray:
    """Return each error function's slope at the lower and upper edge (n, 6, 2), per rad."""
    k = np.arange(layout.n_terms)
    at_upper = k ** 2                                 # T_k'(1)
    at_lower = (-1.0) ** (k + 1) * k ** 2             # T_k'(-1)
    c = np.asarray(coefficients, dtype=float)
    slopes = np.stack([c @ at_lower, c @ at_upper], axis=-1)     # (n, 6, 2) per unit u
    return slopes / layout.joint_half[:, None, None]


def extrapolation_sigma(layout: ParameterLayout, coefficients, q) -> np.ndarray:
    """Return the extra standard deviation (N, n, 6) of each joint's error components at joints
    q (N, n) rad: |slope at the nearest edge| x distance beyond it (m or rad)."""
    q = np.asarray(q, dtype=float)
    slopes = np.abs(edge_slopes(layout, coefficients))          # (n, 6, 2)
    below = np.maximum(layout.joint_lower - q, 0.0)              # (N, n)
    above = np.maximum(q - layout.joint_upper, 0.0)
    return below[..., None] * slopes[:, :, 0] + above[..., None] * slopes[:, :, 1]


def outside_joints(layout: ParameterLayout, q, joint_names) -> list[dict]:
    """Return, per joint that any row of q (N, n) puts beyond the validity range: its name,
    the rows beyond, the largest distance (rad) and the range (rad)."""
    distance = beyond_range(layout, q)
    out = []
    for j in np.nonzero(np.any(distance > 0, axis=0))[0]:
        out.append({"joint": int(j + 1), "name": joint_names[j],
                    "rows": int(np.count_nonzero(distance[:, j])),
                    "max_beyond_rad": float(distance[:, j].max()),
                    "range_rad": [float(layout.joint_lower[j]), float(layout.joint_upper[j])]})
    return out


def describe_outside(entries: list[dict]) -> list[str]:
    """Return one line per joint of `outside_joints` for people (degrees)."""
    return [f"joint {e['joint']} ({e['name']}): {e['rows']} row(s) beyond the model's range "
            f"[{np.degrees(e['range_rad'][0]):.1f}, {np.degrees(e['range_rad'][1]):.1f}] deg, "
            f"up to {np.degrees(e['max_beyond_rad']):.1f} deg" for e in entries]
