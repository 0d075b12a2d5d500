"""Studies of the default demo (docs/hri_demo.md): across seeds, and against the force-error level.

    python scripts/demo_study.py seeds --out DIR [--seeds 0 1 2 3 4] [--jobs 2] [--config FILE] [--set key=value ...]
    python scripts/demo_study.py noise --out DIR [--jobs 2] [--set key=value ...]

``seeds`` runs ``torch-hri demo`` for each seed S (``seed``, ``plant.seed`` and ``sensing.seed`` all S, so the
plant's perturbation, the sensors' noise and the scenario's draws all change) and tabulates the targets per seed,
with the median and the worst axis. ``noise`` runs the collect phase only (the law learned on it, no apply or
replay) for both force sources: the wrist sensor (configs/hri_demo_sensing.yaml) with 0, 0.1, 0.5, 1 and 2 N of
white noise, and the joint-torque estimate (the default config) at 1x and 3x its torque-sensor noise; it writes a
figure of the impedance and K errors against the measured force error.

Each run lives in DIR/<name> (a normal run directory: a finished one is reused, so a study resumes); a run that
fails is recorded in the table with its exit code instead of stopping the study. Writes DIR/<study>.json and
DIR/<study>.md and prints the table.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
QUIET = ["--set", "output.plots=false", "--set", "output.tensorboard=false", "--set", "output.progress=false"]


def run_variant(out: Path, name: str, config: str | None, sets: list[str]) -> dict:
    """One demo run into out/name (reused when it finished before); its row, or the failure."""
    d = out / name
    res = d / "result.json"
    cmd = [sys.executable, "-m", "eval.hri_demo", "--out", str(d), "--overwrite", *QUIET]
    if config:
        cmd += ["--config", config]
    for s in sets:
        cmd += ["--set", s]
    stamp = out / f"{name}.argv.json"
    # a finished run is reused only when it was made by this very command (else it is rerun)
    if not (res.exists() and stamp.exists() and json.loads(stamp.read_text()) == cmd[1:]):
        stamp.unlink(missing_ok=True)
        with open(out / f"{name}.log", "w") as log:
            rc = subprocess.run(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT).returncode
        if not res.exists():
            return {"name": name, "failed": True, "exit_code": rc}
        stamp.write_text(json.dumps(cmd[1:]))
    return {"name": name, **row(json.loads(res.read_text()))}


def seed_sets(seed: int, config: str | None) -> list[str]:
    """The --set values that make seed S everywhere: the sensors' seed only where sensing is on (else it is an
    ignored key, an error)."""
    sys.path.insert(0, str(ROOT))
    from torch_hri.config import load_config
    from torch_hri.hri.config import HRIDemoConfig

    cfg = load_config(HRIDemoConfig, ROOT / (config or "configs/hri_demo.yaml"))
    return [f"seed={seed}", f"plant.seed={seed}"] + ([f"sensing.seed={seed}"] if cfg.sensing.enabled else [])


#: the noise study's variants: (name, config, --set values, the noise level as the table names it)
COLLECT_ONLY = ["phases.learn=0", "phases.apply=0", "phases.replay=0"]
NOISE_VARIANTS = [(f"wrist_ft_{v}N", "configs/hri_demo_sensing.yaml", [f"human.noise_std={v}"], f"wrist_ft, {v} N")
                  for v in (0.0, 0.1, 0.5, 1.0, 2.0)] + [
    (f"estimate_{m}x", None, [f"sensing.tau_noise_std={0.005 * m:g}"], f"joint_torque_estimate, {m}x torque noise")
    for m in (1, 3)]


def row(r: dict) -> dict:
    """The targets of one run (keys of the demo's result.json)."""
    fs = r["force_sensor"]["error_rms_N"]
    ci, cl, co = (r.get(k) for k in ("cost_initial", "cost_learned", "cost_optimal"))
    return {
        "reliable": r.get("reliable"),
        "force_error_rms_N": (sum(v * v for v in fs) / 3) ** 0.5,
        "K_rel_err": r["K_rel_err"],
        "damping_rel_err": r["impedance_rel_err"]["damping"],
        "stiffness_rel_err": r["impedance_rel_err"]["stiffness"],
        "cost_learned_over_optimal": [a / b for a, b in zip(cl, co)] if cl and co else None,
        "cost_learned_over_initial": [a / b for a, b in zip(cl, ci)] if cl and ci else None,
        "bounds_held": r["summary"]["bounds_held"],
        "min_margin_rad": r["summary"]["min_margin_rad"],
        "exploration_rms_N": r.get("exploration_rms_N"),
    }


def table(rows: list[dict]) -> str:
    ok = [r for r in rows if not r.get("failed")]
    head = ("| run | force err rms [N] | ‖K−K*‖/‖K*‖ x, y, z | damping err x, y, z | stiffness err x, y, z | "
            "learned/optimal cost | learned/initial cost | bounds held |\n|---|---|---|---|---|---|---|---|")
    f = lambda v: ", ".join(f"{x:.3f}" for x in v) if v else "n/a"  # noqa: E731
    lines = [head]
    for r in rows:
        if r.get("failed"):
            lines.append(f"| {r['name']} | failed (exit {r['exit_code']}) | | | | | | |")
            continue
        lines.append(f"| {r['name']} | {r['force_error_rms_N']:.2f} | {f(r['K_rel_err'])} | {f(r['damping_rel_err'])} | "
                     f"{f(r['stiffness_rel_err'])} | {f(r['cost_learned_over_optimal'])} | "
                     f"{f(r['cost_learned_over_initial'])} | {r['bounds_held']} |")
    if ok:
        def agg(key, fn):
            vals = [fn(r[key]) for r in ok if r[key] is not None]
            return (statistics.median(vals), max(vals)) if vals else (float("nan"), float("nan"))
        worst = lambda v: max(abs(x) for x in v)  # noqa: E731
        for name, key in (("‖K−K*‖/‖K*‖", "K_rel_err"), ("|damping err|", "damping_rel_err"),
                          ("|stiffness err|", "stiffness_rel_err"), ("learned/optimal cost", "cost_learned_over_optimal"),
                          ("learned/initial cost", "cost_learned_over_initial")):
            med, mx = agg(key, worst)
            lines.append(f"\n{name}, worst axis per run: median {med:.3f}, worst {mx:.3f}")
    return "\n".join(lines)


def noise_figure(rows: list[dict], labels: dict, path: Path) -> None:
    """Worst-axis impedance error and K error against the measured force error, per source."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 2, figsize=(10, 3.8))
    for src, mk in (("wrist_ft", "o-"), ("estimate", "s--")):
        rs = [r for r in rows if r["name"].startswith(src) and not r.get("failed")]
        x = [r["force_error_rms_N"] for r in rs]
        imp = [max(max(abs(v) for v in r["damping_rel_err"]), max(abs(v) for v in r["stiffness_rel_err"])) for r in rs]
        K = [max(r["K_rel_err"]) for r in rs]
        name = "wrist F/T sensor" if src == "wrist_ft" else "joint-torque estimate"
        axs[0].plot(x, imp, mk, label=name)
        axs[1].plot(x, K, mk, label=name)
    for ax, t, lim in ((axs[0], "worst |damping or stiffness error|", 0.10), (axs[1], "worst ‖K−K*‖/‖K*‖", 0.15)):
        ax.axhline(lim, color="gray", lw=0.8, ls=":")
        ax.set_xlabel("rms force error over the collect phase [N]")
        ax.set_title(t)
        ax.set_yscale("log")
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("study", choices=("seeds", "noise"))
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--config", default=None)
    ap.add_argument("--set", dest="extra", action="append", default=[], metavar="key=value")
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    if a.study == "seeds":
        jobs = [(f"seed_{s}", a.config, seed_sets(s, a.config) + a.extra) for s in a.seeds]
        labels = {}
    else:
        jobs = [(n, c, COLLECT_ONLY + sets + a.extra) for n, c, sets, _ in NOISE_VARIANTS]
        labels = {n: lab for n, _, _, lab in NOISE_VARIANTS}
    with ThreadPoolExecutor(max(1, a.jobs)) as ex:
        rows = list(ex.map(lambda j: run_variant(a.out, *j), jobs))
    (a.out / f"{a.study}.json").write_text(json.dumps(rows, indent=2))
    t = table(rows)
    if a.study == "noise":
        noise_figure(rows, labels, a.out / "force_noise.png")
    (a.out / f"{a.study}.md").write_text(t + "\n")
    print(t)
    return 0 if all(not r.get("failed") for r in rows) else 3


if __name__ == "__main__":
    raise SystemExit(main())
