"""torch-hri: safe, adaptive physical human-robot interaction control in PyTorch.

Outer loop: discrete output-feedback ADP (OPFB) that learns the optimal interaction
force law from measured input/output windows (Sec. 3.2 of the seed paper).
Inner loop: asymmetric barrier-Lyapunov (ABLF) constrained joint control with an
RBF network compensating the unknown robot dynamics (Sec. 3.3).
"""

__version__ = "0.1.0"
