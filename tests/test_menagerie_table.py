"""``torch-hri tracking menagerie``: the tracking table over a Menagerie-like checkout of our own files.

The fake checkout holds two of tests/data/arms as vendor folders (one with a scene.xml that includes it
and an mjx variant beside it, one whose mesh files are missing and whose scene picks it over a second arm
file), a floating-base robot, a model without joints and a broken file. Checked: which files are chosen
and why the others are skipped or failed, the table's columns, resume (nothing reruns), a changed
command reruns only its arm, and a run that fails or times out is recorded with its one-line reason. A
model whose texture images are missing runs from a copy without those textures.
"""

import json
import re
import shutil
from pathlib import Path

import mujoco
import numpy as np
import pytest

from torch_hri.cli import EXIT_PARTIAL
from torch_hri.experiments import menagerie

ARMS = Path(__file__).resolve().parent / "data" / "arms"
# the shortest run that still gives every metric: 25 steps of the 2 ms arms, no figures
SHORT = ["--duration", "0.05", "--set", "output.plots=false"]
HEADER = ("| arm | DOF | gripper held | ablf_nn / pd | bounds held | torque-rate violations > 1000 N·m/s "
          "(ablf_nn / pd) | p99 torque rate / pd's (ablf_nn command; its network) | run time [s] | note |")

FLOATING = """<mujoco model="quadruped">
  <worldbody>
    <body name="trunk" pos="0 0 0.4">
      <freejoint name="root"/>
      <geom type="box" size="0.2 0.1 0.05" mass="5"/>
      <body name="leg" pos="0.2 0 0">
        <joint name="hip" axis="0 1 0" range="-1 1"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.3" size="0.02" mass="0.5"/>
      </body>
    </body>
  </worldbody>
  <actuator><motor joint="hip" ctrlrange="-10 10"/></actuator>
</mujoco>
"""
CAMERA = """<mujoco model="camera"><worldbody><body name="cam"><geom type="box" size="0.01 0.01 0.01"/>
<camera name="rgb"/></body></worldbody></mujoco>
"""


def _scene(model: str) -> str:
    return (f'<mujoco model="scene">\n  <include file="{model}"/>\n'
            f'  <worldbody><light pos="0 0 3"/></worldbody>\n</mujoco>\n')


def _with_missing_mesh(xml: str) -> str:
    """``xml`` with a visual mesh on its last link whose file is not there, as a checkout without its meshes."""
    xml = xml.replace('autolimits="true"/>', 'autolimits="true" meshdir="assets"/>\n  '
                      '<asset><mesh name="link3_visual" file="link3.stl"/></asset>', 1)
    return xml.replace('<site name="attachment_site"', '<geom type="mesh" mesh="link3_visual" contype="0" '
                       'conaffinity="0" group="2"/>\n          <site name="attachment_site"', 1)


@pytest.fixture(scope="module")
def checkout(tmp_path_factory):
    root = tmp_path_factory.mktemp("menagerie")
    g = root / "acme_gripper_arm"
    g.mkdir()
    shutil.copy(ARMS / "gripper_arm.xml", g / "gripper_arm.xml")
    shutil.copy(ARMS / "gripper_arm.xml", g / "mjx_gripper_arm.xml")
    (g / "scene.xml").write_text(_scene("gripper_arm.xml"))
    v = root / "vendor_arm"
    v.mkdir()
    (v / "zz_arm.xml").write_text(_with_missing_mesh((ARMS / "servo_arm.xml").read_text()))
    shutil.copy(ARMS / "continuous_arm.xml", v / "aa_continuous.xml")  # first by name, but not the scene's
    (v / "scene.xml").write_text(_scene("zz_arm.xml"))
    (root / "quadruped").mkdir()
    (root / "quadruped" / "robot.xml").write_text(FLOATING)
    (root / "quadruped" / "scene.xml").write_text(_scene("robot.xml"))
    (root / "camera").mkdir()
    (root / "camera" / "camera.xml").write_text(CAMERA)
    (root / "broken").mkdir()
    (root / "broken" / "broken.xml").write_text('<mujoco model="broken"><worldbody><body name="a">\n')
    (root / "assets").mkdir()  # no model file: not a row
    (root / "assets" / "README").write_text("textures\n")
    return root


def _records(out: Path) -> dict:
    doc = json.loads((out / "menagerie_arms.json").read_text())
    return {r["arm"]: r for r in doc["arms"]}


def _row(md: str, arm: str) -> list[str]:
    line = next(ln for ln in md.splitlines() if ln.startswith(f"| {arm} |"))
    return [c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]]


def test_discovery_skips_and_failures(checkout):
    found = {c.name: c for c in menagerie.discover(checkout)}
    assert sorted(found) == ["acme_gripper_arm/gripper_arm.xml", "broken/broken.xml", "camera/camera.xml",
                             "quadruped/robot.xml", "vendor_arm/zz_arm.xml"]
    arm = found["acme_gripper_arm/gripper_arm.xml"]
    assert (arm.status, arm.n_dof, arm.missing_meshes, arm.others) == ("arm", 4, 0, [])  # the mjx copy is no rival
    assert arm.held_joints == ["finger_left", "finger_right"]
    v = found["vendor_arm/zz_arm.xml"]
    assert (v.status, v.n_dof, v.missing_meshes, v.others) == ("arm", 3, 1, ["aa_continuous.xml"])
    q = found["quadruped/robot.xml"]
    assert q.status == "skipped" and q.reason.startswith("floating base (free joint 'root')")
    assert found["camera/camera.xml"].status == "skipped" and "no joints" in found["camera/camera.xml"].reason
    b = found["broken/broken.xml"]
    assert b.status == "failed" and b.reason.startswith("MuJoCo cannot compile the model")
    assert str(checkout) not in b.reason and "\n" not in b.reason
    assert [c.name for c in menagerie.discover(checkout, ["vendor_arm"])] == ["vendor_arm/zz_arm.xml"]
    with pytest.raises(ValueError, match="--only: no folder 'nope'"):
        menagerie.discover(checkout, ["nope"])


def test_table_resume_and_failure_records(checkout, tmp_path, monkeypatch, capsys):
    out = tmp_path / "table"
    argv = [str(checkout), "--out", str(out), *SHORT]
    assert menagerie.main(argv) == EXIT_PARTIAL  # the broken file
    printed = capsys.readouterr().out
    recs = _records(out)
    assert {a: r["status"] for a, r in recs.items()} == {
        "acme_gripper_arm/gripper_arm.xml": "ran", "vendor_arm/zz_arm.xml": "ran", "broken/broken.xml": "failed",
        "camera/camera.xml": "skipped", "quadruped/robot.xml": "skipped"}
    g, v = recs["acme_gripper_arm/gripper_arm.xml"], recs["vendor_arm/zz_arm.xml"]
    assert "--no-meshes" in v["command"] and "--no-meshes" not in g["command"]
    assert "ablations=false" in g["command"] and "sim.t_final=0.05" in g["command"]
    assert (out / g["result"]).is_file() and (out / v["log"]).is_file()
    result = json.loads((out / g["result"]).read_text())
    assert result["task"]["t_final_s"] == 0.05 and result["ablations"] == {} and result["other_settings"] == {}
    assert g["summary"]["ablf_over_pd"] == pytest.approx(result["ablf_over_pd"])
    assert g["summary"]["gripper_held"] and not v["summary"]["gripper_held"]

    md = (out / "menagerie_arms.md").read_text()
    assert HEADER in md and HEADER in printed
    rows = [ln for ln in md.splitlines() if ln.startswith("| ") and not ln.startswith("| arm |")]
    assert len(rows) == 5 and all(len(_row(md, r.split(" | ")[0][2:])) == 9 for r in rows)
    arm, dof, held, ratio, bounds, rates, p99, t, note = _row(md, "acme_gripper_arm/gripper_arm.xml")
    assert (dof, held, bounds) == ("4", "yes", "yes")
    assert float(ratio) == pytest.approx(result["ablf_over_pd"], rel=1e-2)
    assert rates == (f"{result['controllers']['ablf_nn']['torque_rate_violations']} / "
                     f"{result['controllers']['pd']['torque_rate_violations']}")
    assert float(t) > 0
    a, p = result["controllers"]["ablf_nn"], result["controllers"]["pd"]
    cmd, net = p99.split("; ")
    assert float(cmd) == pytest.approx(a["p99_torque_rate"] / p["p99_torque_rate"], rel=0.06)
    assert float(net) == pytest.approx(a["p99_network_torque_rate"] / p["p99_torque_rate"], rel=0.06)
    assert p["p99_network_torque_rate"] == 0.0 and a["p99_network_torque_rate"] > 0.0
    assert p["network_torque_rate_violations"] == 0 and a["network_torque_rate_violations"] >= 0
    assert g["summary"]["controllers"]["ablf_nn"]["network_torque_rate_violations"] == a["network_torque_rate_violations"]
    _, dof, held, *_, note = _row(md, "vendor_arm/zz_arm.xml")
    assert (dof, held) == ("3", "no") and "--no-meshes" in note and "aa_continuous.xml" in note
    *_, ratio, bounds, rates, p99, t, note = _row(md, "quadruped/robot.xml")
    assert (ratio, bounds, rates, p99, t) == ("—", "—", "—", "—", "—") and note.startswith("skipped: floating base")
    assert _row(md, "broken/broken.xml")[-1].startswith("failed: MuJoCo cannot compile")

    # resume: the same command runs nothing again and keeps every row
    stamp = (out / g["result"]).stat().st_mtime_ns

    def no_run(*a, **k):
        raise AssertionError("an unchanged arm was rerun")

    monkeypatch.setattr(menagerie, "_run", no_run)
    assert menagerie.main(argv) == EXIT_PARTIAL
    again = _records(out)
    assert all(again[a]["resumed"] for a in ("acme_gripper_arm/gripper_arm.xml", "vendor_arm/zz_arm.xml"))
    assert (out / g["result"]).stat().st_mtime_ns == stamp
    assert again["acme_gripper_arm/gripper_arm.xml"]["summary"] == g["summary"]
    monkeypatch.undo()

    # a changed command reruns its arm; the tracking run's own one-line refusal becomes the row's reason
    assert menagerie.main([*argv, "--only", "acme_gripper_arm", "--set", "pd.K=[1,2]"]) == EXIT_PARTIAL
    bad = _records(out)["acme_gripper_arm/gripper_arm.xml"]
    assert bad["status"] == "failed" and not bad["resumed"]
    assert bad["reason"] == "pd.K: expected 4 values (one per joint of the robot), got 2"
    assert list(_records(out)) == ["acme_gripper_arm/gripper_arm.xml"]  # --only: this run's rows
    # and a run past --timeout-s is killed and recorded
    assert menagerie.main([*argv, "--only", "vendor_arm", "--timeout-s", "0.3", "--set", "sim.seed=1"]) == EXIT_PARTIAL
    slow = _records(out)["vendor_arm/zz_arm.xml"]
    assert slow["status"] == "failed" and slow["reason"] == "timed out after 0.3 s (--timeout-s)"
    assert not (out / v["result"]).exists()  # the earlier command's result does not pass for this one's
    # kept on resume (it would time out again), unless given longer or --retry-failed
    calls = []

    def fake_run(cmd, log, timeout_s):
        calls.append(timeout_s)
        log.write_text("error: refused again\n")
        return 1, 0.1

    monkeypatch.setattr(menagerie, "_run", fake_run)
    slow_argv = [*argv, "--only", "vendor_arm", "--set", "sim.seed=1"]
    assert menagerie.main([*slow_argv, "--timeout-s", "0.3"]) == EXIT_PARTIAL and calls == []
    assert _records(out)["vendor_arm/zz_arm.xml"]["resumed"]
    assert menagerie.main([*slow_argv, "--timeout-s", "0.6"]) == EXIT_PARTIAL and calls == [0.6]
    assert _records(out)["vendor_arm/zz_arm.xml"]["reason"] == "refused again"
    assert menagerie.main([*slow_argv, "--timeout-s", "0.6"]) == EXIT_PARTIAL and calls == [0.6]
    assert menagerie.main([*slow_argv, "--timeout-s", "0.6", "--retry-failed"]) == EXIT_PARTIAL
    assert calls == [0.6, 0.6]


def test_bad_arguments_write_nothing(checkout, tmp_path):
    out = tmp_path / "x"
    with pytest.raises(ValueError, match="unknown config key 'nope'"):
        menagerie.main([str(checkout), "--out", str(out), "--set", "nope=1"])
    with pytest.raises(ValueError, match="--only: no folder 'missing'"):
        menagerie.main([str(checkout), "--out", str(out), "--only", "missing"])
    with pytest.raises(ValueError, match="--arms: 'nowhere.xml' is not a file"):
        menagerie.main(["--arms", "nowhere.xml", "--out", str(out)])
    with pytest.raises(SystemExit):
        menagerie.main(["--out", str(out)])  # neither CHECKOUT nor --arms
    assert not out.exists()


def test_explicit_arms_list(checkout, tmp_path):
    found = menagerie._explicit(["vendor_arm/aa_continuous.xml", str(ARMS / "servo_arm.xml")], checkout)
    assert [(c.name, c.status, c.n_dof) for c in found] == [("vendor_arm/aa_continuous.xml", "arm", 3),
                                                           ("arms/servo_arm.xml", "arm", 3)]
    assert found[0].continuous_joints == ["base_yaw"]


TEXTURES = """<mujoco>
  <compiler texturedir="textures"/>
  <asset>
    <texture name="paint" type="2d" file="paint.png"/>
    <texture type="2d" file="logo.png"/>
    <texture name="checker" type="2d" builtin="checker" width="8" height="8" rgb1="1 1 1" rgb2="0 0 0"/>
    <material name="painted" texture="paint"/>
    <material name="layered"><layer role="rgb" texture="logo"/></material>
    <material name="checked" texture="checker"/>
  </asset>
</mujoco>
"""


def test_missing_texture_files_are_dropped_not_fatal(tmp_path, monkeypatch):
    """A checkout without its texture images (only visual geoms' colour): the arm runs from a copy of its file
    without those textures, the table says so, the checkout is left as it was, and resume keeps the run."""
    folder = tmp_path / "checkout" / "vendor_textured"
    folder.mkdir(parents=True)
    servo = (ARMS / "servo_arm.xml").read_text()
    arm = folder / "arm.xml"
    arm.write_text(servo.replace('<compiler angle="radian" autolimits="true"/>',
                                 '<compiler angle="radian" autolimits="true"/>\n  <include file="textures.xml"/>', 1)
                   .replace('<site name="attachment_site"', '<geom type="box" size="0.02 0.02 0.02" material="painted" '
                            'contype="0" conaffinity="0" group="2"/><geom type="sphere" size="0.02" material="layered" '
                            'contype="0" conaffinity="0" group="2"/><site name="attachment_site"', 1))
    (folder / "textures.xml").write_text(TEXTURES)
    (folder / "scene.xml").write_text(_scene("arm.xml"))
    with pytest.raises(ValueError, match="paint.png"):
        mujoco.MjModel.from_xml_path(str(arm))  # as shipped, MuJoCo cannot compile it without the images
    before = sorted(p.name for p in folder.iterdir())

    c = menagerie.probe(arm, "vendor_textured/arm.xml")
    assert (c.status, c.n_dof, c.missing_meshes, c.missing_textures) == ("arm", 3, 0, ["paint.png", "logo.png"])
    copy = menagerie._without_textures(arm, tmp_path / "copy" / "arm.xml")
    model, ref = mujoco.MjModel.from_xml_path(str(copy)), mujoco.MjModel.from_xml_string(servo)
    assert (model.ntex, model.nmat) == (1, 3)  # the builtin texture stays, every material stays
    assert np.array_equal(model.body_mass, ref.body_mass) and np.array_equal(model.body_inertia, ref.body_inertia)
    assert model.ngeom == ref.ngeom + 2

    out = tmp_path / "table"
    argv = [str(tmp_path / "checkout"), "--out", str(out), *SHORT]
    assert menagerie.main(argv) == 0
    rec = _records(out)["vendor_textured/arm.xml"]
    assert rec["status"] == "ran" and rec["dropped_textures"] == ["paint.png", "logo.png"]
    robot = Path(rec["command"][rec["command"].index("--robot") + 1])
    assert robot == menagerie.model_copy(out / rec["run_dir"]) and robot.is_file()
    assert json.loads((out / rec["result"]).read_text())["ablf_over_pd"] == pytest.approx(
        rec["summary"]["ablf_over_pd"])
    note = _row((out / "menagerie_arms.md").read_text(), "vendor_textured/arm.xml")[-1]
    assert "texture file(s) missing, textures dropped: paint.png, logo.png" in note
    assert sorted(p.name for p in folder.iterdir()) == before  # nothing written into the checkout

    def no_run(*a, **k):
        raise AssertionError("an unchanged arm was rerun")

    monkeypatch.setattr(menagerie, "_run", no_run)
    assert menagerie.main(argv) == 0 and _records(out)["vendor_textured/arm.xml"]["resumed"]


def _chain(prefix: str, n: int, kind: str = "hinge", tail: str = "") -> str:
    """``n`` nested bodies with one joint each (``kind``), a motor each, ``tail`` inside the last."""
    body = tail
    for i in reversed(range(n)):
        body = (f'<body name="{prefix}{i}" pos="0 0 0.2"><joint name="{prefix}j{i}" type="{kind}" axis="0 1 0" '
                f'range="-1 1"/><geom type="capsule" fromto="0 0 0 0 0 0.2" size="0.02" mass="1"/>{body}</body>')
    return body


def _model(bodies: str, joints: list[str]) -> str:
    motors = "".join(f'<motor joint="{j}" ctrlrange="-10 10"/>' for j in joints)
    return f"<mujoco><worldbody>{bodies}</worldbody><actuator>{motors}</actuator></mujoco>"


@pytest.mark.parametrize("what, xml, reason", [
    ("mobile", _model('<body name="base"><joint name="x" type="slide" axis="1 0 0" range="-5 5"/>'
                      '<geom type="box" size="0.2 0.2 0.1" mass="10"/>'
                      + _chain("a", 3, tail='<site name="tcp"/>') + "</body>", ["x", "aj0", "aj1", "aj2"]),
     "a mobile base or linear axis on the chain"),
    ("bimanual", _model(_chain("l", 3, tail='<site name="tcp"/>') + _chain("r", 3),
                        ["lj0", "lj1", "lj2", "rj0", "rj1", "rj2"]),
     "more than one mechanism on the world"),
    ("gripper", _model('<body name="base"><geom type="box" size="0.05 0.05 0.05" mass="1"/><site name="tcp"/>'
                       + _chain("f", 1, "slide") + "</body>", ["fj0"]),
     "no joint between the world and the TCP"),
    ("hand", _model(_chain("w", 2, tail='<body name="palm" pos="0 0 0.2"><geom type="box" size="0.05 0.05 0.05" '
                                         'mass="0.5"/>' + _chain("i", 2) + _chain("m", 2) + "</body>"),
                    ["wj0", "wj1", "ij0", "ij1", "mj0", "mj1"]),
     "2 joint(s) on the chain to the TCP"),
])
def test_what_is_not_an_arm_is_skipped_with_its_reason(tmp_path, what, xml, reason):
    f = tmp_path / f"{what}.xml"
    f.write_text(xml)
    c = menagerie.probe(f)
    assert c.status == "skipped" and c.reason.startswith(reason), c.reason
