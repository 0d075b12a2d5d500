"""Learned dynamics that generalise: rollout datasets, the q̈ filter, offline RBF fits and warm starts.

Modules: :mod:`.filters` (zero-phase Savitzky–Golay q̈ from logged q̇), :mod:`.dataset`
(recording and validated dataset files), :mod:`.targets` (the eq. 47 and residual targets from
logged data), :mod:`.fit` (batched ridge least squares with a validation split, R²),
:mod:`.pretrained` (warm-startable compensators, checkpoints); the nominal computed-torque
controller is :mod:`torch_hri.inner.computed_torque` (re-exported here).
"""

from ..inner.computed_torque import NominalComputedTorque  # re-exported: it lived here before
from .pretrained import (CHECKPOINT_FORMAT, PretrainedRBF, load_checkpoint, load_compensator,
                          load_weights_into, save_checkpoint)
from .dataset import PlantConfig, RecordConfig, RolloutDataset, make_disturbance, make_plant, record_rollouts
from .filters import AccelerationFilterConfig, estimate_acceleration, savgol_coefficients, savgol_derivative
from .fit import FitConfig, FitResult, fit_rbf, predict, regression_metrics, set_weights, validation_mask
from .targets import TARGETS, network_input, network_signals, plant_inverse_dynamics, target

__all__ = [
    "CHECKPOINT_FORMAT", "NominalComputedTorque", "PretrainedRBF", "load_checkpoint", "load_compensator",
    "load_weights_into", "save_checkpoint", "PlantConfig", "RecordConfig", "RolloutDataset", "make_disturbance",
    "make_plant", "record_rollouts", "AccelerationFilterConfig", "estimate_acceleration", "savgol_coefficients",
    "savgol_derivative", "FitConfig", "FitResult", "fit_rbf", "predict", "regression_metrics", "set_weights", "validation_mask",
    "TARGETS", "network_input", "network_signals", "plant_inverse_dynamics", "target",
]
