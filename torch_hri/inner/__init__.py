"""Inner loop (Sec. 3.3): ABLF-constrained joint tracking with an adaptive RBF compensator.

See ``torch_hri.inner.controllers`` for the forward contract shared by all controllers.
"""

from .barrier import AsymmetricBarrier
from .controllers import (
    PINV_MODES,
    ABLFController,
    AdaptiveNNController,
    InnerController,
    ModelBasedABLF,
    PDController,
    jacobian_transpose_times,
)
from .rbf import CENTRE_LAYOUTS, INPUT_MODES, LAYOUTS, LEAKAGES, GaussianRBF, RBFCompensator, corner_centres, grid_centres
from .saturation import TorqueSaturation

__all__ = [
    "AsymmetricBarrier",
    "ABLFController",
    "AdaptiveNNController",
    "InnerController",
    "ModelBasedABLF",
    "PDController",
    "PINV_MODES",
    "jacobian_transpose_times",
    "GaussianRBF",
    "RBFCompensator",
    "corner_centres",
    "grid_centres",
    "INPUT_MODES",
    "LAYOUTS",
    "CENTRE_LAYOUTS",
    "LEAKAGES",
    "TorqueSaturation",
]
