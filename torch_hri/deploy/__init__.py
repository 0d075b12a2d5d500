"""Deployable controllers: the double loop and the demo's world as TorchScript / torch.export modules.

- :mod:`~torch_hri.deploy.controller`: :class:`DeployedDoubleLoop`, the whole per-step computation of
  the demo (outer admittance loop, IK, inner ABLF + RBF with adaptation, saturation) as one module;
- :mod:`~torch_hri.deploy.scenario`: the simulated human and environment (:class:`ScenarioModule`);
- :mod:`~torch_hri.deploy.prng`: the counter-based generator both draw from (same numbers in C++; it lives in
  :mod:`torch_hri.prng`, which the sensor models use too);
- :mod:`~torch_hri.deploy.plant`: the perturbed plant as MJCF and the Python twin of ``deploy/hri_rt``.

``torch-hri export`` (:mod:`torch_hri.experiments.export`) writes the modules, the plant and their
metadata; ``deploy/`` builds the C++ 1 kHz loop that runs them (docs/deploy.md).
"""

from .controller import AdmittanceLoop, CartesianReferenceModule, DeployedDoubleLoop
from .prng import counter_normal, counter_uniform, hash32, stream_key
from .scenario import Exosystem, ScenarioModule

__all__ = ["DeployedDoubleLoop", "AdmittanceLoop", "CartesianReferenceModule", "ScenarioModule", "Exosystem",
           "hash32", "stream_key", "counter_uniform", "counter_normal"]
