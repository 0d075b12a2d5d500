"""The demo's engines: the compiled step's module against the eager objects, the compiled code against its eager twin,
the fallbacks and the CLI's record of it."""

import json

import pytest
import torch

from torch_hri.cli import run_cli
from torch_hri.config import apply_overrides, load_config
from torch_hri.hri.config import HRIDemoConfig
from torch_hri.hri.double_loop import DoubleLoop
from torch_hri.hri.engine import CompiledEngine, ENGINES, compile_cache_dir, default_engine

#: two episodes of 0.5 s and a short learn / apply phase: a segment switch, the solve and the law switch
SHORT = ["phases.collect=1", "phases.segment=0.5", "phases.learn=0.5", "phases.apply=0.5", "phases.replay=0",
         "output.progress=false", "output.plots=false", "output.tensorboard=false"]
#: the default config's model identification, short: on for the equivalence test below, off where a test is about
#: something else (it runs before every loop is built)
IDENT_SHORT = ["identification.duration=4"]


def _cfg_of(path, extra=()):
    """The config at ``path`` with SHORT; the default's identification off unless ``extra`` turns it back on."""
    off = ["identification.enabled=false"] if "hri_demo.yaml" in path and "identification.enabled=true" not in extra else []
    return apply_overrides(load_config(HRIDemoConfig, path), list(SHORT) + off + list(extra))


def _cfg(path, extra=()):
    return _cfg_of(path, extra)


def _pair(cfg, **run):
    a = DoubleLoop(cfg)
    ra = a.run(**run)
    b = DoubleLoop(cfg)
    b.engine = CompiledEngine(b, compile=False)
    rb = b.run(**run)
    return a, ra, b, rb


@pytest.mark.parametrize("config", ["configs/hri_demo.yaml", "configs/hri_demo_sensing.yaml",
                                    "configs/hri_demo_ideal.yaml"])
def test_the_compiled_engines_module_is_the_eager_loop(config, one_thread):
    """DemoStepModule (uncompiled) in the loop gives the eager objects' run: every logged quantity, the learned law
    and the network's weights, on the paper's experiment (joint-torque estimate with link-side sensors, command path,
    multisine), with a wrist sensor (its noise drawn from the scenario's stream) and on the idealised demo."""
    extra = ["human.noise_std=0.3"] if "sensing" in config or "ideal" in config else ["identification.enabled=true",
                                                                                      *IDENT_SHORT]
    a, ra, b, rb = _pair(_cfg(config, extra))
    if "identification.enabled=true" in extra:  # the paper's experiment runs on the identified nominal model
        assert a.identification is not None and a.identification.used and b.identification.used
    assert rb.timing["engine"] == "compiled" and ra.timing["engine"] == "eager"
    for key in ("q", "tau", "F", "x", "x_r", "q_r", "z1", "margin", "u", "w_norm", "nn_out", "u_outer", "y_outer"):
        torch.testing.assert_close(rb.logs[key], ra.logs[key], rtol=0, atol=1e-9, msg=key)
    assert float(ra.logs["F"].abs().max()) > 0.5  # a real force went through both
    torch.testing.assert_close(rb.learned.result.L, ra.learned.result.L, rtol=0, atol=1e-9)
    torch.testing.assert_close(b.compensator.W, a.compensator.W, rtol=0, atol=1e-12)  # handed back for the checkpoint
    assert float(a.compensator.W.abs().max()) > 0  # the network did adapt
    # the estimate's error statistics come from the same forces
    assert rb.metrics["force_sensor"]["error_rms_N"] == pytest.approx(ra.metrics["force_sensor"]["error_rms_N"],
                                                                      abs=1e-9)


def test_the_compiled_engine_replays_and_traces_like_eager(one_thread):
    """A short traced run (the engine check's) and a replay under a fixed law give the eager numbers too."""
    from torch_hri.hri.replay import ReplayPlan, held_out_episodes

    cfg = _cfg("configs/hri_demo.yaml")
    ta, tb = {}, {}
    a, _, b, _ = _pair(cfg, max_steps=120, trace=None)
    a.run(max_steps=120, trace=ta)
    b.run(max_steps=120, trace=tb)
    assert ta["q"].shape == (120, 7) and ta["tau"].shape == (120, 7)
    torch.testing.assert_close(tb["q"], ta["q"], rtol=0, atol=1e-12)
    torch.testing.assert_close(tb["tau"], ta["tau"], rtol=0, atol=1e-9)
    plan = ReplayPlan(a.admittance.L * 1.3, held_out_episodes(cfg, 1), 5)
    ra, rb = a.run(replay=plan), b.run(replay=plan)
    torch.testing.assert_close(rb.logs["q"], ra.logs["q"], rtol=0, atol=1e-9)
    torch.testing.assert_close(rb.logs["cost_outer"], ra.logs["cost_outer"], rtol=0, atol=1e-9)
    with pytest.raises(ValueError, match="max_steps"):
        a.run(max_steps=10_000)  # a short run never reaches the learning


def test_engine_choice_fallbacks_and_cache_dir(monkeypatch, tmp_path):
    cfg = _cfg("configs/hri_demo.yaml")
    loop = DoubleLoop(cfg)
    with pytest.raises(ValueError, match="engine: expected one of eager, compiled"):
        loop.use_engine("fast")
    assert loop.use_engine("eager") is None and loop.engine.name == "eager" and loop.engine_check() is None
    cal = DoubleLoop(apply_overrides(cfg, ["sensing.bias_calibration=true"]))
    note = cal.use_engine("compiled")
    assert "bias_calibration" in note and cal.engine.name == "eager"
    monkeypatch.setenv("TORCH_HRI_CACHE_DIR", str(tmp_path / "c"))
    assert compile_cache_dir() == tmp_path / "c"
    monkeypatch.delenv("TORCH_HRI_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "x"))
    assert compile_cache_dir() == tmp_path / "x" / "torch-hri"
    for value, want in (("eager", "eager"), ("compiled", "compiled"), ("", "compiled"), ("bogus", "compiled")):
        monkeypatch.setenv("TORCH_HRI_ENGINE", value)
        assert default_engine() == want
    assert ENGINES == ("eager", "compiled")
    monkeypatch.setenv("TORCH_HRI_COMPILED_BACKEND", "jit")
    with pytest.raises(ValueError, match="TORCH_HRI_COMPILED_BACKEND: expected one of aoti, torch.compile, got 'jit'"):
        CompiledEngine(loop)
    with pytest.raises(ValueError, match="backend: expected one of aoti, torch.compile, got 'fast'"):
        CompiledEngine(loop, backend="fast")


@pytest.mark.slow
def test_demo_cli_compiled_engine_is_checked_and_recorded(tmp_path, monkeypatch, one_thread):
    """The CLI compiles the step (into the cache dir), checks it against eager over the first 100 ms within 1e-9 rad
    and 1e-6 N·m, records that in result.json, and its run agrees with an eager run of the same config."""
    from torch_hri.experiments import hri_demo

    monkeypatch.setenv("TORCH_HRI_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("TORCHINDUCTOR_CACHE_DIR", raising=False)
    # without the encoder's and torque sensor's quantisers: with them a round-off difference becomes a whole quantum at
    # the first rounding tie (after ~0.2 s here) and the runs are two realisations (docs/engine.md)
    sets = sum((["--set", s] for s in SHORT + ["sensing.q_resolution=0", "sensing.tau_resolution=0"]), [])
    assert run_cli(hri_demo.main, ["--out", str(tmp_path / "c"), "--engine", "compiled"] + sets) in (0, 3)
    assert run_cli(hri_demo.main, ["--out", str(tmp_path / "e"), "--engine", "eager"] + sets) in (0, 3)
    rc = json.loads((tmp_path / "c" / "result.json").read_text())
    re = json.loads((tmp_path / "e" / "result.json").read_text())
    eng = rc["engine"]
    assert eng["requested"] == "compiled" and eng["used"] == "compiled" and rc["summary"]["engine"] == "compiled"
    assert eng["check"]["ok"] and eng["check"]["steps"] == 100
    assert eng["check"]["max_abs_dq"] <= 1e-9 and eng["check"]["max_abs_dtau"] <= 1e-6
    assert eng["compile_s"] > 0 and eng["backend"] == "aoti" and eng["cache_dir"] == str(tmp_path / "cache" / "aoti")
    assert (tmp_path / "cache" / "aoti" / eng["package"]).is_file()
    assert re["engine"]["used"] == "eager" and re["engine"]["check"] is None
    # 2 s of closed loop: round-off of the fused arithmetic stays small (1.6e-5 here: a fit on 1 s of data amplifies
    # it; the 30 s demo's is 1e-10, docs/engine.md); a wrong law, noise stream or switch moves K by percents
    Kc, Ke = torch.tensor(rc["K_learned"]), torch.tensor(re["K_learned"])
    assert float((Kc - Ke).norm() / Ke.norm()) < 1e-3


def test_plant_step_with_the_callers_tcp_rotation_is_the_plant_s_own():
    """MujocoPlant.step(tcp_rotation=R): the lever arm from the caller's R (the engines pass theirs) gives the
    FK's own wrench mapping to round-off, forces and moments; a wrong shape or several steps are refused."""
    from torch_hri.sim.mujoco_plant import MujocoPlant

    a, b = MujocoPlant(1, seed=3), MujocoPlant(1, seed=3)
    q0 = a.kin.q_home[None].double()
    sa, sb = a.reset(q0), b.reset(q0)
    tau = torch.full((1, 7), 0.5, dtype=torch.float64)
    for w in (torch.tensor([[3.0, -2.0, 5.0]], dtype=torch.float64),
              torch.tensor([[3.0, -2.0, 5.0, 0.1, 0.2, -0.3]], dtype=torch.float64)):
        for _ in range(30):
            sa, sb = a.step(tau, w, tcp_rotation=a.kin.fk(sa.q)[1]), b.step(tau, w)
        torch.testing.assert_close(sa.q, sb.q, rtol=0, atol=1e-15)
        torch.testing.assert_close(sa.qd, sb.qd, rtol=0, atol=1e-13)
    assert float((sa.q - q0).abs().max()) > 1e-3  # the wrench and torque moved the arm
    with pytest.raises(ValueError, match="tcp_rotation"):
        a.step(tau, w, n_steps=2, tcp_rotation=a.kin.fk(sa.q)[1])
    with pytest.raises(ValueError, match="tcp_rotation"):
        a.step(tau, w, tcp_rotation=torch.eye(3, dtype=torch.float64))


@pytest.mark.slow
def test_the_torch_compile_backend_passes_the_same_check(tmp_path, monkeypatch, one_thread):
    """The other backend (``TORCH_HRI_COMPILED_BACKEND=torch.compile``): Dynamo + Inductor, its first call compiles,
    the later ones skip the guards; it passes the same 100-step check against the eager twin."""
    from torch_hri.hri.engine import select_engine

    monkeypatch.setenv("TORCH_HRI_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("TORCHINDUCTOR_CACHE_DIR", raising=False)
    monkeypatch.setenv("TORCH_HRI_COMPILED_BACKEND", "torch.compile")
    loop = DoubleLoop(_cfg("configs/hri_demo.yaml"))
    rec = select_engine(loop, "compiled", quiet=True)
    assert rec["used"] == "compiled" and rec["backend"] == "torch.compile" and rec["package"] is None
    assert rec["check"]["ok"] and rec["check"]["max_abs_dq"] <= 1e-9 and rec["check"]["max_abs_dtau"] <= 1e-6
    res = loop.run(max_steps=200)  # past the check, on the guard-free path
    assert res.timing["steps"] == 200 and res.timing["engine"] == "compiled"


@pytest.mark.slow
def test_the_aoti_program_copies_rebuilds_and_heals_its_cache(tmp_path, monkeypatch, one_thread):
    """One AOTInductor build (into a scratch cache), then: a deep copy drives its own tensors, not the original's; an
    edit to a tensor the program folded into its code is detected at the next start (a rebuild is asked for); a
    truncated package in the cache is removed and built again instead of turning the engine off."""
    import copy
    import shutil

    monkeypatch.setenv("TORCH_HRI_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("TORCHINDUCTOR_CACHE_DIR", raising=False)
    monkeypatch.setenv("TORCH_HRI_COMPILED_BACKEND", "aoti")
    loop = DoubleLoop(_cfg("configs/hri_demo.yaml"))
    eng = CompiledEngine(loop, quiet=True)
    eng.prepare()
    assert eng.package is not None and eng.package.is_file() and eng._live
    W = eng._compensator().W
    W0 = W.clone()
    # the copy's steps move the copy's weights only
    other = copy.deepcopy(eng)
    q0 = loop.panda.q_home[None].to(torch.float64)
    s0 = torch.zeros(1, 3, 2, dtype=torch.float64)
    s0[0, :, 0] = 0.02
    with torch.no_grad():
        other.start(q0)
        for k in range(30):
            other._call(k, q0, torch.zeros_like(q0), s0, torch.zeros(3, dtype=torch.float64) if k % 10 == 0 else None)
    assert torch.equal(W, W0) and not torch.equal(other._compensator().W, W0)
    # a folded tensor edited: start() asks for the program again
    calls = []
    monkeypatch.setattr(eng, "_load_aoti", lambda q: calls.append(1) or eng._fn)
    with torch.no_grad():
        eng.start(q0)
        assert calls == []
        gain = dict(eng.module.named_parameters())["loop.controller.inner.inner.log_K2"]
        gain.add_(0.01)
        eng.start(q0)
    assert calls == [1]
    # a truncated cache file: removed and built again (the build here copies the good package back)
    good = tmp_path / "good.pt2"
    shutil.copy(eng.package, good)
    eng.package.write_bytes(eng.package.read_bytes()[:1000])
    fresh = CompiledEngine(DoubleLoop(_cfg("configs/hri_demo.yaml")), quiet=True)
    built = []

    def rebuild(ep, path):
        if not path.is_file():
            built.append(path.name)
            shutil.copy(good, path)

    monkeypatch.setattr(fresh, "_build_package", rebuild)
    monkeypatch.setattr(fresh, "_package_key", lambda ep: eng.package.stem[len("step-"):])  # the same cache entry
    fresh.prepare()
    assert built == [eng.package.name] and fresh.package == eng.package
