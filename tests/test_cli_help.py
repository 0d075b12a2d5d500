"""What a user meets first: every command's ``--help`` lists its config keys (dotted, with default, type
and unit), its ``--set`` examples resolve through that command's own config parser, its default config is
the shipped file its docs name, our own calls emit no deprecation warnings, and the package metadata
declares what is tested. The parsers run in-process; only the fresh-import check starts a Python."""

from __future__ import annotations

import dataclasses
import importlib
import re
import subprocess
import sys
import tomllib
import warnings
from pathlib import Path

import pytest
import torch

import torch_hri.config as config_mod
from torch_hri.config import describe_keys, load_config, valid_keys
from torch_hri.experiments.cli import COMMANDS

ROOT = Path(__file__).resolve().parents[1]


def _config_classes() -> dict[tuple[str, ...], type]:
    from torch_hri.experiments.arm_tracking import PandaTrackingConfig
    from torch_hri.experiments.generalization import GeneralizationConfig
    from torch_hri.experiments.inner_train import InnerTrainConfig
    from torch_hri.experiments.sweep import SweepConfig
    from torch_hri.experiments.warmstart import WarmstartConfig
    from torch_hri.hri.config import HRIDemoConfig
    from torch_hri.inner.config import InnerLoopConfig
    from torch_hri.outer.config import OPFBConfig

    return {("demo",): HRIDemoConfig, ("demo", "bench"): HRIDemoConfig, ("opfb", "train"): OPFBConfig, ("opfb", "noise"): OPFBConfig,
            ("inner", "train"): InnerTrainConfig, ("inner", "eval"): InnerLoopConfig,
            ("panda", "tracking"): PandaTrackingConfig, ("panda", "trials"): PandaTrackingConfig,
            ("tracking",): PandaTrackingConfig, ("tracking", "menagerie"): PandaTrackingConfig,
            ("warmstart",): WarmstartConfig,
            ("generalization",): GeneralizationConfig, ("export",): HRIDemoConfig, ("sweep",): SweepConfig}


#: commands without a config (their flags are plain argparse options)
NO_CONFIG = {("opfb", "eval"), ("opfb", "bench"), ("inner", "bench"), ("panda", "bench"), ("deploy", "bench")}
#: arguments a command requires besides --out
REQUIRED = {("tracking",): ["--robot", "assets/ur5e.xml"], ("tracking", "menagerie"): ["tests/data"],
            ("sweep",): ["--config", "configs/sweep_demo_impedance.yaml"]}
#: the shipped config a bare run loads, as the command's docs say (docs/hri_demo.md, deploy.md, panda.md, ...)
DOCUMENTED_DEFAULT = {("demo",): "configs/hri_demo.yaml", ("export",): "configs/hri_demo.yaml",
                      ("panda", "tracking"): "configs/panda_tracking.yaml",
                      ("panda", "trials"): "configs/panda_tracking.yaml",
                      ("opfb", "noise"): "configs/opfb_paper.yaml", ("warmstart",): "configs/panda_warmstart.yaml"}
WITH_CONFIG = sorted(_config_classes())


def _main(words):
    module = COMMANDS[words][0]
    return importlib.import_module(f"torch_hri.experiments.{module}")


def _help(words, capsys) -> str:
    with pytest.raises(SystemExit) as e:
        _main(words).main(["--help"], prog="torch-hri " + " ".join(words))
    assert e.value.code in (0, None)
    return capsys.readouterr().out


def _examples(text: str) -> list[str]:
    """The ``--set KEY=VALUE`` examples of a help text (argparse wraps lines: whitespace is normalised)."""
    flat = " ".join(text.split())
    found = [m.rstrip(";,.]") if m.count("[") < m.count("]") else m.rstrip(";,.") for m in re.findall(r"--set (\S+=\S+)", flat)]
    return [m for m in found if not m.startswith("KEY=")]  # the metavar of the usage line and the listing's title


def _value(cfg, key: str):
    for part in key.split("."):
        cfg = getattr(cfg, part)
    return cfg


class _Resolved(Exception):
    """Raised by the spy once the command's config parser has applied the example."""


def test_every_command_is_classified():
    assert set(COMMANDS) == set(_config_classes()) | NO_CONFIG


@pytest.mark.parametrize("words", WITH_CONFIG, ids=" ".join)
def test_help_lists_every_key_with_default_and_type(words, capsys):
    cls = _config_classes()[words]
    out = _help(words, capsys)
    assert "config keys (--set KEY=VALUE" in out
    lines = {line.split(" = ", 1)[0].strip(): line for line in out.splitlines() if line.startswith("  ") and " = " in line}
    missing = [k for k in valid_keys(cls) if k not in lines]
    assert not missing, f"{' '.join(words)} --help lacks {missing[:5]}"
    for k in valid_keys(cls):  # one line per key: KEY = DEFAULT  (TYPE[, UNIT]) ...
        assert re.match(rf"^  {re.escape(k)} = \S.*  \([^)]+\)", lines[k]), lines[k]


def test_demo_help_shows_units_and_descriptions(capsys):
    out = _help(("demo",), capsys)
    assert "  human.noise_std = 0.1  (float, N) white noise on the measured force" in out
    assert "  phases.apply = 14.0  (float, s) " in out
    assert "  outer.discount_rate = 0.5  (float | null, 1/s) " in out
    assert "  human.stiffness = 200.0  (float, N/m) K_h" in out
    assert " sensing:\n" in out and " top level:\n  seed = 0  (int) " in out  # grouped by section


def test_help_defaults_come_from_the_shipped_config(capsys):
    # the dataclass leaves tuned.ablf.t_max null; configs/panda_tracking.yaml (the default) sets 1.0
    from torch_hri.experiments.arm_tracking import PandaTrackingConfig

    assert PandaTrackingConfig().tuned.ablf.t_max is None
    out = _help(("panda", "tracking"), capsys)
    assert "  tuned.ablf.t_max = 1.0  (float | list[float] | null, rad/s) " in out
    assert "defaults: the shipped configs/panda_tracking.yaml" in out
    # tracking --robot without --config: the robot-agnostic config, per-joint gains null
    out = _help(("tracking",), capsys)
    assert "  pd.K = null  (" in out and "robot-agnostic" in out


@pytest.mark.parametrize("words", WITH_CONFIG, ids=" ".join)
def test_help_examples_resolve_through_the_command(words, capsys, monkeypatch, tmp_path):
    examples = _examples(_help(words, capsys))
    assert examples, f"{' '.join(words)} --help shows no --set example"
    module = _main(words)
    real = config_mod.apply_overrides
    seen = {}

    def spy(cfg, overrides):
        out = real(cfg, overrides)
        if list(overrides) == [seen["example"]]:
            seen["cfg"] = out
            raise _Resolved
        return out

    monkeypatch.setattr(config_mod, "apply_overrides", spy)
    if hasattr(module, "apply_overrides"):  # imported by name (tracking's robot-agnostic default)
        monkeypatch.setattr(module, "apply_overrides", spy)
    threads = torch.get_num_threads()
    try:
        for ex in examples:
            seen.clear()
            seen["example"] = ex
            with pytest.raises(_Resolved):
                module.main(["--set", ex, "--out", str(tmp_path / "run"), *REQUIRED.get(words, [])])
            key, text = ex.split("=", 1)
            assert config_mod._plain(_value(seen["cfg"], key)) == config_mod._plain(config_mod._parse_value(text, key)), ex
    finally:
        torch.set_num_threads(threads)  # export pins one thread before its config is read
    assert not list(tmp_path.iterdir())  # nothing written


@pytest.mark.parametrize("words", sorted(DOCUMENTED_DEFAULT), ids=" ".join)
def test_bare_run_loads_the_documented_config(words, capsys, monkeypatch, tmp_path):
    cls, path = _config_classes()[words], DOCUMENTED_DEFAULT[words]
    module = _main(words)
    real = config_mod.apply_overrides
    seen = {}

    def spy(cfg, overrides):  # the run's own parse (the help's listing is cached and parsed earlier)
        out = real(cfg, overrides)
        seen["cfg"] = out
        raise _Resolved

    _help(words, capsys)  # build the cached listing first, so the spy sees the run's parse only
    monkeypatch.setattr(config_mod, "apply_overrides", spy)
    threads = torch.get_num_threads()
    try:
        with pytest.raises(_Resolved):
            module.main(["--out", str(tmp_path / "run"), *REQUIRED.get(words, [])])
    finally:
        torch.set_num_threads(threads)
        monkeypatch.undo()
    assert seen["cfg"] == load_config(cls, path)
    assert f"default: the shipped {path}" in " ".join(_help(words, capsys).split())


def test_warmstart_default_is_the_shipped_file_not_the_dataclass():
    # the two differ (the fit grid), so the test above would catch a bare run on dataclass defaults
    from torch_hri.experiments.warmstart import WarmstartConfig

    assert load_config(WarmstartConfig, "configs/panda_warmstart.yaml") != WarmstartConfig()


@pytest.mark.parametrize("words", sorted(NO_CONFIG), ids=" ".join)
def test_commands_without_config_show_no_set_example(words, capsys):
    out = _help(words, capsys)
    assert "--set" not in out and "config keys" not in out


@dataclasses.dataclass
class _Inner:
    stiffness: float = 200.0  # K_h [N/m]
    # the comment block above a key
    # spans two lines
    window: int = 4
    speed: float = dataclasses.field(default=1.5, metadata={"unit": "m/s", "help": "from metadata"})  # s, ignored
    rate: float = 2.0  # 1/s, per-second rate β: γ = exp(−β h)
    label: str = "a list [not, a unit]"  # A list of words, not amperes
    gain: float = 3.0  # [rad/s] names another key's unit: λ = other [rad/s]


@dataclasses.dataclass
class _Outer:
    inner: _Inner = dataclasses.field(default_factory=_Inner)
    t_final: float = 30.0  # s


def test_key_docs_read_comments_units_and_metadata():
    docs = {d.key: d for d in describe_keys(_Outer)}
    assert (docs["inner.stiffness"].unit, docs["inner.stiffness"].text) == ("N/m", "K_h")
    assert (docs["inner.window"].unit, docs["inner.window"].text) == ("", "the comment block above a key spans two lines")
    assert (docs["inner.speed"].unit, docs["inner.speed"].text) == ("m/s", "from metadata")
    assert docs["inner.rate"].unit == "1/s" and docs["inner.rate"].text.startswith("per-second rate β")
    assert docs["inner.label"].unit == "" and docs["t_final"].unit == "s"
    assert docs["inner.speed"].type == "float" and docs["inner.label"].default == "a list [not, a unit]"
    assert docs["inner.gain"].unit == "rad/s" and docs["inner.gain"].text.startswith("names another key's unit")


def test_key_docs_without_source_degrade_to_no_units(monkeypatch):
    from torch_hri.hri.config import HRIDemoConfig

    def no_source(obj):
        raise OSError("could not get source code")

    config_mod._comments.cache_clear()
    monkeypatch.setattr(config_mod.inspect, "getsourcelines", no_source)
    try:
        docs = describe_keys(HRIDemoConfig)
        assert [d.key for d in docs] == valid_keys(HRIDemoConfig)
        assert all(d.unit == "" and d.text == "" for d in docs)
        assert {d.key: d.default for d in docs}["human.noise_std"] == 0.1
    finally:
        config_mod._comments.cache_clear()


def test_quiet_torchscript_drops_only_the_torchscript_notices():
    from torch_hri import torchscript
    from torch_hri.sim.libfranka import TorqueRateLimiter

    before = list(warnings.filters)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        scripted = torchscript.script(TorqueRateLimiter(2, 1000.0, 10.0))
        with torchscript.quiet_torchscript():
            warnings.warn("another deprecation", DeprecationWarning)  # not ours to hide
    assert [str(w.message) for w in rec] == ["another deprecation"]
    assert warnings.filters == before
    eager = TorqueRateLimiter(2, 1000.0, 10.0)
    for tau in (torch.tensor([[1.0, -1.0]], dtype=torch.float64), torch.tensor([[5.0, -5.0]], dtype=torch.float64)):
        assert torch.equal(scripted(tau)[0], eager(tau)[0])  # the scripted module still works


_FRESH = r"""
import importlib, pkgutil, re, warnings
warnings.simplefilter("always")
with warnings.catch_warnings(record=True) as rec:
    warnings.simplefilter("always")
    import torch_hri
    root = torch_hri.__path__[0]
    for m in pkgutil.walk_packages(torch_hri.__path__, "torch_hri."):
        importlib.import_module(m.name)
    import torch
    from torch_hri.config import load_config
    from torch_hri.inner.config import InnerLoopConfig
    from torch_hri.experiments.inner_eval import run_scenario
    run_scenario(load_config(InnerLoopConfig, None, ["sim.t_final=0.02"]), progress=False)
    from torch_hri.outer.config import OPFBConfig
    from torch_hri.outer.pipeline import run_opfb
    run_opfb(OPFBConfig(episodes=4, steps=300))
    from torch_hri.hri.config import HRIDemoConfig
    from torch_hri.experiments.export import build_modules
    from torch_hri.deploy.plant import closed_loop
    from torch_hri import torchscript
    cfg, ctrl, scen, model, _, _ = build_modules(HRIDemoConfig())
    closed_loop(ctrl, scen, model, 5)
    torchscript.script(scen)
from torch_hri.torchscript import TORCHSCRIPT_DEPRECATION
bad = [w for w in rec if issubclass(w.category, (DeprecationWarning, FutureWarning, PendingDeprecationWarning))
       and (w.filename.startswith(root) or re.match(TORCHSCRIPT_DEPRECATION, str(w.message)))]
for w in bad:
    print(f"{w.category.__name__} {w.filename}:{w.lineno}: {w.message}")
print(f"checked {len(rec)} warnings")
"""


def test_no_deprecation_warnings_from_our_own_calls():
    r = subprocess.run([sys.executable, "-c", _FRESH], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    lines = r.stdout.strip().splitlines()
    assert lines and lines[-1].startswith("checked "), r.stdout[-2000:]
    assert lines[:-1] == [], "\n".join(lines)


def test_pyproject_declares_the_tested_versions():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert meta["requires-python"] == ">=3.11"
    deps = {re.split(r"[<>=!~ \[]", d, maxsplit=1)[0]: d for d in meta["dependencies"]}
    assert deps["torch"].replace(" ", "") == "torch>=2.13,<3"
    assert "Programming Language :: Python :: 3.11" in meta["classifiers"]
    assert any(c.startswith("Topic :: Scientific/Engineering") for c in meta["classifiers"])
    assert meta["authors"] and meta["license"] == "Apache-2.0"
    for d in meta["dependencies"]:  # every dependency has a lower and an upper bound
        assert ">=" in d and "<" in d.split(">=", 1)[1], d
