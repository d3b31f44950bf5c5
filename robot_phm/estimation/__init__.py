"""Implicit-loop Gauss-Helmert estimation: the readings, the linearised loop, the LM solver with
its prior, the variance components, the robust loss, identifiability and observability, and the
closed-form start; `estimate` (gauss_helmert.py) runs them in order."""

from .gauss_helmert import EstimationResult, estimate, fit_transforms
from .initial import initial_transforms
from .measurements import (DEFAULT_SIGMA_JOINT, DEFAULT_SIGMA_POSITION, DEFAULT_SIGMA_ROTATION,
                           Measurements)
from .observability import observability_indices
from .solver import PRIOR_SIGMA, cramer_rao_covariance, whitened_jacobian_blocks

__all__ = ["DEFAULT_SIGMA_JOINT", "DEFAULT_SIGMA_POSITION", "DEFAULT_SIGMA_ROTATION",
           "EstimationResult", "Measurements", "PRIOR_SIGMA", "cramer_rao_covariance", "estimate",
           "fit_transforms",
           "initial_transforms", "observability_indices", "whitened_jacobian_blocks"]
