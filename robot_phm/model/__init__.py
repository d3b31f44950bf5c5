"""The joint-error model: Chebyshev joint errors, parameter layout, gauge, loop residual."""

from .error_model import JointErrorModel, LoopResidual, joint_error_twists, loop_residual
from .gauge import gauge_indices, gauge_null_directions, structural_gauge
from .layout import ERROR_COMPONENTS, ParameterLayout, layout_from_data

__all__ = ["ERROR_COMPONENTS", "JointErrorModel", "LoopResidual", "ParameterLayout",
           "gauge_indices", "gauge_null_directions", "joint_error_twists",
           "structural_gauge", "layout_from_data", "loop_residual"]
