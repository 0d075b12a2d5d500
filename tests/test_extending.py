"""docs/extending.md as a user meets it: its plugin file and its commands run as they stand, and the
registry's rules (options validated like config sections, one-line errors naming the file or key)."""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torch_hri.config import ConfigError, apply_overrides
from torch_hri.inner import registry
from torch_hri.inner.config import InnerLoopConfig, build_arm, build_controllers

ROOT = Path(__file__).resolve().parents[1]
DOC = (ROOT / "docs" / "extending.md").read_text()


def _blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", DOC, re.S)


def plugin_source() -> str:
    """The first Python block of docs/extending.md: the complete plugin file."""
    return _blocks("python")[0]


def _commands() -> list[list[str]]:
    text = _blocks("bash")[0].replace("\\\n", " ")
    return [shlex.split(line) for line in text.splitlines() if line.strip()]


@pytest.fixture(scope="module")
def plugin_file() -> Path:
    """The docs plugin at the one path per test process that tests/test_contract.py also loads (a
    second file registering ``my_pd`` would be refused as a taken name)."""
    import os
    import tempfile

    path = Path(tempfile.gettempdir()) / f"torch_hri_docs_plugin_{os.getpid()}" / "my_laws.py"
    path.parent.mkdir(exist_ok=True)
    path.write_text(plugin_source())
    registry.load_plugins([str(path)])
    return path


def test_the_plugin_file_is_at_most_60_lines():
    src = plugin_source()
    assert len(src.splitlines()) <= 60
    assert '@register_controller("my_pd", options=MyPDOptions)' in src


def _cli(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    code = "import sys; from torch_hri.experiments.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.run([sys.executable, "-c", code, *args], cwd=cwd, capture_output=True, text=True, timeout=900)


@pytest.mark.slow
@pytest.mark.parametrize("which", [0, 1], ids=["panda_tracking", "tracking_ur5e"])
def test_the_documented_commands_run_the_plugin(tmp_path, which):
    """The first two commands of the page, run from a directory holding only my_laws.py (shipped
    configs and models are found by name), give a ``controllers.my_pd`` entry beside ``pd``."""
    (tmp_path / "my_laws.py").write_text(plugin_source())
    cmd = _commands()[which]
    assert cmd[0] == "torch-hri" and "--plugin" in cmd and "controllers=[pd,my_pd]" in cmd
    out = tmp_path / "run"
    args = cmd[1:]
    args[args.index("--out") + 1] = str(out)
    r = _cli(args, tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads((out / "result.json").read_text())
    assert list(res["controllers"]) == ["pd", "my_pd"]
    m = res["controllers"]["my_pd"]
    # a working PD with gravity compensation tracks the circle to well under a centimetre-scale error
    assert 0 < m["average_error"] < 5e-3 and m["joint_limit_violations"] == 0
    assert m["average_error"] < 1.5 * res["controllers"]["pd"]["average_error"]


def test_plugin_runs_in_inner_eval_scenario(plugin_file):
    cfg = apply_overrides(InnerLoopConfig(), ["controllers=[pd,my_pd]", "sim.t_final=0.3",
                                              "controller_options.my_pd.omega=10", f"plugins=[{plugin_file}]"])
    arm = build_arm(cfg)
    ctrls = build_controllers(cfg, arm)
    assert list(ctrls) == ["pd", "my_pd"] and ctrls["my_pd"].omega == 10.0
    q = torch.tensor([[0.4, -0.1]], dtype=torch.float64)
    z = torch.zeros(1, 2, dtype=torch.float64)
    tau, diag = ctrls["my_pd"](q, z, z, z, z, torch.zeros(1, 2, dtype=torch.float64))
    # at rest on the reference's origin: τ = m ⊙ (−ω² q) + G(q), against the arm's own model
    m = torch.diagonal(arm.mass_matrix(q), dim1=-2, dim2=-1)
    torch.testing.assert_close(tau, -100.0 * m * q + arm.gravity(q), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(diag.z1, q)


def test_options_are_validated_like_config_sections(plugin_file):
    with pytest.raises(ConfigError, match=r"controller_options\.my_pd\.omegaa"):
        registry.resolve_controllers(["my_pd"], "arm", {"my_pd": {"omegaa": 3}})
    with pytest.raises(ConfigError, match=r"controller_options\.my_pd\.omega.*number"):
        registry.resolve_controllers(["my_pd"], "arm", {"my_pd": {"omega": "fast"}})
    with pytest.raises(ValueError, match=r"controller_options\.my_law: no controller 'my_law' is registered"):
        registry.resolve_controllers(["pd"], "arm", {"my_law": {}})
    with pytest.raises(ValueError, match=r"controller_options\.pd: controller 'pd' takes no options"):
        registry.resolve_controllers(["pd"], "arm", {"pd": {"K": 1}})
    with pytest.raises(ValueError, match=r"controllers: unknown controller 'my_law'.*--plugin"):
        registry.resolve_controllers(["pd", "my_law"], "arm")
    with pytest.raises(ValueError, match=r"controllers: 'pd' listed twice"):
        registry.resolve_controllers(["pd", "pd"], "arm")
    with pytest.raises(ValueError, match=r"controller 'pid' is not built by this command"):  # pid: the arms only
        registry.resolve_controllers(["pid"], "two_link")
    opts = registry.resolve_controllers(["pd", "my_pd"], "arm", {"my_pd": {"omega": 12}})
    assert opts["pd"] is None and opts["my_pd"].omega == 12.0 and opts["my_pd"].zeta == 1.0


def test_a_constructor_that_raises_names_the_controller_and_its_file(plugin_file):
    cfg = apply_overrides(InnerLoopConfig(), ["controllers=[my_pd]", "controller_options.my_pd.omega=-1",
                                              f"plugins=[{plugin_file}]"])
    with pytest.raises(ValueError, match=r"controller 'my_pd' \(.*my_laws\.py\): ValueError: omega, zeta: must be > 0"):
        build_controllers(cfg, build_arm(cfg))


def test_broken_plugins_are_one_line_errors_naming_the_file(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("import torch\nraise RuntimeError('no robot\\nhere')\n")
    with pytest.raises(registry.PluginError, match=r"^plugins: '.*bad\.py' failed to import: RuntimeError: no robot here$"):
        registry.load_plugins([str(bad)])
    empty = tmp_path / "empty.py"
    empty.write_text("x = 1\n")
    with pytest.raises(registry.PluginError, match="registered no controller"):
        registry.load_plugins([str(empty)])
    with pytest.raises(registry.PluginError, match="does not exist"):
        registry.load_plugins([str(tmp_path / "nothere.py")])
    txt = tmp_path / "laws.txt"
    txt.write_text("x = 1\n")
    with pytest.raises(registry.PluginError, match=r"not a Python file"):
        registry.load_plugins([str(txt)])
    taken = tmp_path / "taken.py"
    taken.write_text("from torch_hri.inner import ControlModule, register_controller\n"
                     "@register_controller('pd')\nclass P(ControlModule):\n    pass\n")
    with pytest.raises(registry.PluginError, match="'pd' is a shipped controller and cannot be replaced"):
        registry.load_plugins([str(taken)])
    assert registry.controller_spec("pd").origin == "torch_hri"  # the shipped one is untouched


def test_registration_rules():
    from dataclasses import dataclass

    from torch_hri.inner import ControlModule, register_controller

    @dataclass
    class NoDefault:
        k: float

    with pytest.raises(registry.PluginError, match="needs a default"):
        register_controller("x_law", options=NoDefault)
    with pytest.raises(registry.PluginError, match="must be lower-case"):
        register_controller("My-Law")(type("L", (ControlModule,), {}))
    with pytest.raises(registry.PluginError, match="expected a ControlModule subclass"):
        register_controller("x_law")(object)
    assert "x_law" not in registry.controller_names()


def test_the_override_reaches_inside_controller_options():
    cfg = apply_overrides(InnerLoopConfig(), ["controller_options.my_pd.omega=20", "controller_options.my_pd.zeta=0.7"])
    assert cfg.controller_options == {"my_pd": {"omega": 20, "zeta": 0.7}}
    with pytest.raises(ConfigError, match="unknown config key 'controller_optionz.my_pd.omega'"):
        apply_overrides(InnerLoopConfig(), ["controller_optionz.my_pd.omega=20"])


def test_inner_eval_cli_runs_the_plugin_in_the_scenario_and_the_trials(tmp_path, plugin_file):
    """``torch-hri inner eval --plugin`` end to end, randomized trials included: the trial shards build
    the plugin from the run's config (its absolute ``plugins`` path), not from this process's state."""
    from torch_hri.cli import run_cli
    from torch_hri.experiments import inner_eval

    out = tmp_path / "run"
    rc = run_cli(inner_eval.main, ["--config", "configs/inner_2dof_paper.yaml", "--plugin", str(plugin_file),
                                   "--set", "controllers=[pd,my_pd]", "--set", "sim.t_final=0.3", "--set", "plots=false",
                                   "--set", "tb_every=0", "--no-progress", "--trials", "4", "--trials-t-final", "0.2",
                                   "--out", str(out)])
    assert rc == 0
    res = json.loads((out / "result.json").read_text())
    assert list(res["controllers"]) == ["pd", "my_pd"] and list(res["trials"]["controllers"]) == ["pd", "my_pd"]
    late = res["controllers"]["my_pd"]["mean_abs_z1_late"]
    assert all(0 <= x < 0.2 for x in late)
    assert res["config"]["plugins"] == [str(plugin_file.resolve())]


def _write(tmp_path, name: str, body: str) -> Path:
    path = tmp_path / name
    path.write_text("import torch\nfrom dataclasses import dataclass\n"
                    "from torch_hri.inner import ControlModule, register_controller, tracking_diag\n" + body)
    return path


def test_a_plugin_that_exits_or_replaces_a_shipped_controller_is_refused_and_rolled_back(tmp_path):
    exits = _write(tmp_path, "exits.py", "@register_controller('exits_law')\nclass L(ControlModule):\n    pass\n"
                                         "raise SystemExit(0)\n")
    with pytest.raises(registry.PluginError, match=r"failed to import: SystemExit"):
        registry.load_plugins([str(exits)])
    assert "exits_law" not in registry.controller_names()  # the half-imported file left nothing behind
    swap = _write(tmp_path, "swap.py", "@register_controller('pd', replace=True)\nclass P(ControlModule):\n    pass\n")
    with pytest.raises(registry.PluginError, match="'pd' is a shipped controller and cannot be replaced"):
        registry.load_plugins([str(swap)])
    assert registry.controller_spec("pd").origin == "torch_hri"


def test_options_of_an_unlisted_controller_are_an_error(plugin_file):
    with pytest.raises(ValueError, match=r"controller_options\.my_pd: 'my_pd' is not in controllers .*unused"):
        registry.resolve_controllers(["pd"], "arm", {"my_pd": {"omega": 5.0}})
    with pytest.raises(ValueError, match=r"'model_based' is not built by this command \(it is built by the two_link"):
        registry.resolve_controllers(["model_based"], "arm")


def test_a_plugin_that_breaks_the_contract_is_refused_before_out_exists(tmp_path):
    from torch_hri.cli import run_cli
    from torch_hri.experiments import inner_eval

    bad = _write(tmp_path, "bad.py", "@register_controller('short_tau')\nclass S(ControlModule):\n"
                                     "    def __init__(self, robot, options):\n        super().__init__(robot.n_dof)\n"
                                     "    def forward(self, q, qd, q_r, qd_r, qdd_r, f):\n"
                                     "        return q[..., :-1], tracking_diag(q - q_r, qd - qd_r, qd_r, qdd_r)\n")
    out = tmp_path / "run"
    args = ["--plugin", str(bad), "--set", "controllers=[short_tau]", "--set", "plots=false", "--no-progress",
            "--out", str(out)]
    assert run_cli(inner_eval.main, args) == 1
    assert not out.exists()
    ctx = registry.ControllerContext(robot=build_arm(InnerLoopConfig()), dialect="two_link")
    with pytest.raises(ValueError, match=r"controller 'short_tau' \(.*bad\.py\): forward returned tau of shape "
                                         r"\(2, 1\); expected \(2, 2\)"):
        registry.check_controller("short_tau", ctx)


def test_inner_eval_judges_a_barrier_free_plugin_against_the_configs_bounds(tmp_path):
    """A law without a barrier of its own (zero torque: the arm falls) must not be reported as holding
    bounds it left: every controller is judged against the config's −k_a < z1 < k_b."""
    from torch_hri.experiments.inner_eval import run_scenario

    zero = _write(tmp_path, "zero.py", "@register_controller('zero_tau')\nclass Z(ControlModule):\n"
                                       "    def __init__(self, robot, options):\n        super().__init__(robot.n_dof)\n"
                                       "    def forward(self, q, qd, q_r, qd_r, qdd_r, f):\n"
                                       "        return torch.zeros_like(q), tracking_diag(q - q_r, qd - qd_r, qd_r, qdd_r)\n")
    cfg = apply_overrides(InnerLoopConfig(), ["controllers=[pd,zero_tau]", "sim.t_final=2.0", f"plugins=[{zero}]"])
    res = run_scenario(cfg, progress=False)
    zr = res["zero_tau"]
    assert float(zr.z1.abs().max()) > 1.2  # it really left the set (k_b = 1.2 rad)
    assert not bool(zr.bounds_held.all()) and float(zr.min_margin.min()) < 0
    assert bool(res["pd"].bounds_held.all())
