"""The experiments behind the command-line tools: configs, builders, run functions, plots, reports.

One module per experiment; each exposes ``main(argv, prog=None) -> int`` (what ``torch-hri`` and
the ``python -m eval.* / train.*`` shims call) beside the functions it is built from, so a study can
be scripted without the CLI:

================  ==========================================  ===============================
module            experiment                                  command
================  ==========================================  ===============================
hri_demo          the double loop on the Panda (main job)     ``torch-hri demo``
opfb_train        OPFB VI / PI on the Sec. 4.2 setup          ``torch-hri opfb train``
opfb_eval         figures of an OPFB run                      ``torch-hri opfb eval``
opfb_bench        batched OPFB benchmark                      ``torch-hri opfb bench``
opfb_noise_study  VI / PI / indirect under output noise       ``torch-hri opfb noise``
inner_eval        2-DOF comparison, randomized trials         ``torch-hri inner eval``
inner_train       gradient tuning through the rollout         ``torch-hri inner train``
inner_bench       2-DOF control-step benchmark                ``torch-hri inner bench``
panda_tracking    Table II analogue on the Panda              ``torch-hri panda tracking``
panda_trials      randomized Panda trials                     ``torch-hri panda trials``
panda_bench       Panda closed-loop benchmark                 ``torch-hri panda bench``
warmstart         offline RBF warm start                      ``torch-hri warmstart``
generalization    networks on held-out motion                 ``torch-hri generalization``
tracking          Table II on any arm from its model file     ``torch-hri tracking``
menagerie         the any-arm table over a Menagerie checkout ``torch-hri tracking menagerie``
engine_bench      the demo's loop, both engines, vs mj_step   ``torch-hri demo bench``
================  ==========================================  ===============================

Modules are imported on demand (``torch_hri.experiments.panda_tracking``); importing the package
itself loads none of them.
"""
