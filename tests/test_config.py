import dataclasses

import pytest

from torch_hri.config import ConfigError, apply_overrides, load_config, valid_keys


@dataclasses.dataclass
class Env:
    mass: float = 1.0
    gains: list[float] = dataclasses.field(default_factory=lambda: [1.0, 2.0])


@dataclasses.dataclass
class Cfg:
    env: Env = dataclasses.field(default_factory=Env)
    gamma: float = 0.3
    N: int = 4
    method: str = "vi"


def test_valid_keys_are_dotted_leaves():
    assert valid_keys(Cfg) == ["env.mass", "env.gains", "gamma", "N", "method"]


def test_yaml_then_overrides(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("env:\n  mass: 2\ngamma: 0.9\n")
    cfg = load_config(Cfg, p, ["env.gains=[3,4.5]", "N=6"])
    assert cfg.env.mass == 2.0 and isinstance(cfg.env.mass, float)
    assert cfg.env.gains == [3.0, 4.5]
    assert cfg.gamma == 0.9 and cfg.N == 6


def test_unknown_key_lists_valid_ones(tmp_path):
    with pytest.raises(ConfigError, match="unknown config key 'env.masss'.*env.mass, env.gains, gamma"):
        apply_overrides(Cfg(), ["env.masss=3"])
    p = tmp_path / "c.yaml"
    p.write_text("gama: 0.9\n")
    with pytest.raises(ConfigError, match="unknown config key 'gama'"):
        load_config(Cfg, p)


def test_bad_values_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="'N': expected an integer"):
        apply_overrides(Cfg(), ["N=2.5"])
    with pytest.raises(ConfigError, match="expected a list"):
        apply_overrides(Cfg(), ["env.gains=3"])
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(Cfg, tmp_path / "nope.yaml")


def test_exponent_without_dot_is_a_float():
    # YAML 1.1 parses "1e-3" as a string; the loader must still take it as a number.
    assert apply_overrides(Cfg(), ["gamma=1e-3"]).gamma == pytest.approx(1e-3)
    with pytest.raises(ConfigError, match="'gamma': expected a number"):
        apply_overrides(Cfg(), ["gamma=fast"])


def test_yaml_alias_bomb_is_refused_fast_and_small(tmp_path):
    """A "billion laughs" config (nine levels of nine-fold aliases: 9⁹ strings once expanded) is refused
    at the first alias, in well under a second and 100 MB, in a file and in --set."""
    import time
    import tracemalloc

    from torch_hri.config import ConfigError, apply_overrides, load_config
    from torch_hri.outer.config import OPFBConfig

    levels = ["a: &a [x, x, x, x, x, x, x, x, x]"]
    for i, name in enumerate("bcdefghi"):
        prev = "abcdefghi"[i]
        levels.append(f"{name}: &{name} [" + ", ".join([f"*{prev}"] * 9) + "]")
    (tmp_path / "bomb.yaml").write_text("\n".join(levels) + "\n")
    tracemalloc.start()
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match=r"bomb\.yaml.*alias '\*a' at line 2: aliases are not allowed"):
        load_config(OPFBConfig, tmp_path / "bomb.yaml")
    with pytest.raises(ConfigError, match=r"config key 'gamma': YAML alias"):
        apply_overrides(OPFBConfig(), ["gamma=" + "; ".join(levels).replace("; ", "\n")])
    elapsed, peak = time.perf_counter() - t0, tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert elapsed < 1.0 and peak < 100e6


def test_duplicate_yaml_keys_and_huge_inputs_are_errors(tmp_path):
    from torch_hri.config import MAX_CONFIG_BYTES, ConfigError, apply_overrides, load_config
    from torch_hri.outer.config import OPFBConfig

    (tmp_path / "dup.yaml").write_text("gamma: 0.3\ncost:\n  R: 1.0\n  R: 2.0\n")
    with pytest.raises(ConfigError, match=r"dup\.yaml': key 'R' appears twice in one mapping \(line 4\)"):
        load_config(OPFBConfig, tmp_path / "dup.yaml")
    (tmp_path / "big.yaml").write_text("# " + "x" * MAX_CONFIG_BYTES + "\n")
    with pytest.raises(ConfigError, match=r"big\.yaml' is \d+ bytes; a config is at most"):
        load_config(OPFBConfig, tmp_path / "big.yaml")
    with pytest.raises(ConfigError) as e:  # the echoed value is cut: the error stays one short line
        apply_overrides(OPFBConfig(), ["gamma=[" + "1, " * 100000 + "1]"])
    assert len(str(e.value)) < 300


def test_strict_loader_keeps_valid_yaml_and_names_odd_keys():
    from torch_hri.config import ConfigError, _yaml_load

    assert _yaml_load("a:\n  <<: {x: 1, y: 2}\n  y: 3\n") == {"a": {"x": 1, "y": 3}}  # an inline merge, no alias
    with pytest.raises(ConfigError, match="the key at line 1 is a list or mapping"):
        _yaml_load("? [1, 2]\n: x\n")


def test_a_key_the_config_ignores_is_an_error(tmp_path):
    """A value a user gives that the resolved config never reads is an error naming it and its cause;
    the command line switching a feature off over a file is not, nor is a run's complete config.yaml."""
    from torch_hri.config import ConfigError, load_config, to_dict
    from torch_hri.hri.config import HRIDemoConfig
    from torch_hri.outer.config import OPFBConfig
    from torch_hri.resources import config_path

    demo, sensing = config_path("hri_demo.yaml"), config_path("hri_demo_sensing.yaml")
    with pytest.raises(ConfigError, match=r"'sensing.q_noise_std' is ignored: sensing.enabled is false.*sensing.enabled"):
        load_config(HRIDemoConfig, demo, ["sensing.enabled=false", "sensing.q_noise_std=1e-4"], reject_ignored=True)
    off = load_config(HRIDemoConfig, sensing, ["sensing.enabled=false"], reject_ignored=True)  # on purpose
    assert off.sensing.enabled is False and off.sensing.q_noise_std == 5e-6
    with pytest.raises(ConfigError, match=r"'sensing.dq_noise_std' is ignored: sensing.dq_source is 'difference'"):
        load_config(HRIDemoConfig, sensing, ["sensing.dq_source=difference", "sensing.dq_noise_std=0.01"],
                    reject_ignored=True)
    with pytest.raises(ConfigError, match=r"'sensing.velocity_guard_damping' is ignored"):
        load_config(HRIDemoConfig, sensing, ["sensing.velocity_guard=false", "sensing.velocity_guard_damping=5"],
                    reject_ignored=True)
    with pytest.raises(ConfigError, match=r"'gamma' is ignored: discount_rate is set"):
        load_config(OPFBConfig, None, ["gamma=0.5", "discount_rate=1"], reject_ignored=True)
    (tmp_path / "both.yaml").write_text("gamma: 0.5\ndiscount_rate: 1.0\n")
    with pytest.raises(ConfigError, match=r"'gamma' is ignored"):
        load_config(OPFBConfig, tmp_path / "both.yaml", reject_ignored=True)
    cfg = load_config(OPFBConfig, config_path("opfb_paper.yaml"), ["discount_rate=1"], reject_ignored=True)
    assert cfg.discount_rate == 1.0  # the command line replaces the file's discount on purpose
    assert load_config(OPFBConfig, tmp_path / "both.yaml").gamma == 0.5  # library use: not checked
    # a run's config.yaml lists every key, the ignored ones included: rerunning it is fine
    import yaml

    (tmp_path / "config.yaml").write_text(yaml.safe_dump(to_dict(load_config(HRIDemoConfig, demo))))
    rerun = load_config(HRIDemoConfig, tmp_path / "config.yaml", reject_ignored=True)
    assert rerun == load_config(HRIDemoConfig, demo)
    with pytest.raises(ConfigError, match=r"'human.noise_std' is ignored"):  # the default's joint-torque estimate
        load_config(HRIDemoConfig, tmp_path / "config.yaml", ["human.noise_std=0.3"], reject_ignored=True)
    with pytest.raises(ConfigError, match=r"'outer.explore_band_hz' is ignored: exploration is not multisine"):
        load_config(HRIDemoConfig, demo, ["outer.exploration=paper", "outer.explore_band_hz=[0.1,1.0]"], reject_ignored=True)
    assert load_config(HRIDemoConfig, demo, ["outer.exploration=paper"], reject_ignored=True).outer.exploration == "paper"
    # an older run's config.yaml lacks the keys added since; it is still a record
    old = yaml.safe_load((tmp_path / "config.yaml").read_text())
    del old["phases"]["segment"], old["outer"]["explore_scale"]
    (tmp_path / "old.yaml").write_text(yaml.safe_dump(old))
    assert load_config(HRIDemoConfig, tmp_path / "old.yaml", reject_ignored=True).outer.gamma == 0.3


SHIPPED_CONFIG_CLASSES = {
    "hri_demo": "torch_hri.hri.config:HRIDemoConfig", "hri_demo_sensing": "torch_hri.hri.config:HRIDemoConfig",
    "hri_demo_ideal": "torch_hri.hri.config:HRIDemoConfig",
    "hri_demo_ur5e": "torch_hri.hri.config:HRIDemoConfig", "inner_2dof_ours": "torch_hri.inner.config:InnerLoopConfig",
    "inner_2dof_paper": "torch_hri.inner.config:InnerLoopConfig", "opfb_ours": "torch_hri.outer.config:OPFBConfig",
    "opfb_paper": "torch_hri.outer.config:OPFBConfig",
    "panda_generalization": "torch_hri.experiments.generalization:GeneralizationConfig",
    "panda_barrier": "torch_hri.experiments.arm_tracking:PandaTrackingConfig",
    "panda_stress": "torch_hri.experiments.arm_tracking:PandaTrackingConfig",
    "panda_tracking": "torch_hri.experiments.arm_tracking:PandaTrackingConfig",
    "ur5e_tracking": "torch_hri.experiments.arm_tracking:PandaTrackingConfig",
    "panda_warmstart": "torch_hri.experiments.warmstart:WarmstartConfig",
    "sweep_demo_impedance": "torch_hri.experiments.sweep:SweepConfig",
    "sweep_panda_gains": "torch_hri.experiments.sweep:SweepConfig",
}


def test_every_shipped_config_sets_only_keys_it_uses():
    import importlib

    from torch_hri.config import load_config
    from torch_hri.resources import config_path

    shipped = sorted(p.stem for p in config_path("hri_demo.yaml").parent.glob("*.yaml"))
    assert shipped == sorted(SHIPPED_CONFIG_CLASSES)  # a new config gets its class here
    for name, where in SHIPPED_CONFIG_CLASSES.items():
        mod, cls = where.split(":")
        load_config(getattr(importlib.import_module(mod), cls), config_path(f"{name}.yaml"), reject_ignored=True)
