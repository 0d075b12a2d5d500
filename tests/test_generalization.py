"""A reduced version of the generalisation study, end to end through both CLIs (short motions, few nodes)."""

import json

import pytest
import torch

from torch_hri.cli import run_cli

TRAIN_SET = ["record.t_final=8.0", "record.amplitude_scales=[1.0]", "record.random_episodes=8",
             "heldout.t_final=3.0", "fit.nodes=96", "fit.variances=[16.0]", "fit.ridges=[1.0e-7,1.0e-5,1.0e-3]",
             "fit.subsample=4", "fit.val_block_s=0.5", "output.progress=false"]
EVAL_SET = ["task.t_final=3.0", "output.progress=false", "output.tensorboard=false",
            "controllers=[nominal_ct,nominal_ct_frozen_nn,ablf_no_nn,ablf_frozen_nn,ablf_nn_warm,ablf_nn_cold]"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    from torch_hri.experiments.warmstart import main

    out = tmp_path_factory.mktemp("warm")
    args = ["--config", "configs/panda_warmstart.yaml", "--out", str(out)]
    for s in TRAIN_SET:
        args += ["--set", s]
    assert main(args) == 0
    return out


@pytest.mark.slow
def test_warmstart_cli_outputs(trained):
    from torch_hri.inner.rbf import RBFCompensator

    ck = torch.load(trained / "rbf.pt", weights_only=False)
    assert set(ck["networks"]) == {"eq47", "residual"}
    spec = ck["networks"]["residual"]["spec"]
    plain = RBFCompensator(7, layout="single", inputs="paper", centres=spec["centres"], variance=spec["variance"],
                           offset=spec["offset"], scale=spec["scale"])
    plain.load_state_dict(ck["networks"]["residual"]["state_dict"])  # a plain RBFCompensator loads it
    assert float(plain.W.abs().max()) > 0
    rep = json.loads((trained / "fit_report.json").read_text())
    for name in ("eq47", "residual"):
        for split in ("train", "validation", "heldout"):
            assert "r2" in rep["networks"][name][split]
        # the full compensation term is dominated by gravity: even a small network explains most of it
        assert rep["networks"][name]["heldout"]["r2"] > (0.5 if name == "eq47" else 0.3)
    assert (trained / "pred_vs_true_heldout.png").is_file() and any((trained / "tb").iterdir())
    # rerun: the datasets and fits are reused (resume), the result is identical
    from torch_hri.experiments.warmstart import main

    args = ["--config", "configs/panda_warmstart.yaml", "--out", str(trained)]
    for s in TRAIN_SET:
        args += ["--set", s]
    assert main(args) == 0
    ck2 = torch.load(trained / "rbf.pt", weights_only=False)
    assert torch.equal(ck2["networks"]["eq47"]["state_dict"]["W"], ck["networks"]["eq47"]["state_dict"]["W"])


@pytest.mark.slow
def test_frozen_network_lowers_the_heldout_error(trained, tmp_path):
    from torch_hri.experiments.generalization import main

    args = ["--config", "configs/panda_generalization.yaml", "--checkpoint", str(trained / "rbf.pt"), "--out", str(tmp_path)]
    for s in EVAL_SET:
        args += ["--set", s]
    assert main(args) == 0
    res = json.loads((tmp_path / "result.json").read_text())
    c = res["controllers"]
    for name, m in c.items():
        for key in ("average_error", "error_variance", "max_abs_error", "bounds_held", "joint_limit_violations",
                    "torque_saturation_fraction"):
            assert key in m, (name, key)
        assert m["joint_limit_violations"] == 0 and m["bounds_held"]
    for name in ("ablf_nn_warm", "ablf_nn_cold"):
        assert "average_error_first_second" in c[name] and c[name]["effective_gain"]["max"] > 0
    assert "effective_gain" not in c["ablf_frozen_nn"]
    # the frozen networks carry over to the motion they never saw
    assert c["nominal_ct_frozen_nn"]["average_error"] < 0.8 * c["nominal_ct"]["average_error"]
    assert c["ablf_frozen_nn"]["average_error"] < 0.5 * c["ablf_no_nn"]["average_error"]
    assert c["ablf_nn_warm"]["average_error_first_second"] < c["ablf_nn_cold"]["average_error_first_second"]
    assert set(res["fit"]) == {"eq47", "residual"} and "heldout" in res["fit"]["residual"]


def test_eval_refuses_a_missing_or_foreign_checkpoint(tmp_path, capsys):
    from torch_hri.experiments.generalization import main

    assert run_cli(main, ["--config", "configs/panda_generalization.yaml", "--checkpoint", str(tmp_path / "x.pt"),
                          "--out", str(tmp_path)]) == 1
    assert "does not exist" in capsys.readouterr().err
    torch.save({"W": torch.zeros(3)}, tmp_path / "foreign.pt")
    assert run_cli(main, ["--config", "configs/panda_generalization.yaml", "--checkpoint", str(tmp_path / "foreign.pt"),
                          "--out", str(tmp_path)]) == 1
    assert "not a torch_hri.rbf_warmstart" in capsys.readouterr().err
    assert run_cli(main, ["--config", "configs/panda_generalization.yaml", "--out", str(tmp_path),
                          "--set", "controllers=[pd,bogus]"]) == 1
