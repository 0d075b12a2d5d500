"""The ``torch-hri`` console command: one subcommand per experiment, each with its ``python -m`` twin's flags.

    torch-hri demo --out DIR                 (python -m eval.hri_demo)
    torch-hri opfb train|eval|bench|noise    (python -m train.opfb, eval.opfb, eval.bench_opfb, eval.opfb_noise_study)
    torch-hri inner train|eval|bench ...     (python -m train.inner_loop, eval.inner_loop, eval.bench_inner)
    torch-hri panda tracking|trials|bench    (python -m eval.panda_tracking, eval.panda_trials, eval.bench_panda)
    torch-hri tracking --robot FILE.xml      (python -m eval.tracking)
    torch-hri tracking menagerie CHECKOUT --out DIR   (python -m eval.menagerie_arms)
    torch-hri warmstart ...                  (python -m train.rbf_warmstart)
    torch-hri generalization ...             (python -m eval.panda_generalization)
    torch-hri export --out DIR [--check CSV] (python -m eval.export)
    torch-hri deploy bench                   (python -m eval.bench_deploy)
    torch-hri demo bench                     (python -m eval.bench_engine)
    torch-hri sweep --config configs/sweep_*.yaml --out DIR   (python -m eval.sweep)

Everything after the subcommand is handed to the experiment's ``main`` unchanged, so
``torch-hri panda tracking --help`` shows the same flags as ``python -m eval.panda_tracking --help``.
"""

from __future__ import annotations

import importlib
import sys
from typing import Sequence

from .. import __version__
from ..cli import run_cli

__all__ = ["COMMANDS", "main"]

#: subcommand words -> (module under torch_hri.experiments, python -m twin, one-line description)
COMMANDS: dict[tuple[str, ...], tuple[str, str, str]] = {
    ("demo",): ("hri_demo", "eval.hri_demo", "the full double-loop Panda demo (the main job)"),
    ("demo", "bench"): ("engine_bench", "eval.bench_engine", "the demo's loop on both engines against a bare mj_step"),
    ("opfb", "train"): ("opfb_train", "train.opfb", "learn the interaction law from I/O data (VI / PI)"),
    ("opfb", "eval"): ("opfb_eval", "eval.opfb", "figures and gains of an opfb train run"),
    ("opfb", "bench"): ("opfb_bench", "eval.bench_opfb", "batched OPFB solver benchmark"),
    ("opfb", "noise"): ("opfb_noise_study", "eval.opfb_noise_study", "K error of VI, PI, indirect vs output noise"),
    ("inner", "train"): ("inner_train", "train.inner_loop", "tune 2-DOF inner-loop parameters by gradient"),
    ("inner", "eval"): ("inner_eval", "eval.inner_loop", "2-DOF inner-loop comparison and randomized trials"),
    ("inner", "bench"): ("inner_bench", "eval.bench_inner", "2-DOF control-step benchmark"),
    ("panda", "tracking"): ("panda_tracking", "eval.panda_tracking", "Table II analogue on the MuJoCo Panda"),
    ("panda", "trials"): ("panda_trials", "eval.panda_trials", "randomized Panda trials (resumable)"),
    ("panda", "bench"): ("panda_bench", "eval.bench_panda", "Panda closed-loop and control-step benchmark"),
    ("tracking",): ("tracking", "eval.tracking", "Table II comparison on any arm file (--robot FILE.xml)"),
    ("tracking", "menagerie"): ("menagerie", "eval.menagerie_arms",
                                "the tracking table over every arm of a MuJoCo Menagerie checkout"),
    ("warmstart",): ("warmstart", "train.rbf_warmstart", "offline warm start of the Panda RBF networks"),
    ("generalization",): ("generalization", "eval.panda_generalization", "RBF networks on held-out motion"),
    ("export",): ("export", "eval.export", "export the double loop for C++ deployment, check a C++ run"),
    ("deploy", "bench"): ("deploy_bench", "eval.bench_deploy", "double-loop step latency: Python eager/script/compile, hri_rt"),
    ("sweep",): ("sweep", "eval.sweep", "grid or random sweep over any experiment's config keys (local or Ray)"),
}


def _usage() -> str:
    width = max(len(" ".join(k)) for k in COMMANDS)
    lines = [f"usage: torch-hri COMMAND [ARGS ...]   (torch-hri {__version__})", "", "commands:"]
    for words, (_, twin, what) in COMMANDS.items():
        lines.append(f"  {' '.join(words):<{width}}  {what}")
    lines += ["", "torch-hri COMMAND --help shows a command's flags. In a checkout, each command also runs as",
              "python -m eval.* / train.* (e.g. python -m eval.panda_tracking); an installed wheel has torch-hri only."]
    return "\n".join(lines)


def _lookup(argv: Sequence[str]) -> tuple[tuple[str, ...], list[str]]:
    """Split ``argv`` into the subcommand words and the experiment's own arguments."""
    for n in (2, 1):
        words = tuple(argv[:n])
        if words in COMMANDS:
            return words, list(argv[n:])
    groups = sorted({k[0] for k in COMMANDS})
    head = argv[0]
    if head in groups:
        subs = [k[1] for k in COMMANDS if k[0] == head and len(k) > 1]
        got = f"'{argv[1]}'" if len(argv) > 1 else "nothing"
        raise ValueError(f"torch-hri {head}: expected one of {', '.join(subs)}, got {got}")
    raise ValueError(f"unknown command '{head}'; expected one of {', '.join(groups)} (torch-hri --help lists them)")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``torch-hri`` console script; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0
    if argv[0] == "--version":
        print(f"torch-hri {__version__}")
        return 0
    try:
        words, rest = _lookup(argv)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    module, _, _ = COMMANDS[words]
    experiment = importlib.import_module(f"{__package__}.{module}")
    prog = "torch-hri " + " ".join(words)
    return run_cli(lambda a: experiment.main(a, prog=prog), rest)


if __name__ == "__main__":
    sys.exit(main())
