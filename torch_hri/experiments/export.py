"""Export the demo's double loop for deployment, and check a C++ run against Python.

    python -m eval.export --out DIR [--config configs/hri_demo.yaml] [--checkpoint RUN/checkpoint.pt] [--dtype float64]
                          [--aoti]
    python -m eval.export --out DIR --check DIR2/trajectory.csv [--aoti]

The first form writes DIR/controller.ts (TorchScript) and DIR/controller.pt2 (torch.export) of
:class:`~torch_hri.deploy.controller.DeployedDoubleLoop` (the learned interaction law and network weights of
the checkpoint, or the demo's behaviour law and Ŵ(0) = 0 without one), DIR/scenario.ts (the simulated human
and environment), DIR/plant.xml (the perturbed MuJoCo Panda of the config's plant seed, saved by MuJoCo) and
DIR/meta.json (dt, dtype, joint order, interfaces, versions, and the export-time checks: the scripted and
exported modules against the eager one over a closed-loop run). With a checkpoint, its own config is used.
``--aoti`` also compiles the exported program with AOTInductor into DIR/controller_aoti.pt2 (generated C++,
no interpreter: several times faster per step; minutes to compile; its fused arithmetic differs from the
eager module by round-off, reported in meta.json).

The second form only reads DIR: it replays the same modules in Python on DIR/plant.xml for the duration of
the CSV (``torch_hri.deploy.plant.closed_loop``, the calls ``deploy/hri_rt`` makes) and prints the largest
|Δq| and |Δτ|; the exit status is 1 above 1e-9 rad or 1e-6 N·m. ``--check CSV --aoti`` replays
DIR/controller_aoti.pt2 (for a ``hri_rt --controller DIR/controller_aoti.pt2`` run).
"""

from __future__ import annotations

import copy
import json
import sys
import warnings
from pathlib import Path
from typing import Sequence

import mujoco
import numpy as np
import torch

from torch_hri import torchscript
from torch_hri.cli import experiment_parser
from torch_hri.config import config_from_args, to_dict
from torch_hri.deploy.controller import DeployedDoubleLoop
from torch_hri.deploy.force_estimate import build_force_estimate_module
from torch_hri.deploy.plant import closed_loop, read_trajectory_csv, save_plant_xml, steps_of
from torch_hri.deploy.scenario import ScenarioModule
from torch_hri.hri.checkpoint import load_checkpoint
from torch_hri.hri.config import HRIDemoConfig, validate_config
from torch_hri.io import atomic_write_json
from torch_hri.robots.panda import Panda
from torch_hri.robots.panda_module import PandaModule
from torch_hri.runs import prepare_run_dir, provenance
from torch_hri.sim.mujoco_plant import MujocoPlant
from torch_hri.sim.sensing import command_path
from torch_hri.hri.checkpoint import nominal_model_of
from torch_hri.hri.identification import identify_model

__all__ = ["DTYPES", "EXPORT_FILES", "AOTI_FILE", "load_aoti", "META_FORMAT", "TOL_Q", "TOL_TAU", "build_modules", "export_dir",
           "check_trajectory", "main"]

DTYPES = {"float64": torch.float64, "float32": torch.float32}
EXPORT_FILES = ("controller.ts", "controller.pt2", "scenario.ts", "plant.xml", "meta.json")
AOTI_FILE = "controller_aoti.pt2"
META_FORMAT = "torch_hri.deploy/1"
TOL_Q, TOL_TAU = 1e-9, 1e-6  # rad, N·m: C++ against Python on the same modules, float64
#: torch.export's notice when weights share storage ("... may cause issues when your weights are not on
#: CPU"): ours are on the CPU, and the export-time check compares the reloaded program with the eager
#: module, so the notice is dropped (that one message only) where the program is saved and loaded
_NO_COMPLETE_TENSOR = r"No complete tensor found in the group"


def build_modules(cfg: HRIDemoConfig, checkpoint: str | Path | None = None, dtype: torch.dtype = torch.float64):
    """(config, controller, scenario, perturbed plant MjModel, base MJCF text, law description).

    The eager modules: :class:`DeployedDoubleLoop` (with the checkpoint's law and weights, if given; with the
    ``sensing`` section's joint sensor and command path inside when ``sensing.enabled``, and the joint-torque
    force estimate when ``sensing.force_source = joint_torque_estimate``: the demo's
    :func:`~torch_hri.sim.force_estimate.build_force_estimate` on the same nominal Panda and plant, converted
    to :class:`~torch_hri.deploy.force_estimate.JointTorqueForceEstimateModule`) and :class:`ScenarioModule`,
    both in ``dtype``; the plant drawn exactly as the demo's (``MujocoPlant(1, perturbation, seed)``).
    """
    panda = Panda(build_chain=False)
    L = W = None
    ck = None
    law = "behaviour law (greedy for P0, the demo's collect/learn phases), W(0) = 0"
    if checkpoint is not None:
        cfg, adm, comp, ck = load_checkpoint(checkpoint, panda)
        L, W = adm.L, comp.W
        law = f"learned law and network weights of {checkpoint}"
    plant = MujocoPlant(1, perturbation=cfg.plant.perturbation(), seed=cfg.plant.seed, kinematics=panda)
    validate_config(cfg, plant.dt)
    source = "file"
    if cfg.identification.enabled:
        # the nominal model the demo identified: from the checkpoint, or the same excitation run again on the same
        # plant and noise streams (deterministic), so the exported loop subtracts the model the demo's did
        if ck is not None and "nominal_model" in ck:
            panda, source = nominal_model_of(ck, panda, source=str(checkpoint)), "identified (checkpoint)"
        else:
            ident = identify_model(cfg, panda, plant)
            panda = ident.model
            source = "identified" if ident.used else f"file (the identified model was not used: {ident.reason})"
    if cfg.sensing.estimates_force and cfg.sensing.bias_calibration:
        raise ValueError("sensing.bias_calibration: the exported controller does not carry the calibration (its fit "
                         "needs the no-contact holds before the run); export with sensing.bias_calibration=false")
    sensor, command, _ = command_path(cfg.sensing, plant, 7)  # (None, None) unless sensing.enabled
    pm = PandaModule(panda)
    # None unless sensing.force_source = joint_torque_estimate; on the controller's PandaModule, as the demo's
    # estimate runs on the controller's nominal Panda
    force_estimate = build_force_estimate_module(cfg.sensing, panda, plant, pm)
    ctrl = DeployedDoubleLoop(cfg, L, W, pm, plant.dt, sensor=sensor, command=command, force_estimate=force_estimate)
    ctrl.nominal_model = {"source": source, "mass_kg": [float(v) for v in panda._mass]}  # for meta.json
    scen = ScenarioModule(cfg, ctrl.p_home.reshape(3), plant.dt)
    ctrl.to(dtype)
    scen.to(dtype)
    return cfg, ctrl, scen, plant.models[0], plant.xml, law


def load_aoti(path: str | Path):
    """The AOTInductor package at ``path`` as a callable (``torch._inductor.aoti_load_package``)."""
    return torch._inductor.aoti_load_package(str(path))


def _example_inputs(ctrl: DeployedDoubleLoop, dtype: torch.dtype):
    q = ctrl.panda.q_home.reshape(1, 7).to(dtype)
    return (q, torch.zeros(1, 7, dtype=dtype), torch.zeros(1, 3, dtype=dtype), torch.zeros((), dtype=torch.float64))


def _feed(module, inputs) -> np.ndarray:
    with torch.no_grad():
        return np.stack([module(*x).to(torch.float64).reshape(-1).numpy() for x in inputs])


def export_dir(out: Path, cfg: HRIDemoConfig, checkpoint=None, dtype_name: str = "float64",
               verify_steps: int = 200, aoti: bool = False, modules: tuple | None = None) -> dict:
    """Write the files of :data:`EXPORT_FILES` to ``out`` (module docstring); returns meta.json's content.

    ``modules``: what :func:`build_modules` returned for (``cfg``, ``checkpoint``, the dtype), when the
    caller built them already (the CLI does, so that a bad checkpoint or config fails before ``out`` is
    touched); None builds them here.

    The export-time check runs the scripted modules (reloaded from the files) in the closed loop of
    :func:`~torch_hri.deploy.plant.closed_loop` for ``verify_steps`` steps and feeds the same inputs to the
    eager module and to the ``torch.export`` program: the largest |Δτ| of each goes into ``meta["checks"]``.
    """
    dtype = DTYPES[dtype_name]
    cfg, ctrl, scen, model, base_xml, law = modules if modules is not None else build_modules(cfg, checkpoint, dtype)
    eager_ctrl = copy.deepcopy(ctrl)
    # TorchScript on purpose: deploy/hri_rt loads these two files; torch_hri.torchscript drops only the
    # deprecation notices of these calls (torch 2.13 deprecates TorchScript), every other warning shows
    torchscript.save(torchscript.script(copy.deepcopy(ctrl)), out / "controller.ts")
    torchscript.save(torchscript.script(copy.deepcopy(scen)), out / "scenario.ts")
    ep = torch.export.export(copy.deepcopy(ctrl), _example_inputs(ctrl, dtype))
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=_NO_COMPLETE_TENSOR, category=UserWarning)
        torch.export.save(ep, str(out / "controller.pt2"))
    xml_info = save_plant_xml(model, base_xml, out / "plant.xml")
    # the check: the files as a deployment loads them
    model_back = mujoco.MjModel.from_xml_path(str(out / "plant.xml"))
    inputs = []
    ts = torchscript.load(out / "controller.ts")
    sc = torchscript.load(out / "scenario.ts")

    def recorder(*x):
        inputs.append(tuple(v.clone() for v in x))
        return ts(*x)

    traj = closed_loop(recorder, sc, model_back, verify_steps, dtype=dtype)
    tau_eager = _feed(eager_ctrl, inputs)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=_NO_COMPLETE_TENSOR, category=UserWarning)
        tau_export = _feed(torch.export.load(str(out / "controller.pt2")).module(), inputs)
    checks = {"steps": verify_steps,
              "script_vs_eager_max_abs_tau": float(np.abs(traj["tau"] - tau_eager).max()),
              "export_vs_eager_max_abs_tau": float(np.abs(tau_export - tau_eager).max())}
    if aoti:
        torch._inductor.aoti_compile_and_package(ep, package_path=str(out / AOTI_FILE))
        checks["aoti_vs_eager_max_abs_tau"] = float(np.abs(_feed(load_aoti(out / AOTI_FILE), inputs) - tau_eager).max())
    panda = ctrl.panda
    estimated = cfg.sensing.estimates_force
    meta = {
        "format": META_FORMAT,
        "dt": float(model.opt.timestep),
        "dtype": dtype_name,
        "joint_names": Panda(build_chain=False).joint_names,
        "site": "tcp",
        "law": law,
        "controller": {"file": "controller.ts", "program": "controller.pt2",
                       "inputs": ["q (1, 7) rad", "qd (1, 7) rad/s", "F_meas (1, 3) N on the TCP, world frame"
                                  + ("; with sensing on, q and qd are the true ones: the simulated sensor is inside"
                                     if cfg.sensing.enabled else "")
                                  + ("; with sensing.force_source = joint_torque_estimate, F_meas is ignored: the "
                                     "force is estimated inside from the joint torques (simulated joint-torque "
                                     "sensors, momentum observer, nominal model)" if estimated else ""),
                                  "t () float64 s, t = k dt from 0, one call per step"],
                       "outputs": ["tau (1, 7) N·m, saturated at the torque limits" + (
                           "; with sensing on: after the command path (velocity guard, low-pass, rate limiter, "
                           "clip, one-sample delay), what the motors apply" if cfg.sensing.enabled else "")],
                       "sensing": to_dict(cfg.sensing)},
        "scenario": {"file": "scenario.ts",
                     "inputs": ["t () float64 s", "p (1, 3) m TCP position, world", "v (1, 3) m/s TCP velocity, world"],
                     "outputs": ["F_true (1, 3) N, applied at the TCP", "F_meas (1, 3) N, to the controller"
                                 + ("; ignored there: the controller estimates the force from the joint torques"
                                    if estimated else "")]},
        "torque_limit": panda.torque_limit.to(torch.float64).tolist(),
        # the controller's nominal model: the file's links, or those identified from the robot's joint torques
        # (identification.enabled; the link masses it carries, kg)
        "nominal_model": getattr(ctrl, "nominal_model", None),
        "plant_xml": xml_info,
        "checks": checks,
        "provenance": provenance(to_dict(cfg), "export"),
        "config": to_dict(cfg),
    }
    atomic_write_json(meta, out / "meta.json")
    return meta


def check_trajectory(out: Path, csv: str | Path, aoti: bool = False) -> dict:
    """Replay the modules of ``out`` in Python for the duration of ``csv`` and compare: ``{"steps",
    "max_abs_dq", "max_abs_dtau", "ok"}`` (ok: within :data:`TOL_Q` rad and :data:`TOL_TAU` N·m).
    ``aoti``: the controller is DIR/controller_aoti.pt2 instead of DIR/controller.ts."""
    controller_file = AOTI_FILE if aoti else "controller.ts"
    for name in (controller_file, "scenario.ts", "plant.xml", "meta.json"):
        if not (out / name).is_file():
            raise FileNotFoundError(f"--out: '{out / name}' does not exist (run the export into --out first)")
    try:
        meta = json.loads((out / "meta.json").read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"--out: '{out / 'meta.json'}' is not valid JSON ({e.msg})") from None
    if not isinstance(meta, dict) or meta.get("format") != META_FORMAT or meta.get("dtype") not in DTYPES:
        raise ValueError(f"--out: '{out / 'meta.json'}' is not a {META_FORMAT} file")
    ref = read_trajectory_csv(csv)
    model = mujoco.MjModel.from_xml_path(str(out / "plant.xml"))
    steps = steps_of(ref, float(model.opt.timestep))
    controller = load_aoti(out / AOTI_FILE) if aoti else torchscript.load(out / "controller.ts")
    py = closed_loop(controller, torchscript.load(out / "scenario.ts"), model, steps, dtype=DTYPES[meta["dtype"]])
    dq = float(np.abs(py["q"] - ref["q"]).max())
    dtau = float(np.abs(py["tau"] - ref["tau"]).max())
    return {"steps": steps, "max_abs_dq": dq, "max_abs_dtau": dtau, "ok": dq <= TOL_Q and dtau <= TOL_TAU}


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """``torch-hri export`` / ``python -m eval.export``: export DIR, or check a C++ trajectory against it."""
    parser = experiment_parser(prog or "python -m eval.export", __doc__, default_config=None, config=HRIDemoConfig,
                               implied_config="configs/hri_demo.yaml")  # None: --checkpoint refuses an explicit --config
    parser.add_argument("--checkpoint", help="a demo run's checkpoint.pt: its learned law, weights and config")
    parser.add_argument("--dtype", choices=sorted(DTYPES), default="float64", help="dtype of the exported modules")
    parser.add_argument("--verify-steps", type=int, default=200,
                        help="closed-loop steps of the export-time check (scripted and exported vs eager)")
    parser.add_argument("--aoti", action="store_true",
                        help=f"export: also compile DIR/{AOTI_FILE} with AOTInductor; check: replay that controller")
    parser.add_argument("--check", metavar="CSV",
                        help="only read --out: replay it in Python for the CSV's duration and compare")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    if args.check is not None:
        res = check_trajectory(Path(args.out), args.check, args.aoti)
        print(f"check: {res['steps']} steps, max |dq| = {res['max_abs_dq']:.3g} rad (tol {TOL_Q:g}), "
              f"max |dtau| = {res['max_abs_dtau']:.3g} N·m (tol {TOL_TAU:g}): {'OK' if res['ok'] else 'FAILED'}")
        if not res["ok"]:  # the one error line every failing command prints (the table line above is stdout)
            print(f"error: --check: '{args.check}' departs from the Python replay of '{args.out}' (max |dq| = "
                  f"{res['max_abs_dq']:.3g} rad, tol {TOL_Q:g}; max |dtau| = {res['max_abs_dtau']:.3g} N·m, "
                  f"tol {TOL_TAU:g})", file=sys.stderr)
        return 0 if res["ok"] else 1
    if args.verify_steps < 1:
        raise ValueError(f"--verify-steps: expected an integer >= 1, got {args.verify_steps}")
    if args.checkpoint is not None:
        if args.config is not None or args.overrides:
            raise ValueError("--checkpoint: the checkpoint's own config is used; drop --config / --set")
        if not Path(args.checkpoint).is_file():
            raise FileNotFoundError(f"--checkpoint: '{args.checkpoint}' does not exist")
        cfg = HRIDemoConfig()
    else:
        if args.config is None:
            args.config = "configs/hri_demo.yaml"
        cfg = config_from_args(HRIDemoConfig, args)
        validate_config(cfg)
    if args.checkpoint is None:
        # per-joint sensing lists of the wrong length: an error before any file (with the Panda's limits, so
        # the pieces they switch on, e.g. the velocity guard's damping, are built and checked too)
        cfg.sensing.build(7, 3, 1e-3, model=Panda(build_chain=False))
    # the checkpoint, the plant and the modules are built (and the config checked with the plant's dt)
    # before --out is created or cleared
    modules = build_modules(cfg, args.checkpoint, DTYPES[args.dtype])
    out = prepare_run_dir(args.out, args.overwrite, extra_records=EXPORT_FILES + (AOTI_FILE,), command="export")
    meta = export_dir(out, cfg, args.checkpoint, args.dtype, args.verify_steps, args.aoti, modules=modules)
    c = meta["checks"]
    print(f"wrote {', '.join(str(out / f) for f in EXPORT_FILES + ((AOTI_FILE,) if args.aoti else ()))}")
    print(f"export check over {c['steps']} closed-loop steps: max |tau_script - tau_eager| = "
          f"{c['script_vs_eager_max_abs_tau']:.3g}, max |tau_export - tau_eager| = {c['export_vs_eager_max_abs_tau']:.3g} N·m; "
          f"plant.xml reload exact: {meta['plant_xml']['exact']}"
          + (f"; AOTInductor vs eager {c['aoti_vs_eager_max_abs_tau']:.3g} N·m" if args.aoti else ""))
    return 0
