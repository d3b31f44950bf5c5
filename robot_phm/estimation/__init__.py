"""Implicit-loop Gauss-Helmert estimation, closed-form start, identifiability and observability."""

from .gauss_helmert import (EstimationResult, Measurements, cramer_rao_covariance, estimate,
                            whitened_jacobian_blocks)
from .initial import initial_transforms
from .observability import observability_indices

__all__ = ["EstimationResult", "Measurements", "cramer_rao_covariance", "estimate",
           "initial_transforms", "observability_indices", "whitened_jacobian_blocks"]
