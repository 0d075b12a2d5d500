"""``python -m eval.menagerie_arms``: the Table II comparison on every arm of a MuJoCo Menagerie checkout.

A thin shim: the experiment lives in ``torch_hri.experiments.menagerie`` (also ``torch-hri tracking
menagerie`` on the command line); this module only keeps the ``python -m eval.menagerie_arms`` spelling
working from a checkout.
"""

import sys

from torch_hri.cli import run_cli
from torch_hri.experiments.menagerie import main

if __name__ == "__main__":
    sys.exit(run_cli(main))
