"""Inner loop (Sec. 3.3): ABLF-constrained joint tracking with an adaptive RBF compensator.

``torch_hri.inner.contract`` holds the controller contract every controller and wrapper follows
(:class:`ControlModule`, diagnostics :class:`ControlDiag`).
"""

from .barrier import AsymmetricBarrier
from .contract import DIAG_FIELDS, ControlDiag, ControlModule, diag_with, tracking_diag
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
from .registry import (ControllerContext, ControllerSpec, PluginError, build_controller, controller_names,
                       load_plugins, register_controller, registered_controllers, resolve_controllers)
from .saturation import TorqueSaturation

__all__ = [
    "ControlModule",
    "ControlDiag",
    "DIAG_FIELDS",
    "diag_with",
    "tracking_diag",
    "register_controller",
    "registered_controllers",
    "controller_names",
    "resolve_controllers",
    "build_controller",
    "load_plugins",
    "ControllerContext",
    "ControllerSpec",
    "PluginError",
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
