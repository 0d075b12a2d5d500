"""Inner loop (Sec. 3.3): ABLF-constrained joint tracking with an adaptive RBF compensator.

``torch_hri.inner.contract`` holds the controller contract every controller and wrapper follows
(:class:`ControlModule`, diagnostics :class:`ControlDiag`).
"""

from .barrier import AsymmetricBarrier
from .contract import DIAG_FIELDS, ControlDiag, ControlModule, diag_with
from .controllers import (
    PINV_MODES,
    ABLFController,
    AdaptiveNNController,
    InnerController,
    ModelBasedABLF,
    PDController,
    VirtualControl,
    jacobian_transpose_times,
    virtual_control,
)
from .rbf import CENTRE_LAYOUTS, INPUT_MODES, LAYOUTS, LEAKAGES, GaussianRBF, RBFCompensator, corner_centres, grid_centres
from .rbf import WeightRate
from .saturation import TorqueSaturation

__all__ = [
    "ControlModule",
    "ControlDiag",
    "DIAG_FIELDS",
    "diag_with",
    "AsymmetricBarrier",
    "ABLFController",
    "AdaptiveNNController",
    "InnerController",
    "ModelBasedABLF",
    "PDController",
    "PINV_MODES",
    "jacobian_transpose_times",
    "virtual_control",
    "VirtualControl",
    "GaussianRBF",
    "RBFCompensator",
    "WeightRate",
    "corner_centres",
    "grid_centres",
    "INPUT_MODES",
    "LAYOUTS",
    "CENTRE_LAYOUTS",
    "LEAKAGES",
    "TorqueSaturation",
]
