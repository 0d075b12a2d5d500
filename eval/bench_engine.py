"""``python -m eval.bench_engine``: the demo's 1 kHz loop on the eager and compiled engines, against a bare mj_step.

A thin shim: the experiment lives in ``torch_hri.experiments.engine_bench`` (also ``torch-hri demo bench``); this
module only keeps the ``python -m eval.bench_engine`` spelling working from a checkout.
"""

import sys

from torch_hri.cli import run_cli
from torch_hri.experiments.engine_bench import main

if __name__ == "__main__":
    sys.exit(run_cli(main))
