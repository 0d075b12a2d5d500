"""Runs the hostile cases of docs/failure_behaviour.md and rewrites its table from what happened.

    .venv/bin/python scripts/hostile_cases.py            # prints the table, exit 1 if any case fails
    .venv/bin/python scripts/hostile_cases.py --write    # also rewrites the table in the doc

Each case is (input, what we expect, a check). CLI cases run the real command in a subprocess
(``python -m torch_hri.experiments.cli``, i.e. ``torch-hri``) in a scratch directory; library
cases call the API. "observed" is the first line of stderr (CLI) or of the exception (library).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "failure_behaviour.md"
BEGIN, END = "<!-- hostile-cases:begin -->", "<!-- hostile-cases:end -->"
GROUPS = ("run_dirs", "numerics", "results", "first_contact", "failures", "details")
FAST_OPFB = ["--no-progress", "--set", "episodes=4", "--set", "steps=300"]
# Panda trials whose barrier breaks: 200 N forces on the earlier unbounded eq. 46 with ideal sensors
# (the shipped bounded law holds there)
BREAKING_TRIALS = ["panda", "trials", "--config", "configs/panda_tracking.yaml", "--out", "tr", "--trials", "6",
                   "--batch", "3", "--init-fraction", "0.8", "--force-max", "200", "--set", "sim.t_final=1.0",
                   "--set", "output.progress=false", "--set", "tuned.ablf.t_max=null",
                   "--set", "tuned.ablf.freeze_above=null", "--set", "sensing.enabled=false",
                   "--set", "tuned.ablf.k_i=[50,50,50,50,50,50,50]", "--set", "tuned.nn.adaptation=standard"]


def cli(args: list[str], cwd: Path) -> tuple[int, str]:
    r = subprocess.run([sys.executable, "-m", "torch_hri.experiments.cli", *args], cwd=cwd, capture_output=True,
                       text=True, timeout=600, env={**os.environ, "PYTHONPATH": str(ROOT)})
    lines = [l for l in r.stderr.splitlines() if l.strip() and not l.startswith("warning:")]
    first = (lines[-1] if lines else "").replace(str(cwd.resolve()) + "/", "").replace(str(cwd) + "/", "")
    return r.returncode, first + ("" if "Traceback" not in r.stderr else " [TRACEBACK]")


def lib(fn) -> str:
    try:
        out = fn()
    except Exception as e:  # noqa: BLE001 - the case records whatever happened
        return f"{type(e).__name__}: {str(e).splitlines()[0]}"
    return f"returned {out!r}"[:160]


def cases(tmp: Path):
    """Yield (input, expected, observed, ok)."""
    # --- output directories ------------------------------------------------------------------
    (tmp / "afile").write_text("x")
    rc, err = cli(["opfb", "train", "--out", "afile", *FAST_OPFB], tmp)
    yield "`--out` names an existing file", "one-line error, exit 1", err, rc == 1 and "is a file" in err
    rc, err = cli(["opfb", "train", "--out", "afile/run", *FAST_OPFB], tmp)
    yield "`--out` under a file", "one-line error, exit 1", err, rc == 1 and "lies under the file" in err
    rc, _ = cli(["opfb", "train", "--out", "run1", "--set", "method=pi", *FAST_OPFB], tmp)
    before = (tmp / "run1" / "result.json").read_text() if rc == 0 else None
    rc, err = cli(["opfb", "train", "--out", "run1", "--set", "method=pi", *FAST_OPFB], tmp)
    yield "rerun into a directory holding a run", "refused unless `--overwrite`", err, rc == 1 and "--overwrite" in err
    rc, err = cli(["opfb", "train", "--out", "run1", "--overwrite", "--set", "gamma=1.5", *FAST_OPFB], tmp)
    same = before is not None and (tmp / "run1" / "result.json").read_text() == before
    yield ("rerun with `--overwrite` that fails validation", "error; old result.json and config untouched",
           err + f" (result.json unchanged: {same})", rc == 1 and same)
    # --- configs -----------------------------------------------------------------------------
    rc, err = cli(["opfb", "train", "--out", "c1", "--set", "env.stiffnes=3"], tmp)
    yield "misspelt config key", "error listing the valid keys", err[:110] + "…", rc == 1 and "valid keys" in err
    rc, err = cli(["opfb", "train", "--out", "c2", "--set", "gamma=nan"], tmp)
    yield "`gamma=nan`", "error naming the key", err, rc == 1 and "gamma" in err
    rc, err = cli(["opfb", "train", "--out", "c3", "--set", "h=-1"], tmp)
    yield "`h=-1`", "error naming the key", err, rc == 1 and "'h'" in err or (rc == 1 and " h" in err)
    (tmp / "bad.yaml").write_text("env: [1, 2\n")
    rc, err = cli(["opfb", "train", "--config", "bad.yaml", "--out", "c4"], tmp)
    yield "config file that is not valid YAML", "error naming the file", err[:110], rc == 1 and "bad.yaml" in err
    rc, err = cli(["opfb", "train", "--config", "missing.yaml", "--out", "c5"], tmp)
    yield "config file that does not exist", "error naming the file", err, rc == 1 and "missing.yaml" in err
    rc, err = cli(["export", "--out", "x1", "--set", "sensing.enabled=true", "--set", "sensing.torque_limit=[87, 87]"], tmp)
    yield ("`export --set sensing.torque_limit=[87, 87]` (2 values for 7 joints)", "error naming the key, no file",
           err, rc == 1 and "sensing.torque_limit" in err and not (tmp / "x1").exists())
    rc, err = cli(["export", "--out", "x2", "--set", "sensing.enabled=true",
                   "--set", "sensing.velocity_guard_damping=[1, 2]"], tmp)
    yield ("`export --set sensing.velocity_guard_damping=[1, 2]`", "error naming the key, no file",
           err, rc == 1 and "sensing.velocity_guard_damping" in err and not (tmp / "x2").exists())
    levels = ["a: &a [x, x, x, x, x, x, x, x, x]"] + [
        f"{n}: &{n} [" + ", ".join([f"*{p}"] * 9) + "]" for p, n in zip("abcdefgh", "bcdefghi")]
    (tmp / "bomb.yaml").write_text("\n".join(levels) + "\n")
    rc, err = cli(["opfb", "train", "--config", "bomb.yaml", "--out", "c6"], tmp)
    yield ("YAML alias bomb (\"billion laughs\", 9⁹ strings expanded) as a config file",
           "refused at the first alias, nothing written", err[:130], rc == 1 and "alias" in err and not (tmp / "c6").exists())
    (tmp / "dup.yaml").write_text("gamma: 0.3\ngamma: 0.5\n")
    rc, err = cli(["opfb", "train", "--config", "dup.yaml", "--out", "c7"], tmp)
    yield "config file giving a key twice", "error naming the key and line, not the last one winning", err, \
        rc == 1 and "'gamma' appears twice" in err and not (tmp / "c7").exists()
    rc, err = cli(["inner", "eval", "--trials", "1000000000000", "--out", "b1"], tmp)
    yield "`inner eval --trials 1000000000000`", "error before anything is planned or written", err, \
        rc == 1 and "--trials" in err and not (tmp / "b1").exists()
    rc, err = cli(["inner", "eval", "--set", "seed=99999999999999999999999", "--out", "b2"], tmp)
    yield "a seed that does not fit in 64 bits", "error naming the key, before the run", err, \
        rc == 1 and "seed" in err and not (tmp / "b2").exists()
    rc, err = cli(["inner", "eval", "--set", "sim.t_final=.inf", "--out", "b3"], tmp)
    yield "`sim.t_final=.inf`", "error naming the key, before the run", err, \
        rc == 1 and "sim.t_final" in err and not (tmp / "b3").exists()
    # --- unreliable results ------------------------------------------------------------------
    rc, _ = cli(["opfb", "train", "--out", "n1", "--set", "noise_std=1e-5", *FAST_OPFB], tmp)
    res = json.loads((tmp / "n1" / "result.json").read_text()) if (tmp / "n1" / "result.json").exists() else {}
    w = res.get("warnings", [])
    yield ("`opfb train --set noise_std=1e-5`", "`warnings` non-empty (rank above 36)",
           f"exit {rc}, converged {res.get('converged')}, rank {res.get('rank')}, {len(w)} warnings",
           any("structural rank" in x for x in w))
    rc, err = cli(["opfb", "train", "--out", "n2", "--set", "exo.F1=1.0", "--set", "gamma=1.0", *FAST_OPFB], tmp)
    yield ("ill-posed problem (no stabilising DARE solution)", "error before any file", err[:110] + "…",
           rc == 1 and not (tmp / "n2").exists())
    # --- untrusted files ---------------------------------------------------------------------
    marker = tmp / "PWNED"

    class Evil:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    torch.save({"format": "torch_hri.hri_demo/1", "x": Evil()}, tmp / "evil.pt")
    rc, err = cli(["generalization", "--config", "configs/panda_generalization.yaml", "--checkpoint", "evil.pt",
                   "--out", "g1"], tmp)
    yield ("crafted checkpoint that runs code on unpickling", "refused, nothing runs", err[:110] + "…",
           rc == 1 and not marker.exists())
    (tmp / "empty.pt").write_bytes(b"")
    (tmp / "random.pt").write_bytes(os.urandom(4096))
    for name in ("empty.pt", "random.pt"):
        rc, err = cli(["generalization", "--config", "configs/panda_generalization.yaml", "--checkpoint", name,
                       "--out", f"g_{name}"], tmp)
        yield f"checkpoint `{name}`", "one-line error naming it", err[:110], rc == 1 and name in err and "TRACEBACK" not in err
    good = tmp / "good.pt"
    torch.save({"format": "torch_hri.hri_demo/1", "x": torch.ones(1000)}, good)
    (tmp / "trunc.pt").write_bytes(good.read_bytes()[:700])
    rc, err = cli(["generalization", "--config", "configs/panda_generalization.yaml", "--checkpoint", "trunc.pt",
                   "--out", "g_trunc"], tmp)
    yield "truncated checkpoint", "one-line error naming it", err[:110], rc == 1 and "trunc.pt" in err and "TRACEBACK" not in err
    # --- TensorBoard runs never mix ----------------------------------------------------------
    rc, _ = cli(["opfb", "train", "--out", "run1", "--overwrite", "--set", "method=pi", "--set", "seed=2", *FAST_OPFB], tmp)
    n_ev = len(list((tmp / "run1" / "tb").glob("events.*")))
    yield ("`--overwrite` of a run with TensorBoard logs", "old events removed, one run in tb/",
           f"exit {rc}, {n_ev} event file(s)", rc == 0 and n_ev == 1)
    # --- trials record, never abort ----------------------------------------------------------
    rc, err = cli(BREAKING_TRIALS, tmp)
    tr = json.loads((tmp / "tr" / "trials.json").read_text()) if (tmp / "tr" / "trials.json").exists() else {}
    sm = tr.get("summary", {})
    yield ("Panda trials with forces up to 200 N, unbounded eq. 46 (barrier breached)", "failed trials recorded with a cause, exit 0",
           f"exit {rc}, {sm.get('trials')} trials, failed {sm.get('failed')} {sm.get('failure_causes')}",
           rc == 0 and sm.get("trials") == 6 and sm.get("failed", 0) >= 1)
    shard_files = sorted((tmp / "tr").glob("shards/*/shard-*.json"))
    if shard_files:
        shard_files[0].write_text("{broken")
    rc, err = cli(BREAKING_TRIALS, tmp)
    yield "malformed resume file", "one-line error naming it", err[:110], rc == 1 and "shard file" in err and "shard-" in err
    # --- library boundaries ------------------------------------------------------------------
    from torch_hri.inner import ABLFController, AsymmetricBarrier, RBFCompensator
    from torch_hri.outer.policy import OPFBPolicy
    from torch_hri.robots.two_link import TwoLinkArm

    comp = RBFCompensator(2, layout="per_joint")
    sig = {k: torch.zeros(1, 2, dtype=torch.float64) for k in comp.signal_names}
    _, S = comp(sig)
    W0 = comp.W.clone()
    z = torch.zeros(1, 2, dtype=torch.float64)
    for label, args in (("NaN z2", (S, torch.full_like(z, float("nan")), 1e-3)), ("dt = NaN", (S, z, float("nan"))),
                        ("dt = -1e-3", (S, z, -1e-3))):
        obs = lib(lambda a=args: comp.step(*a))
        yield f"`RBFCompensator.step` with {label}", "ValueError, weights untouched", obs, \
            "ValueError" in obs and torch.equal(comp.W, W0)
    pol = OPFBPolicy(torch.ones(1, 15, dtype=torch.float64), 1, 3, 4)
    obs = lib(lambda: pol(torch.zeros(1, 3, dtype=torch.float64), torch.full((1, 12), float("inf"), dtype=torch.float64)))
    yield "`OPFBPolicy` with an inf measurement", "ValueError", obs, "ValueError" in obs
    ctrl = ABLFController(TwoLinkArm(), AsymmetricBarrier(k_a=1.0, k_b=1.2, n_dof=2), compensator=comp)
    comp.W = torch.full_like(comp.W, float("nan"))
    obs = lib(lambda: ctrl(z, z, z, z, z, z))
    yield "ABLF controller whose network weights are NaN", "raises, no NaN torque", obs, "not finite" in obs
    from torch_hri.outer.policy import WindowHistory

    h = WindowHistory(1, 1, 3, 4)
    obs = lib(lambda: h.push_output(torch.tensor([[float("nan"), 0.0, 0.0]], dtype=torch.float64)))
    yield "`WindowHistory.push_output` with NaN", "ValueError, buffers untouched", obs, "ValueError" in obs and h.n_outputs == 0

    # a controller must never return a torque of parameters it no longer has, nor mix robots' data
    from torch_hri.memo import memo_clear

    good = RBFCompensator(2, layout="per_joint")
    ctrl = ABLFController(TwoLinkArm(), AsymmetricBarrier(k_a=1.0, k_b=1.2, n_dof=2), compensator=good)
    ctrl.reset([1])
    x = (0.1 * torch.ones(1, 2, dtype=torch.float64),) + (z,) * 5
    ctrl(*x)
    ctrl.log_K2.data.add_(1.0)  # research code's in-place edit: no version counter moves
    tau = ctrl(*x)[0]
    for m in ctrl.modules():
        memo_clear(m)
    fresh = ctrl(*x)[0]
    yield ("`ctrl.log_K2.data.add_(1.0)` between two calls", "the next torque is the new gains' torque",
           f"max |τ − τ_fresh| = {float((tau - fresh).abs().max()):.1e} N·m", torch.equal(tau, fresh))
    ctrl.reset([4])
    W0 = good.W.clone()
    obs = lib(lambda: ctrl(*x))
    yield "batch-1 inputs against batch-4 network weights", "ValueError naming both shapes, weights untouched", \
        obs, "ValueError" in obs and "(4,)" in obs and torch.equal(good.W, W0)

    # --- arm files for torch-hri tracking / demo --robot ------------------------------------------
    body = '<inertial pos="0 0 0.1" mass="1" diaginertia="0.01 0.01 0.01"/>'
    arms = {
        "free.xml": (f'<mujoco><worldbody><body name="b"><freejoint/>{body}</body></worldbody></mujoco>', "free joint"),
        "noact.xml": (f'<mujoco><worldbody><body name="b"><joint name="j" range="-1 1"/>{body}<site name="tcp"/>'
                      f'</body></worldbody></mujoco>', "has no actuator"),
        "norange.xml": (f'<mujoco><worldbody><body name="b"><joint name="j"/>{body}</body></worldbody>'
                        f'<actuator><motor joint="j" ctrlrange="-1 1"/></actuator></mujoco>', "has no range"),
        "filter.xml": (f'<mujoco><worldbody><body name="b"><joint name="j" range="-1 1"/>{body}</body></worldbody>'
                       f'<actuator><general joint="j" dyntype="filter" dynprm="0.01" ctrlrange="-1 1"/></actuator></mujoco>',
                       "activation dynamics"),
    }
    for name, (text, want) in arms.items():
        (tmp / name).write_text(text)
        rc, err = cli(["tracking", "--robot", name, "--out", "arm_run"], tmp)
        yield (f"`tracking --robot` with an arm file lacking what it needs ({want})", "one-line error naming the file, "
               "nothing written", err[:120], rc == 1 and name in err and want in err and not (tmp / "arm_run").exists())
    (tmp / "adir").mkdir()
    rc, err = cli(["tracking", "--robot", "adir", "--out", "arm_run"], tmp)
    yield "`tracking --robot` given a directory", "one-line error", err, rc == 1 and "is a directory" in err
    rc, err = cli(["tracking", "--robot", str(ROOT / "assets" / "ur5e.xml"), "--out", "arm_run", "--set", "pd.K=[1,2]"], tmp)
    yield "per-joint list of the wrong length for the arm", "one-line error naming the key", err, \
        rc == 1 and "pd.K: expected 6 values" in err and not (tmp / "arm_run").exists()

    # --- plugins (your own controller) ------------------------------------------------------
    head = ("import torch\nfrom dataclasses import dataclass\n"
            "from torch_hri.inner import ControlModule, register_controller, tracking_diag\n")
    (tmp / "boom.py").write_text("raise ImportError('no such robot')\n")
    rc, err = cli(["panda", "tracking", "--plugin", "boom.py", "--out", "pl1"], tmp)
    yield "`--plugin` file that fails to import", "one-line error naming the file, nothing written", err, \
        rc == 1 and "boom.py" in err and "failed to import" in err and not (tmp / "pl1").exists()
    (tmp / "quits.py").write_text("raise SystemExit(0)\n")
    rc, err = cli(["inner", "eval", "--plugin", "quits.py", "--out", "pl2"], tmp)
    yield "`--plugin` file that calls `sys.exit(0)` on import", "one-line error, exit 1 (not a silent exit 0)", err, \
        rc == 1 and "SystemExit" in err and not (tmp / "pl2").exists()
    (tmp / "shape.py").write_text(head + "@register_controller('short_tau')\nclass S(ControlModule):\n"
                                  "    def __init__(self, robot, options):\n        super().__init__(robot.n_dof)\n"
                                  "    def forward(self, q, qd, q_r, qd_r, qdd_r, f):\n"
                                  "        return q[..., :-1], tracking_diag(q - q_r, qd - qd_r, qd_r, qdd_r)\n")
    rc, err = cli(["panda", "tracking", "--config", "configs/panda_tracking.yaml", "--plugin", "shape.py",
                   "--set", "controllers=[pd,short_tau]", "--out", "pl3"], tmp)
    yield "plugin controller whose τ has the wrong shape", "one-line error naming the controller, nothing written", \
        err[:150], rc == 1 and "short_tau" in err and "shape" in err and not (tmp / "pl3").exists()
    (tmp / "opts.py").write_text(head + "@dataclass\nclass O:\n    kp: float = 1.0\n"
                                 "@register_controller('opt_law', options=O)\nclass L(ControlModule):\n"
                                 "    def __init__(self, robot, options):\n        super().__init__(robot.n_dof)\n"
                                 "    def forward(self, q, qd, q_r, qd_r, qdd_r, f):\n"
                                 "        return -q + q_r, tracking_diag(q - q_r, qd - qd_r, qd_r, qdd_r)\n")
    rc, err = cli(["inner", "eval", "--plugin", "opts.py", "--set", "controllers=[pd,opt_law]",
                   "--set", "controller_options.opt_law.kpp=2", "--out", "pl4"], tmp)
    yield "misspelt plugin option (`controller_options.opt_law.kpp`)", "error listing the valid keys, nothing written", \
        err, rc == 1 and "controller_options.opt_law.kpp" in err and not (tmp / "pl4").exists()
    rc, err = cli(["inner", "eval", "--plugin", "opts.py", "--set", "controllers=[pd]",
                   "--set", "controller_options.opt_law.kp=2", "--out", "pl5"], tmp)
    yield "options for a controller that is not in `controllers`", "error: they would be unused", err[:150], \
        rc == 1 and "unused" in err and not (tmp / "pl5").exists()
    rc, err = cli(["panda", "tracking", "--config", "configs/panda_tracking.yaml", "--set", "tuned.ablf.k_a=[1,1,1,1,1,1,1]",
                   "--out", "pl6"], tmp)
    yield "`tuned.ablf.k_a` with `tuned.ablf.bounds: joint_limits` (a value the mode ignores)", \
        "error naming both keys", err[:150], rc == 1 and "tuned.ablf.k_a" in err and "tuned.ablf.bounds" in err


def cases_run_dirs(tmp: Path):
    """Run directories as a contract: stamps, locks, own-kind resume, validate before touching --out."""
    def files(d: Path) -> dict:
        return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()} if d.is_dir() else {}

    tiny_inner = ["--no-progress", "--set", "sim.t_final=0.05", "--set", "plots=false", "--set", "tb_every=0"]
    # an opfb train run, then inner eval --trials (a resumable command) into it
    rc, _ = cli(["opfb", "train", "--out", "rd1", "--set", "method=pi", *FAST_OPFB], tmp)
    before = files(tmp / "rd1")
    rc2, err = cli(["inner", "eval", "--trials", "2", "--batch", "2", "--trials-t-final", "0.05", "--out", "rd1",
                    *tiny_inner], tmp)
    kept = rc == 0 and bool(before) and files(tmp / "rd1") == before
    yield ("`inner eval --trials` into an `opfb train` run directory, no `--overwrite`",
           "refused (it resumes only its own runs), every file unchanged", err[:150] + f" (unchanged: {kept})",
           rc2 == 1 and "holds a run of 'opfb train'" in err and kept)
    # two opfb train runs into one --out at once: the second starts while the first holds the lock
    first = subprocess.Popen([sys.executable, "-m", "torch_hri.experiments.cli", "opfb", "train", "--out", "rd2",
                              "--no-progress", "--set", "method=vi", "--set", "episodes=400", "--set", "steps=2000"],
                             cwd=tmp, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                             env={**os.environ, "PYTHONPATH": str(ROOT)})
    for _ in range(1200):  # the stamp is written once the first run holds the lock
        if (tmp / "rd2" / "run.json").is_file() or first.poll() is not None:
            break
        time.sleep(0.05)
    rc2, err = cli(["opfb", "train", "--out", "rd2", "--set", "method=pi", *FAST_OPFB], tmp)
    overlapped = first.poll() is None  # the first was still running when the second was refused
    first.wait(timeout=600)
    res = json.loads((tmp / "rd2" / "result.json").read_text()) if (tmp / "rd2" / "result.json").is_file() else {}
    tb = sorted(p.name for p in (tmp / "rd2" / "tb").iterdir()) if (tmp / "rd2" / "tb").is_dir() else []
    ok = (rc2 == 1 and "in use by another run (pid" in err and overlapped and first.returncode == 0
          and res.get("config", {}).get("method") == "vi" and len(tb) == 1)
    yield ("two `opfb train` runs into the same `--out` at once", "the second refused naming the first's pid; the "
           "first's result intact, one TensorBoard run in tb/",
           err + f" (overlapped: {overlapped}, first exit {first.returncode}, method {res.get('config', {}).get('method')}, "
           f"tb runs {len(tb)})", ok)
    # inner eval, then an --overwrite whose start lies outside the barrier
    rc, _ = cli(["inner", "eval", "--out", "rd3", *tiny_inner], tmp)
    before = files(tmp / "rd3")
    rc2, err = cli(["inner", "eval", "--out", "rd3", "--overwrite", "--set", "sim.q0=[5,5]", *tiny_inner], tmp)
    kept = rc == 0 and "result.json" in before and files(tmp / "rd3") == before
    yield ("`inner eval --out o`, then the same with `--overwrite --set sim.q0=[5,5]`",
           "error before anything is cleared; the old result kept", err[:120] + f"… (unchanged: {kept})",
           rc2 == 1 and "outside the barrier" in err and kept)
    # panda tracking and export: --overwrite with an input that fails validation
    rc, _ = cli(["panda", "tracking", "--out", "rd4", "--set", "sim.t_final=0.05", "--set", "output.plots=false",
                 "--set", "output.tensorboard=false"], tmp)
    before = files(tmp / "rd4")
    rc2, err = cli(["panda", "tracking", "--out", "rd4", "--overwrite", "--set", "tuned.nn.variance=-1",
                    "--set", "sim.t_final=0.05"], tmp)
    kept = rc == 0 and "result.json" in before and files(tmp / "rd4") == before
    yield ("`panda tracking --overwrite` with a network setting the controller rejects (`tuned.nn.variance=-1`)",
           "error; the old result, config and stamp byte-identical", err + f" (unchanged: {kept})", rc2 == 1 and kept)
    rc, _ = cli(["export", "--out", "rd5", "--set", "phases.segment=0.1", "--set", "phases.collect=0.1",
                 "--set", "phases.learn=0.0", "--set", "phases.apply=0.1", "--verify-steps", "30"], tmp)
    before = files(tmp / "rd5")
    (tmp / "bad.pt").write_bytes(b"not a checkpoint")
    rc2, err = cli(["export", "--out", "rd5", "--overwrite", "--checkpoint", "bad.pt"], tmp)
    kept = rc == 0 and "meta.json" in before and files(tmp / "rd5") == before
    yield ("`export --overwrite --checkpoint` a file that is not a checkpoint",
           "error naming the file; the old export byte-identical", err[:130] + f" (unchanged: {kept})",
           rc2 == 1 and "bad.pt" in err and kept)
    fresh = [(["inner", "eval", "--out", "rd6/sub", "--set", "sim.q0=[5,5]", *tiny_inner], "rd6"),
             (["export", "--out", "rd7/sub", "--checkpoint", "bad.pt"], "rd7"),
             (["panda", "tracking", "--out", "rd8/sub", "--set", "tuned.nn.variance=-1"], "rd8")]
    seen = []
    for args, top in fresh:
        rc, err = cli(args, tmp)
        seen.append((rc, (tmp / top).exists(), err))
    yield ("a validation error found only by building the run (`inner eval` start outside the barrier, `export` "
           "bad checkpoint, `panda tracking` rejected network setting) into a new `--out DIR/sub`",
           "one-line error, no directory created", "; ".join(f"exit {rc}, created {made}" for rc, made, _ in seen),
           all(rc == 1 and not made for rc, made, _ in seen))
    rc, err = cli(["warmstart", "--config", "configs/panda_warmstart.yaml", "--out", "rd10",
                   "--set", "output.docs_copy=docs/img/x.png"], tmp)
    yield ("`output.docs_copy` (the old copy of figures outside `--out`)", "unknown key: error, nothing written",
           err[:120] + "…", rc == 1 and "unknown config key 'output.docs_copy'" in err and not (tmp / "rd10").exists())
    # someone's own result.json (no stamp, no provenance.command): a resumable command must not take it over
    (tmp / "rd11").mkdir()
    (tmp / "rd11" / "result.json").write_text('{"my_experiment": 42}')
    before = files(tmp / "rd11")
    rc, err = cli(["inner", "eval", "--trials", "2", "--batch", "2", "--trials-t-final", "0.05", "--out", "rd11",
                   *tiny_inner], tmp)
    kept = files(tmp / "rd11") == before
    yield ("`inner eval --trials` into an unstamped directory holding someone's `result.json` (`{\"my_experiment\": 42}`)",
           "refused (not positively an inner eval run), the file unchanged", err[:150] + f" (unchanged: {kept})",
           rc == 1 and "not a run of 'inner eval'" in err and kept)
    # --overwrite of a stamped run leaves nothing of it; of an unstamped directory with foreign files, deletes nothing
    rc, _ = cli(["opfb", "train", "--out", "rd12", "--set", "method=pi", *FAST_OPFB], tmp)
    for name in ("checkpoint.pt", "old_figure.png", "history_old.json"):  # what another command's run leaves
        (tmp / "rd12" / name).write_text("old")
    rc2, err = cli(["opfb", "train", "--out", "rd12", "--overwrite", "--set", "method=pi", *FAST_OPFB], tmp)
    left = sorted(n for n in ("checkpoint.pt", "old_figure.png", "history_old.json") if (tmp / "rd12" / n).exists())
    yield ("`opfb train --overwrite` into a stamped run that also holds `checkpoint.pt`, a PNG and a JSON of an "
           "earlier run", "the new run alone: no old file left beside it", f"exit {rc2}, old files left: {left or 'none'}",
           rc == 0 and rc2 == 0 and not left)
    (tmp / "rd13").mkdir()
    for name in ("result.json", "notes.txt", "data.csv"):
        (tmp / "rd13" / name).write_text("mine")
    before = files(tmp / "rd13")
    rc, err = cli(["opfb", "train", "--out", "rd13", "--overwrite", "--set", "method=pi", *FAST_OPFB], tmp)
    kept = files(tmp / "rd13") == before
    yield ("`opfb train --overwrite` into an unstamped directory with `result.json`, `notes.txt`, `data.csv`",
           "refused before anything is removed, naming the foreign files", err[:150] + f" (unchanged: {kept})",
           rc == 1 and "not a torch-hri run's: data.csv, notes.txt" in err and kept)
    # a planted symlink as the lock file (or the stamp): never written through
    (tmp / "victim.txt").write_text("precious\n")
    seen = []
    for name in (".torch-hri-run.lock", "run.json"):
        d = tmp / f"rd14_{name.strip('.').split('.')[0].replace('-', '_')}"
        d.mkdir()
        (d / name).symlink_to(tmp / "victim.txt")
        rc, err = cli(["opfb", "train", "--out", d.name, "--overwrite", "--set", "method=pi", *FAST_OPFB], tmp)
        seen.append((rc, err))
    intact = (tmp / "victim.txt").read_text() == "precious\n"
    yield ("`OUT/.torch-hri-run.lock` (then `OUT/run.json`) a symlink to another file, `opfb train --out OUT --overwrite`",
           "one-line refusal, the link's target untouched", seen[0][1][:140] + f" (target intact: {intact})",
           all(rc == 1 and "is a symbolic link" in err for rc, err in seen) and intact)
    hri_rt = ROOT / "deploy" / "build" / "hri_rt"
    if hri_rt.is_file() and (tmp / "rd5" / "controller.ts").is_file():
        r = subprocess.run([str(hri_rt), "--controller", "rd5/controller.ts", "--scenario", "rd5/scenario.ts",
                            "--model", "rd5/plant.xml", "--seconds", "0.05", "--warmup", "0", "--out", "rt/new"],
                           cwd=tmp, capture_output=True, text=True, timeout=300)
        made = (tmp / "rt" / "new" / "trajectory.csv").is_file()
        obs = (r.stderr.strip().splitlines() or [""])[-1] if r.returncode else f"exit 0, rt/new/trajectory.csv written: {made}"
        ok = r.returncode == 0 and made
    else:
        obs, ok = "skipped: deploy/build/hri_rt is not built here (bash scripts/deploy_check.sh builds it)", True
    yield "`hri_rt --out rt/new` (a directory that does not exist)", "created, as every command creates its `--out`", \
        obs, ok


def cases_numerics(tmp: Path):
    """Checkpoint tensors and Adam groups, seeds, the noise study's own keys, near-singular DARE weights, closed
    plants, documented exception types, size bounds, actuator gear."""
    import copy
    import time
    import tracemalloc

    from torch_hri.inner.rbf import RBFCompensator
    from torch_hri.learning.pretrained import load_compensator, save_checkpoint

    # --- checkpoint tensors: a 2-DOF warm-start network (W: (1, 2, 256)) with one entry replaced by hand
    good = RBFCompensator(2)
    for label, W in (("a scalar", torch.tensor(0.5, dtype=torch.float64)),
                     ("an int64", torch.zeros(1, 2, 256, dtype=torch.int64)),
                     ("a NaN", torch.full((1, 2, 256), float("nan"), dtype=torch.float64))):
        path = tmp / f"w_{label.split()[-1].lower()}.pt"
        save_checkpoint(path, {"residual": good})
        ck = torch.load(path, weights_only=True)
        ck["networks"]["residual"]["state_dict"]["W"] = W
        torch.save(ck, path)
        obs = lib(lambda: load_compensator(path, "residual", n_dof=2)).replace(str(tmp) + "/", "")
        yield (f"warm-start checkpoint with {label} `W` where (1, 2, 256) is expected", "one-line ValueError naming the entry",
               obs, obs.startswith("ValueError: checkpoint") and "entry 'networks.residual.state_dict.W'" in obs)
    # --- a negative step in an inner-train checkpoint, then --resume
    inner = ["inner", "train", "--config", "configs/inner_2dof_ours.yaml", "--out", "it", "--set", "train.horizon=0.05",
             "--set", "train.batch=2", "--set", "train.eval_t_final=0", "--set", "train.checkpoint_every=1"]
    rc, _ = cli(inner + ["--set", "train.steps=1"], tmp)
    orig = torch.load(tmp / "it" / "checkpoint.pt", weights_only=True) if rc == 0 else None
    if rc == 0:
        ck = torch.load(tmp / "it" / "checkpoint.pt", weights_only=True)
        ck["step"] = -1
        torch.save(ck, tmp / "it" / "checkpoint.pt")
    rc, err = cli(inner + ["--set", "train.steps=2", "--resume"], tmp)
    yield ("`inner train --resume` from a checkpoint whose `step` is -1", "one-line error naming the entry, nothing run",
           err, rc == 1 and "entry 'step': expected an integer >= 0, got -1" in err)
    # --- the Adam param group and the `initial` values of that checkpoint, each edited by hand
    for label, edit, entry in (
            ("`betas=(nan, 0.999)`", lambda c: c["optimizer"]["param_groups"][0].update(betas=(float("nan"), 0.999)),
             "entry 'optimizer.param_groups.betas': expected two finite numbers in [0, 1)"),
            ("`amsgrad=True`", lambda c: c["optimizer"]["param_groups"][0].update(amsgrad=True),
             "entry 'optimizer.param_groups.amsgrad': expected False"),
            ("a string in `initial.K2`", lambda c: c["initial"].update(K2="fast"),
             "entry 'initial.K2': expected numbers of shape (2,)")):
        if orig is not None:
            ck = copy.deepcopy(orig)
            edit(ck)
            torch.save(ck, tmp / "it" / "checkpoint.pt")
        before = (tmp / "it" / "result.json").read_bytes() if (tmp / "it" / "result.json").exists() else None
        rc, err = cli(inner + ["--set", "train.steps=2", "--resume"], tmp)
        after = (tmp / "it" / "result.json").read_bytes() if (tmp / "it" / "result.json").exists() else None
        yield (f"`inner train --resume` from a checkpoint with {label}", "one-line error naming the file and entry, "
               "the run untouched", err, rc == 1 and entry in err and "checkpoint.pt" in err and before == after)
    # --- seeds outside [0, 2^63): an error naming the key before --out exists (not a generator's overflow)
    for cmd, key, val in ((["opfb", "train"], "seed", "99999999999999999999999"), (["opfb", "train"], "seed", "-5"),
                          (["inner", "train"], "seed", "99999999999999999999999"),
                          (["demo"], "seed", "99999999999999999999999"), (["demo"], "plant.seed", "-1")):
        out = f"seed_{cmd[0]}_{key}_{val[:3]}"
        rc, err = cli(cmd + ["--out", out, "--set", f"{key}={val}"], tmp)
        yield (f"`{' '.join(cmd)} --set {key}={val}`", "one-line error naming the key and [0, 2^63), no --out", err,
               rc == 1 and key in err and "[0, 2^63)" in err and "Overflow" not in err and not (tmp / out).exists())
    # --- opfb noise: a --set of a key the study sets from its own flags
    for item, flag in (("h=0.5", "--h"), ("gamma=0.9", "--discount-rate"), ("episodes=3", "--episodes")):
        key = item.split("=")[0]
        rc, err = cli(["opfb", "noise", "--out", "N1", "--set", item, "--noise", "0", "--episodes", "4", "--steps", "300",
                       "--seeds", "1", "--methods", "vi"], tmp)
        yield (f"`opfb noise --set {item}` (the study sets `{key}` from `{flag}`)", "error naming the key and the flag, "
               "no --out", err, rc == 1 and f"config key '{key}' is set by the study's {flag} flag" in err
               and err.endswith(f"use {flag}") and not (tmp / "N1").exists())
    # --- DARE weights
    from torch_hri.outer.riccati import solve_discounted_dare

    A, B = torch.tensor([[[0.0, 1], [0, -1]]]), torch.tensor([[[1.0, 0], [2, 1]]])
    A, B = A.double(), B.double()
    R4 = torch.tensor([[[9.0, 3], [3, 1]]], dtype=torch.float64)  # DAREX #4: eigenvalues 10 and 1.1e-16
    obs = lib(lambda: solve_discounted_dare(A, B, torch.eye(2, dtype=torch.float64)[None], R4, 1.0))
    yield ("DARE with DAREX #4's R = [[9, 3], [3, 1]] (eigenvalue 1.1e-16)", "ValueError naming R before the solve",
           obs[:170], obs.startswith("ValueError: R: the input weight must be symmetric positive definite"))
    # --- closed plant, batch mismatch, CUDA without a GPU
    from torch_hri.sim.mujoco_plant import MujocoPlant

    plant = MujocoPlant(1)
    plant.close()
    obs = lib(lambda: plant.step(torch.zeros(1, 7, dtype=torch.float64)))
    yield ("`MujocoPlant.step` after `close()`", "one-line RuntimeError naming the plant", obs,
           obs.startswith("RuntimeError: MujocoPlant.step: the plant (") and "is closed" in obs)
    from torch_hri.inner.config import InnerLoopConfig, build_arm, build_controller

    icfg = InnerLoopConfig()
    ctrl = build_controller("ablf_nn", icfg, build_arm(icfg))
    z3, z2 = torch.zeros(3, 2, dtype=torch.float64), torch.zeros(2, 2, dtype=torch.float64)
    obs = lib(lambda: ctrl(z3, z2, z3, z3, z3, z3))
    yield ("ABLF controller with q of batch 3 and qd of batch 2", "ValueError (not a torch RuntimeError)", obs,
           obs.startswith("ValueError:"))
    if not torch.cuda.is_available():
        obs = lib(lambda: MujocoPlant(1, device="cuda"))
        yield ("`MujocoPlant(device=\"cuda\")` on a machine without a GPU", "one-line ValueError, nothing built", obs,
               obs.startswith("ValueError: device: 'cuda' was requested but no CUDA device is available"))
    # --- sizes bounded before allocation
    from torch_hri.outer.config import OPFBConfig, validate

    for key, val in (("N", 40), ("steps", 10_000_000)):
        rc, err = cli(["opfb", "train", "--out", f"big_{key}", "--set", f"{key}={val}"], tmp)
        tracemalloc.start()
        t0 = time.perf_counter()
        lib(lambda: validate(OPFBConfig(**{key: val})))
        dt, peak = time.perf_counter() - t0, tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        yield (f"`opfb train --set {key}={val}`", "error naming the key in < 1 s, little memory",
               err[:130] + f" (check: {dt * 1e3:.2f} ms, {peak / 1024:.0f} KiB)",
               rc == 1 and f"config key '{key}'" in err and dt < 1.0 and peak < 2**20 and not (tmp / f"big_{key}").exists())
    grid = "\n".join(f"  {k}: [{', '.join(str(0.1 + i * 1e-3) for i in range(100))}]"
                      for k in ("gamma", "h", "noise_std", "P0", "init_scale", "explore_scale"))
    (tmp / "huge_grid.yaml").write_text(f"experiment: opfb train\nmetrics: {{k: K_rel_error}}\ngrid:\n{grid}\n")
    t0 = time.perf_counter()
    rc, err = cli(["sweep", "--config", "huge_grid.yaml", "--out", "hg"], tmp)
    yield ("sweep grid of 6 keys × 100 values (10¹² points)", "error naming the key before any point is listed",
           err[:150] + f" ({time.perf_counter() - t0:.1f} s with start-up)",
           rc == 1 and "config key 'grid'" in err and "1e+12 points" in err)
    # --- an actuator that transmits nothing
    (tmp / "gear0.xml").write_text(
        '<mujoco><worldbody><body name="b"><joint name="j" range="-1 1" limited="true"/>'
        '<geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03" mass="1"/><site name="tcp" pos="0.3 0 0"/></body>'
        '</worldbody><actuator><motor name="m" joint="j" gear="0" ctrlrange="-5 5" ctrllimited="true"/></actuator>'
        '</mujoco>')
    rc, err = cli(["tracking", "--robot", "gear0.xml", "--out", "g0"], tmp)
    yield ("`tracking --robot` with an arm file whose motor has gear=\"0\"", "one-line error naming file, actuator, joint, gear",
           err[:150], rc == 1 and "gear0.xml: actuator 'm' of joint 'j' has gear 0" in err and not (tmp / "g0").exists())


def cases_results(tmp: Path):
    """Results that say what they are: reliable flags, warnings on the console and in report.md."""
    def run(args, env=None):  # the whole stderr: the warning lines are what these cases look at
        r = subprocess.run([sys.executable, "-m", "torch_hri.experiments.cli", *args], cwd=tmp, capture_output=True,
                           text=True, timeout=900, env={**os.environ, "PYTHONPATH": str(ROOT), **(env or {})})
        return r.returncode, [l for l in r.stderr.splitlines() if l.strip()]

    def load(path):
        return json.loads(path.read_text()) if path.is_file() else {}

    rc, err = run(["opfb", "train", "--config", "configs/opfb_paper.yaml", "--out", "biased", "--no-progress",
                   "--set", "method=pi", "--set", "noise_std=1e-4", "--set", "h=0.01", "--set", "discount_rate=1",
                   "--set", "episodes=40"])
    res = load(tmp / "biased" / "result.json")
    yield ("`opfb train` PI through noise 1e-4 at β = 1/s, 40 episodes (stops by its tolerance, K 47× off)",
           "written, marked `reliable: false`, warnings on stderr, exit 3",
           f"exit {rc}, converged {res.get('converged')}, reliable {res.get('reliable')}, K rel err "
           f"{res.get('K_rel_err', float('nan')):.3g}, {sum(l.startswith('warning:') for l in err)} warning lines; "
           f"{(err[-1] if err else '')[9:90]}…",
           rc == 3 and res.get("converged") is True and res.get("reliable") is False
           and "far_from_reference" in res.get("unreliable_reasons", [])
           and all(f"warning: {w}" in err for w in res.get("warnings", [None])))
    rc, err = run(["demo", "--out", "one", "--set", "phases.collect=2"])
    yield ("`demo --set phases.collect=2` (one 2 s episode to learn from)", "one-line error naming the key and the "
           "minimum, nothing written", (err[-1] if err else "")[:130],
           rc == 1 and len(err) == 1 and "phases.collect" in err[0] and "at least 2" in err[0]
           and not (tmp / "one").exists())
    for argv, key, what in ((["--viewer"], "xvfb-run", "`demo --viewer` without a display (DISPLAY unset)"),
                            (["--set", "human.scripted=false"], "human.scripted",
                             "`demo --set human.scripted=false` in batch mode (nobody would push)"),
                            (["--record", "s.json"], "--record", "`demo --record s.json` without `--viewer`"),
                            (["--replay", "configs/hri_demo.yaml"], "--replay",
                             "`demo --replay` of a YAML file instead of a session record"),
                            (["--engine", "fast"], "--engine", "`demo --engine fast`")):
        rc, err = run(["demo", "--out", "live"] + argv, env={"DISPLAY": ""})
        yield (what, "one-line error naming the flag or key, nothing written", (err[-1] if err else "")[:130],
               rc in (1, 2) and len([l for l in err if not l.startswith("usage")]) >= 1 and key in " ".join(err)
               and not (tmp / "live").exists())
    rc, err = run(["demo", "--out", "short", "--config", "configs/hri_demo_ideal.yaml", "--set", "phases.collect=0.6", "--set", "phases.segment=0.3",
                   "--set", "phases.learn=0", "--set", "phases.apply=0", "--set", "output.progress=false",
                   "--set", "output.plots=false", "--set", "output.tensorboard=false"])
    res = load(tmp / "short" / "result.json")
    report = (tmp / "short" / "report.md").read_text() if (tmp / "short" / "report.md").is_file() else ""
    ws = res.get("warnings", [])
    on_stderr = sum(f"warning: {w}" in err for w in ws)
    in_report = sum(f"- {w}" in report for w in ws)
    yield ("a 0.6 s demo (two 0.3 s episodes) whose outer loop warns", "every warning on stderr and in report.md; "
           "exit 3 when an axis is not reliable",
           f"exit {rc}, {len(ws)} warnings: {on_stderr} on stderr, {in_report} in report.md; reliable per axis "
           f"{res.get('opfb', {}).get('reliable')}",
           bool(ws) and on_stderr == len(ws) == in_report and "## Warnings" in report
           and rc == (0 if res.get("reliable") else 3))


def cases_first_contact(tmp: Path):
    """What a user meets first: --help, default configs, metadata, deprecation warnings."""
    import contextlib
    import importlib
    import io
    import re
    import tomllib

    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-m", "torch_hri.experiments.cli", "demo", "--help"], cwd=tmp,
                       capture_output=True, text=True, timeout=300, env=env)
    from torch_hri.config import valid_keys
    from torch_hri.hri.config import HRIDemoConfig

    line = next((l for l in r.stdout.splitlines() if l.startswith("  human.noise_std = ")), "")
    listed = {l.split(" = ", 1)[0].strip() for l in r.stdout.splitlines() if re.match(r"^  \S+ = \S.*  \(", l)}
    keys = valid_keys(HRIDemoConfig)
    yield ("`demo --help`", "every config key in --set's dotted spelling, with default, type, unit",
           f"{len(listed & set(keys))} of {len(keys)} keys, e.g. `{line.strip()}`",
           r.returncode == 0 and line.startswith("  human.noise_std = 0.1  (float, N) ") and set(keys) <= listed)

    # every --set example of every command's --help, through that command's own config (in-process: fast)
    from torch_hri.config import apply_overrides, load_config
    from torch_hri.experiments.arm_tracking import robot_agnostic_config
    from torch_hri.experiments.cli import COMMANDS
    from torch_hri.experiments.sweep import SweepConfig

    configs = {"hri_demo": "torch_hri.hri.config:HRIDemoConfig", "export": "torch_hri.hri.config:HRIDemoConfig",
               "opfb_train": "torch_hri.outer.config:OPFBConfig", "opfb_noise_study": "torch_hri.outer.config:OPFBConfig",
               "inner_eval": "torch_hri.inner.config:InnerLoopConfig",
               "inner_train": "torch_hri.experiments.inner_train:InnerTrainConfig",
               "panda_tracking": "torch_hri.experiments.arm_tracking:PandaTrackingConfig",
               "panda_trials": "torch_hri.experiments.arm_tracking:PandaTrackingConfig",
               "warmstart": "torch_hri.experiments.warmstart:WarmstartConfig",
               "generalization": "torch_hri.experiments.generalization:GeneralizationConfig"}
    checked, bad = 0, []
    for words, (module, _, _) in COMMANDS.items():
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf), contextlib.suppress(SystemExit):
            importlib.import_module(f"torch_hri.experiments.{module}").main(["--help"])
        flat = " ".join(buf.getvalue().split())
        examples = [m.rstrip(";,.") for m in re.findall(r"--set (\S+=\S+)", flat) if not m.startswith("KEY=")]
        default = re.search(r"--config CONFIG YAML config file \(default: the shipped (\S+?)\)", flat)
        for ex in examples:
            checked += 1
            try:
                if module == "tracking":
                    apply_overrides(robot_agnostic_config(), [ex])
                elif module == "sweep":
                    load_config(SweepConfig, "configs/sweep_demo_impedance.yaml", [ex])
                else:
                    name, _, cls = configs[module].partition(":")
                    load_config(getattr(importlib.import_module(name), cls), default and default.group(1), [ex])
            except Exception as e:  # noqa: BLE001 - the case records whatever happened
                bad.append(f"{' '.join(words)}: --set {ex}: {str(e).splitlines()[0][:80]}")
    yield ("the `--set` examples in every command's `--help` (`demo`'s was `gamma=0.99`, a key it lacks)",
           "each resolves through that command's config", bad[0] if bad else f"{checked} examples, all resolve",
           checked >= 20 and not bad)

    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    torch_dep = next(d for d in meta["dependencies"] if d.startswith("torch"))
    ok = (meta.get("requires-python") == ">=3.11" and torch_dep.replace(" ", "") == "torch>=2.13,<3"
          and bool(meta.get("authors")) and meta.get("license") == "Apache-2.0"
          and "Programming Language :: Python :: 3.11" in meta.get("classifiers", []) and "urls" not in meta)
    yield ("the package metadata (`pyproject.toml`)", "authors, licence, classifiers; ranges = what is tested; no made-up URLs",
           f"requires-python {meta.get('requires-python')}, {torch_dep}, {len(meta.get('classifiers', []))} classifiers, "
           f"authors {[a.get('name') for a in meta.get('authors', [])]}, urls: {meta.get('urls', 'none')}", ok)

    r = subprocess.run([sys.executable, "-W", "always::DeprecationWarning", "-W", "always::FutureWarning", "-m",
                        "torch_hri.experiments.cli", "export", "--out", "exp", "--verify-steps", "5"], cwd=tmp,
                       capture_output=True, text=True, timeout=600, env=env)
    dep = [l for l in r.stderr.splitlines() if "DeprecationWarning" in l or "FutureWarning" in l]
    yield ("`torch-hri export` (TorchScript on purpose: `hri_rt` loads it) with deprecation warnings shown",
           "no deprecation warning from our calls (torch 2.13 warns 34 times scripting the double loop)",
           f"exit {r.returncode}, {len(dep)} deprecation warning(s)" + (f": {dep[0][:90]}" if dep else ""),
           r.returncode == 0 and not dep and (tmp / "exp" / "controller.ts").is_file())


def cases_failures(tmp: Path):
    """A controller that fails is recorded by name and the others' results are kept."""
    quiet = ["--set", "sim.t_final=0.2", "--set", "output.plots=false", "--set", "output.tensorboard=false",
             "--set", "output.progress=false"]

    def run(args: list[str]) -> tuple[int, list[str], dict]:
        # the warning lines are the point here, so stderr is read whole (cli() keeps only the last other line)
        r = subprocess.run([sys.executable, "-m", "torch_hri.experiments.cli", *args], cwd=tmp, capture_output=True,
                           text=True, timeout=600, env={**os.environ, "PYTHONPATH": str(ROOT)})
        out = tmp / args[args.index("--out") + 1] / "result.json"
        warn = [l for l in r.stderr.splitlines() if l.startswith("warning:")]
        return r.returncode, warn, json.loads(out.read_text()) if out.exists() else {}

    rc, warn, res = run(["panda", "tracking", "--config", "configs/panda_tracking.yaml", "--out", "fail1",
                         "--set", "sensing.q_noise_std=1.0", *quiet])
    c = res.get("controllers", {})
    pd, ablf = c.get("pd", {}), c.get("ablf_nn", {})
    yield ("`panda tracking --set sensing.q_noise_std=1.0` (1 rad encoder noise: the ABLF refuses the measured "
           "error, outside its barrier)", "ablf_nn recorded as failed with its cause and time, PD's result kept, "
           "exit 3, a warning per failed controller",
           f"exit {rc}, pd average error {pd.get('average_error', float('nan')):.3g} rad, ablf_nn failed "
           f"{ablf.get('failed')} at t = {ablf.get('t_failed_s')} s ({str(ablf.get('cause'))[:60]}…), "
           f"failed {res.get('failed')}, {len(warn)} warnings",
           rc == 3 and pd.get("failed") is False and pd.get("samples") == 200 and ablf.get("failed") is True
           and "outside the barrier" in ablf.get("cause", "") and "ablf_over_pd" not in res
           and len(warn) == len(res.get("failed", [])) >= 1)
    (tmp / "nan_law.py").write_text(
        "import torch\nfrom torch_hri.inner import ControlModule, register_controller, tracking_diag\n"
        "@register_controller('nan_law')\nclass NaNLaw(ControlModule):\n"
        "    def __init__(self, robot, options):\n        super().__init__(robot.n_dof)\n"
        "        self.robot, self.calls = robot, 0\n"
        "    def forward(self, q, qd, q_r, qd_r, qdd_r, f):\n        self.calls += 1\n"
        "        tau = self.robot.gravity(q) - 100.0 * (q - q_r) - 10.0 * (qd - qd_r)\n"
        "        return tau * (float('nan') if self.calls > 20 else 1.0), tracking_diag(q - q_r, qd - qd_r, qd_r, qdd_r)\n")
    rc, warn, res = run(["tracking", "--robot", str(ROOT / "assets" / "ur5e.xml"), "--plugin", "nan_law.py",
                         "--set", "controllers=[pd,nan_law]", "--out", "fail2", *quiet])
    c = res.get("controllers", {})
    pd, bad = c.get("pd", {}), c.get("nan_law", {})
    yield ("plugin controller returning NaN torques after 20 steps, `tracking --robot assets/ur5e.xml`",
           "stopped at the step it returned NaN, recorded by name, PD's result kept, exit 3",
           f"exit {rc}, pd average error {pd.get('average_error', float('nan')):.3g} rad, nan_law failed "
           f"{bad.get('failed')} at t = {bad.get('t_failed_s')} s ({str(bad.get('cause'))[:50]}…), {len(warn)} warning",
           rc == 3 and pd.get("failed") is False and bad.get("failed") is True and bad.get("t_failed_s") == 0.02
           and bad.get("cause", "").startswith("tau: the controller returned NaN") and res.get("failed") == [
               "controllers.nan_law"] and len(warn) == 1)


def cases_details(tmp: Path):
    """Bounded inputs measured in-process, keys a command would ignore, and the details a user meets first."""
    import time
    import tracemalloc

    from torch_hri.config import ConfigError, apply_overrides, load_config
    from torch_hri.outer.config import OPFBConfig

    levels = ["a: &a [x, x, x, x, x, x, x, x, x]"] + [
        f"{n}: &{n} [" + ", ".join([f"*{p}"] * 9) + "]" for p, n in zip("abcdefgh", "bcdefghi")]
    tracemalloc.start()
    t0 = time.perf_counter()
    obs = lib(lambda: apply_overrides(OPFBConfig(), ["gamma=" + "\n".join(levels)]))
    dt, peak = time.perf_counter() - t0, tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    yield ("YAML alias bomb as a `--set` value", "refused in < 1 s and < 100 MB",
           f"{obs[:80]} ({dt * 1e3:.1f} ms, peak {peak / 1e6:.2f} MB)", "alias" in obs and dt < 1 and peak < 100e6)
    big = tmp / "big.yaml"
    big.write_text("# " + "x" * (50 << 20) + "\n")
    t0 = time.perf_counter()
    obs = lib(lambda: load_config(OPFBConfig, big))
    dt = time.perf_counter() - t0
    big.unlink()
    yield "a 50 MB config file", "refused by its size before parsing, in well under a second", \
        f"{obs[:100]} ({dt * 1e3:.1f} ms)", "at most" in obs and dt < 1
    obs = lib(lambda: apply_overrides(OPFBConfig(), ["gamma=[" + "1, " * 1_000_000 + "1]"]))
    yield "`--set gamma=[1, 1, … one million values]`", "one short error line (the value echoed cut)", \
        f"{len(obs)} characters: {obs[:90]}…", "ConfigError" in obs and len(obs) < 300
    # keys a command would ignore
    rc, err = cli(["demo", "--set", "human.noise_std=0.2", "--out", "ig1"], tmp)
    yield ("`demo --set human.noise_std=0.2` (the default demo's force is the joint-torque estimate)", "error naming "
           "the key and why it is ignored, nothing written", err[:150], rc == 1 and "human.noise_std" in err
           and "ignored" in err and not (tmp / "ig1").exists())
    rc, err = cli(["opfb", "train", "--set", "gamma=0.5", "--set", "discount_rate=1", "--out", "ig2", *FAST_OPFB], tmp)
    yield "`opfb train --set gamma=0.5 --set discount_rate=1`", "error: gamma is unused while discount_rate is set", \
        err[:150], rc == 1 and "'gamma' is ignored" in err and not (tmp / "ig2").exists()
    # bounded times
    rc, err = cli(["inner", "eval", "--set", "sim.t_final=1e-5", "--out", "t1"], tmp)
    yield "`inner eval --set sim.t_final=1e-5` (below one step)", "error naming the key, nothing written", err[:150], \
        rc == 1 and "sim.t_final" in err and not (tmp / "t1").exists()
    for val in ("-1", "nan"):
        rc, err = cli(["inner", "eval", "--trials", "2", "--trials-t-final", val, "--out", "t2"], tmp)
        yield f"`inner eval --trials 2 --trials-t-final {val}`", "error naming the flag, nothing written", err[:150], \
            rc == 1 and "--trials-t-final" in err and not (tmp / "t2").exists()
    # what a user meets first
    rc, _ = cli(["opfb", "train", "--out", "m1", "--set", "method=pi", *FAST_OPFB], tmp)
    um = os.umask(0)
    os.umask(um)
    modes = {p.name: oct(p.stat().st_mode & 0o777) for p in (tmp / "m1").glob("*.json")} if rc == 0 else {}
    want = oct(0o666 & ~um)
    yield "result files' permissions", f"the umask's ({want} under umask {oct(um)}), not 0600", \
        f"exit {rc}, {modes}", rc == 0 and modes and all(m == want for m in modes.values())
    r = subprocess.run([sys.executable, "-m", "torch_hri.experiments.cli", "--help"], cwd=tmp, capture_output=True,
                       text=True, timeout=120, env={**os.environ, "PYTHONPATH": str(ROOT)})
    eval_lines = [l for l in r.stdout.splitlines() if "python -m eval" in l]
    yield "`torch-hri --help`", "advertises `torch-hri` commands; `python -m eval.*` only as a checkout's spelling", \
        f"exit {r.returncode}; its python -m eval line: {eval_lines[0].strip()[:90] if eval_lines else 'none'}", \
        r.returncode == 0 and "torch-hri" in r.stdout and all("wheel has torch-hri only" in l for l in eval_lines)
    text = (ROOT / "pyproject.toml").read_text()
    yield "declared dependencies", "pillow (used by the report frames) declared", \
        "pillow declared" if '"pillow' in text else "pillow missing", '"pillow' in text
    rc, _ = cli(["panda", "tracking", "--set", "sim.t_final=0.05", "--set", "controllers=[pd]", "--out", "pt"], tmp)
    from torch_hri.config import to_dict
    from torch_hri.experiments.arm_tracking import PandaTrackingConfig
    import yaml

    ran = yaml.safe_load((tmp / "pt" / "config.yaml").read_text()) if rc == 0 else None
    shipped = json.loads(json.dumps(to_dict(load_config(PandaTrackingConfig, ROOT / "configs" / "panda_tracking.yaml",
                                  ["sim.t_final=0.05", "controllers=[pd]"]))))
    yield "`panda tracking` without `--config`", "runs the shipped configs/panda_tracking.yaml (its tuned gains)", \
        f"exit {rc}, config.yaml equals the shipped config: {ran == shipped}", rc == 0 and ran == shipped


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help="rewrite the table in docs/failure_behaviour.md")
    ap.add_argument("--only", nargs="+", choices=("base", *GROUPS), help="run only these groups (never with --write)")
    args = ap.parse_args()
    if args.write and args.only:
        ap.error("--write rewrites the whole table; run it without --only")
    rows, ok_all = [], True
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        (tmp / "configs").symlink_to(ROOT / "configs")
        groups = {"base": cases, **{g: globals()[f"cases_{g}"] for g in GROUPS}}
        for g, fn in groups.items():
            if args.only and g not in args.only:
                continue
            for inp, exp, obs, ok in fn(tmp):
                ok_all &= bool(ok)
                rows.append(f"| {inp} | {exp} | {obs.replace('|', '/')} | {'pass' if ok else '**FAIL**'} |")
                print(rows[-1], flush=True)
    table = "\n".join(["| input | expected | observed | |", "|---|---|---|---|", *rows])
    if args.write:
        text = DOC.read_text()
        i, j = text.index(BEGIN) + len(BEGIN), text.index(END)
        DOC.write_text(text[:i] + "\n" + table + "\n" + text[j:])
    return 0 if ok_all else 1


if __name__ == "__main__":
    sys.exit(main())
