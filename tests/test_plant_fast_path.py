"""MujocoPlant's one-robot step path (``_step_lean``, the demo's 1 kHz loop) against the general path, bit for bit.

Two plants built as the demo builds its plant (``DoubleLoop``: ``MujocoPlant(1, perturbation=..., seed=...)``),
one forced onto the general path (``_lean = False``), stepped with the same inputs: random torques (some
beyond the torque limits, some exactly at them), TCP wrenches of 3 and 6 components or none, the TCP
orientation from the Panda's FK or none, link wrenches on some steps, resets in between. Every float is
compared by its bits (so -0.0 against 0.0 counts as a difference).
"""

import re
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch

from torch_hri.config import load_config
from torch_hri.hri.config import HRIDemoConfig
from torch_hri.hri.double_loop import DoubleLoop
from torch_hri.robots.perturb import PerturbationConfig
from torch_hri.sim import MujocoPlant, SimulationDiverged

CONFIG = "configs/hri_demo.yaml"


def _bits(x) -> tuple:
    a = np.ascontiguousarray(x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x))
    return a.dtype.str, a.shape, a.tobytes()


def _same(a, b, what: str) -> None:
    assert _bits(a) == _bits(b), f"{what}: {a} != {b}"


def _same_state(sa, sb, what: str) -> None:
    assert type(sa.t) is float and sa.t.hex() == sb.t.hex(), f"{what}: t {sa.t} != {sb.t}"
    for name in ("q", "qd", "tau", "saturated"):
        x, y = getattr(sa, name), getattr(sb, name)
        assert x.dtype == y.dtype and x.device == y.device, f"{what}: {name} {x.dtype}/{x.device} != {y.dtype}/{y.device}"
        _same(x, y, f"{what}: {name}")


def _same_plants(a: MujocoPlant, b: MujocoPlant, what: str) -> None:
    _same(a._state, b._state, f"{what}: state vector")
    _same(a._ctrl, b._ctrl, f"{what}: control buffer")
    _same(a.datas[0].xfrc_applied, b.datas[0].xfrc_applied, f"{what}: xfrc_applied")
    _same(a.datas[0].ctrl, b.datas[0].ctrl, f"{what}: ctrl")
    _same(a.datas[0].qacc_warmstart, b.datas[0].qacc_warmstart, f"{what}: qacc_warmstart")
    _same(a.joint_losses(), b.joint_losses(), f"{what}: joint_losses")
    _same_state(a.state(), b.state(), f"{what}: state()")


@pytest.fixture()
def demo_pair(monkeypatch):
    """(panda, lean plant, reference plant): the demo loop's own plant and a second one built the same way,
    the second forced onto the general path; the lean plant's general path raises unless a test allows it."""
    cfg = load_config(HRIDemoConfig, CONFIG, ["identification.enabled=false"])  # the plant paths are under test
    loop = DoubleLoop(cfg)
    lean = loop.plant
    ref = MujocoPlant(1, perturbation=cfg.plant.perturbation(), seed=cfg.plant.seed)
    ref._lean = False
    for name in ("body_mass", "dof_damping", "dof_frictionloss", "actuator_ctrlrange"):
        _same(getattr(lean.models[0], name), getattr(ref.models[0], name), f"model {name}")
    assert lean._lean and lean._native
    general = lean._step_general
    calls = {"general": 0}

    def counted(*a, **k):
        calls["general"] += 1
        return general(*a, **k)

    monkeypatch.setattr(lean, "_step_general", counted)
    return loop.panda, lean, ref, calls


def _body(plant: MujocoPlant, name: str) -> int:
    return mujoco.mj_name2id(plant.nominal_model, mujoco.mjtObj.mjOBJ_BODY, name)


def test_random_steps_match_the_general_path_bit_for_bit(demo_pair):
    panda, lean, ref, calls = demo_pair
    rng = np.random.default_rng(7)
    lim = lean.torque_limit.numpy()
    link4, hand = _body(lean, "link4"), lean._wrench_body
    counts = dict(saturated=0, body=0, wrench3=0, wrench6=0, none=0, fk=0, at_limit=0)
    _same_plants(lean, ref, "after construction")
    for k in range(300):
        if k == 150:  # a reset to a random state in between: both plants start again from it
            q0 = lean.kin.q_home + torch.tensor(rng.normal(scale=0.1, size=7))
            qd0 = torch.tensor(rng.normal(scale=0.3, size=7))
            _same_state(lean.reset(q0, qd0), ref.reset(q0, qd0), "reset")
            _same_plants(lean, ref, "after reset")
        q = lean.q
        _same(q, ref.q, f"step {k}: q before")
        # the demo's torque: gravity plus a random part; now and then beyond the limits or exactly at them
        tau = panda.gravity(q) + torch.tensor(rng.normal(scale=2.0, size=(1, 7)))
        if k % 7 == 3:
            j = int(rng.integers(7))
            tau[0, j] = float(rng.choice([-1.5, 1.5])) * lim[j]
        if k % 11 == 5:
            j = int(rng.integers(7))
            tau[0, j] = float(rng.choice([-1.0, 1.0])) * lim[j]
            counts["at_limit"] += 1
        if k % 13 == 0:
            tau[0, 1] = -0.0
        kind = k % 5
        if kind == 0:
            wrench = None
            counts["none"] += 1
        elif kind in (1, 2):
            wrench = torch.tensor(rng.normal(scale=8.0, size=(1, 3)))
            counts["wrench3"] += 1
        else:
            wrench = torch.tensor(rng.normal(scale=[8.0, 8.0, 8.0, 1.0, 1.0, 1.0], size=(1, 6)))
            counts["wrench6"] += 1
        if wrench is not None and k % 17 == 4:
            wrench[0, :3] = torch.tensor([0.0, -0.0, 0.0])  # signed zeros through the moment's cross product
        R = panda.fk(q)[1]
        if k % 9 == 2:
            R = None  # the plant's own FK for the lever arm
            counts["fk"] += 1
        body = None
        if k % 4 == 1:
            w = torch.tensor(rng.normal(scale=5.0, size=(1, 6)))
            body = {link4: w} if k % 8 == 1 else {link4: w[0], hand: w}  # (B, 6) or (6,); on the TCP's body too
            counts["body"] += 1
        sa = lean.step(tau, wrench, tcp_rotation=R, body_wrench=body)
        sb = ref.step(tau, wrench, tcp_rotation=R, body_wrench=body)
        counts["saturated"] += int(sa.saturated.any())
        _same_state(sa, sb, f"step {k}")
        assert sa.q is lean.q  # one q object per state, as before
        _same(lean._last_tau, ref._last_tau, f"step {k}: _last_tau")
        _same(lean._last_sat, ref._last_sat, f"step {k}: _last_sat")
        _same(lean.joint_losses(), ref.joint_losses(), f"step {k}: joint_losses")
        _same(lean._ctrl, ref._ctrl, f"step {k}: control buffer")  # a moment's -0.0 would not show in q
        _same(lean.datas[0].xfrc_applied, ref.datas[0].xfrc_applied, f"step {k}: xfrc_applied")
        if k % 25 == 0:
            _same_plants(lean, ref, f"step {k}")
    _same_plants(lean, ref, "the end")
    assert calls["general"] == 0  # every step above took the lean path
    assert all(v > 0 for v in counts.values()), counts
    assert float(lean.joint_losses().abs().max()) > 0.0  # the perturbed plant's friction and damping are in it


def test_non_plain_inputs_take_the_general_path_with_the_same_result(demo_pair):
    panda, lean, ref, calls = demo_pair
    g = panda.gravity(lean.q)
    cases = [
        (g.to(torch.float32), None, None),  # converted by the general path
        (g.clone().requires_grad_(True), torch.ones(1, 3, dtype=torch.float64), None),
        (g, torch.ones(1, 3, dtype=torch.float32), None),
        (g, torch.ones(1, 3, dtype=torch.float64), panda.fk(lean.q)[1].to(torch.float32)),
        (g, None, np.eye(3)[None]),  # unused without a wrench: only its shape is checked
        (torch.tensor([[1e308, 1e308, 0.0, 0.0, 0.0, 0.0, 0.0]], dtype=torch.float64), None, None),  # finite; the
    ]  # quick finiteness sum overflows (and saturation takes it to the limits)
    for i, (tau, wrench, R) in enumerate(cases):
        n = calls["general"]
        _same_state(lean.step(tau, wrench, tcp_rotation=R), ref.step(tau, wrench, tcp_rotation=R), f"case {i}")
        assert calls["general"] == n + 1, f"case {i} did not take the general path"
        _same_plants(lean, ref, f"case {i}")
    # a strided (1, n) view is a plain tensor: the lean path reads it where it lies
    wide = torch.zeros(7, 3, dtype=torch.float64)
    wide[:, 1] = panda.gravity(lean.q)[0]
    n = calls["general"]
    _same_state(lean.step(wide[:, 1][None]), ref.step(wide[:, 1][None]), "strided tau")
    assert calls["general"] == n
    _same_plants(lean, ref, "strided tau")


def _error(plant, *args, **kw):
    try:
        plant.step(*args, **kw)
    except Exception as e:  # noqa: BLE001 -- the type and message are what is compared
        return type(e), str(e)
    return None


def test_bad_inputs_raise_the_same_errors(demo_pair):
    panda, lean, ref, calls = demo_pair
    z = torch.zeros(1, 7, dtype=torch.float64)
    nan, inf = torch.full((1, 7), float("nan"), dtype=torch.float64), torch.zeros(1, 7, dtype=torch.float64)
    inf[0, 3] = float("inf")
    f3 = torch.ones(1, 3, dtype=torch.float64)
    bad_f = torch.tensor([[0.0, float("nan"), 1.0]], dtype=torch.float64)
    R = panda.fk(lean.q)[1]
    cases = [
        ((nan,), {}), ((inf,), {}), ((-inf,), {}), ((torch.zeros(7, dtype=torch.float64),), {}),
        ((torch.zeros(2, 7, dtype=torch.float64),), {}), ((torch.zeros(1, 6, dtype=torch.float64),), {}),
        ((torch.zeros(1, 7, dtype=torch.int64),), {}), (([0.0] * 7,), {}),
        ((z, bad_f), {}), ((z, torch.tensor([[0.0, 0.0, float("-inf")]], dtype=torch.float64)), {}),
        ((z, torch.ones(1, 4, dtype=torch.float64)), {}), ((z, torch.ones(2, 3, dtype=torch.float64)), {}),
        ((z, [1.0, 2.0, 3.0]), {}), ((nan, torch.ones(1, 4, dtype=torch.float64)), {}),  # tau's error first
        ((z, bad_f), {"tcp_rotation": R}), ((z, f3), {"tcp_rotation": R[0]}),
        ((z, f3), {"tcp_rotation": torch.zeros(1, 3, 4, dtype=torch.float64)}),
        ((z, f3), {"n_steps": 0}), ((z, f3), {"n_steps": 1.0}), ((z, f3), {"n_steps": 2, "tcp_rotation": R}),
        ((z, f3), {"tcp_rotation": R, "body_wrench": {99: torch.zeros(6, dtype=torch.float64)}}),
        ((z, f3), {"tcp_rotation": R, "body_wrench": {3: torch.zeros(1, 5, dtype=torch.float64)}}),
        ((z, f3), {"tcp_rotation": R, "body_wrench": {3: torch.full((6,), float("nan"), dtype=torch.float64)}}),
        ((z,), {"body_wrench": {0: torch.zeros(6, dtype=torch.float64)}}),
    ]
    for i, (args, kw) in enumerate(cases):
        ea, eb = _error(lean, *args, **kw), _error(ref, *args, **kw)
        assert ea is not None and ea == eb, f"case {i}: {ea} != {eb}"
    assert lean.t == 0.0 and ref.t == 0.0 and not lean._extra_bodies  # nothing above changed a plant
    _same_plants(lean, ref, "after the errors")
    assert "tau: contains NaN or inf" in _error(lean, nan)[1]
    lean.close(), ref.close()
    for plant in (lean, ref):
        e = _error(plant, z)
        assert e[0] is RuntimeError and "is closed" in e[1]
    assert _error(lean, z) == _error(ref, z)


@pytest.mark.parametrize("how", ["fast", "warning"])
def test_divergence_is_caught_on_the_lean_path(demo_pair, how, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo writes MUJOCO_LOG.TXT into the working directory
    panda, lean, ref, calls = demo_pair
    for plant in (lean, ref):
        plant.step(panda.gravity(plant.q))
    good = lean.q.clone()
    for plant in (lean, ref):  # a state written straight into the plant, as test_mujoco_plant does
        plant._state[0, 8 + 6] = 60.0 if how == "fast" else 1e12
    ea, eb = _error(lean, panda.gravity(good)), _error(ref, panda.gravity(good))
    assert ea is not None and ea[0] is SimulationDiverged and ea == eb
    assert ("|qd| >" if how == "fast" else "MuJoCo instability") in ea[1]
    assert torch.equal(lean.q, good) and lean.t == ref.t
    _same(lean._state, ref._state, "state kept")
    # repaired in place, the plants step on from the kept state (the warning counters were cleared)
    for plant in (lean, ref):
        plant._state[0, 8 + 6] = 0.0
    _same_state(lean.step(panda.gravity(good)), ref.step(panda.gravity(good)), "repaired")
    # the next step after a reset is exact again
    lean.reset(), ref.reset()
    _same_state(lean.step(panda.gravity(lean.q)), ref.step(panda.gravity(ref.q)), "after divergence")
    assert calls["general"] == 0


def test_reset_and_state_writes_between_steps_are_honoured(demo_pair):
    panda, lean, ref, calls = demo_pair
    rng = np.random.default_rng(3)
    f = torch.tensor([[2.0, -1.0, 3.0]], dtype=torch.float64)
    for k in range(40):
        if k % 10 == 9:
            q0 = lean.kin.q_home + torch.tensor(rng.normal(scale=0.05, size=7))
            for plant in (lean, ref):
                plant.reset(q0)
            _same(lean.joint_losses(), torch.zeros(1, 7, dtype=torch.float64), "joint_losses after reset")
        if k % 10 == 4:  # the state vector edited in place (the MjData still holds the old one)
            qd = rng.normal(scale=0.2, size=7)
            for plant in (lean, ref):
                plant._state[0, 8:15] = qd
        if k % 10 == 6:  # a caller editing handed-out tensors in place cannot reach the plant
            lean.q.add_(1.0), lean.state().qd.mul_(3.0), lean.state().tau.zero_()
            ref.q.add_(1.0), ref.state().qd.mul_(3.0), ref.state().tau.zero_()
        tau = panda.gravity(lean.q) + torch.tensor(rng.normal(size=(1, 7)))
        sa = lean.step(tau, f, tcp_rotation=panda.fk(lean.q)[1])
        sb = ref.step(tau, f, tcp_rotation=panda.fk(ref.q)[1])
        _same_state(sa, sb, f"step {k}")
        _same(lean.joint_losses(), ref.joint_losses(), f"step {k}: joint_losses")
    _same_plants(lean, ref, "the end")
    # swapped-in data (as subset() and the learning dataset do) are picked up
    for plant in (lean, ref):
        plant.datas = [mujoco.MjData(plant.models[0])]
        plant.reset()
    _same_state(lean.step(panda.gravity(lean.q), f), ref.step(panda.gravity(ref.q), f), "new data")
    _same_plants(lean, ref, "new data")
    assert calls["general"] == 0


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_other_plant_dtypes_and_batches_keep_working(dtype):
    lean = MujocoPlant(1, dtype=dtype, perturbation=None)
    ref = MujocoPlant(1, dtype=dtype, perturbation=None)
    ref._lean = False
    tau = torch.tensor([[100.0, 1.0, 0.0, -20.0, 0.0, 13.0, -0.5]], dtype=torch.float64)
    f = torch.tensor([[1.0, 2.0, 3.0, 0.1, 0.2, 0.3]], dtype=torch.float64)
    R = lean.kin.fk(lean.q.to(torch.float64))[1]
    for _ in range(5):
        _same_state(lean.step(tau, f, tcp_rotation=R), ref.step(tau, f, tcp_rotation=R), f"{dtype}")
        assert lean.q.dtype == dtype and lean.joint_losses().dtype == dtype
        _same(lean.joint_losses(), ref.joint_losses(), f"{dtype} joint_losses")
    # B > 1 and the rollout path (a batch of one at parallel_threshold 1) stay on the general path
    for plant in (MujocoPlant(3), MujocoPlant(1, parallel_threshold=1)):
        assert not plant._lean
        st = plant.step(torch.zeros(plant.batch_size, 7, dtype=torch.float64),
                        torch.ones(plant.batch_size, 3, dtype=torch.float64))
        assert st.q.shape == (plant.batch_size, 7) and abs(st.t - plant.dt) < 1e-15
        plant.close()


def test_signed_zero_moments_match(demo_pair):
    """np.cross of a zero force gives -0.0 components for some lever signs; the general path then adds 0.0."""
    panda, lean, ref, calls = demo_pair
    rng = np.random.default_rng(11)
    zeros = [(0.0, -0.0, 0.0), (-0.0, 0.0, -0.0), (-0.0, -0.0, -0.0), (0.0, 0.0, 0.0)]
    seen_negative_zero = False
    for k in range(40):
        Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))  # any orientation: the plant takes the caller's
        R = torch.tensor(Q[None])
        f = torch.tensor([zeros[k % 4] + ((-0.0, 0.0, -0.0) if k % 8 >= 4 else ())], dtype=torch.float64)
        g = panda.gravity(lean.q)
        _same_state(lean.step(g, f, tcp_rotation=R), ref.step(g, f, tcp_rotation=R), f"step {k}")
        _same(lean._ctrl_tcp, ref._ctrl_tcp, f"step {k}: TCP body wrench")
        lever = Q @ lean._lever_np
        seen_negative_zero |= bool(np.signbit(np.cross(lever, np.array(zeros[k % 4]))).any())
    assert seen_negative_zero and calls["general"] == 0


def test_joint_losses_sum_rows_as_np_add_at(demo_pair):
    """Edited constraint rows (a -0.0 force, two rows on one dof) sum as the general path's np.add.at."""
    panda, lean, ref, calls = demo_pair
    for plant in (lean, ref):
        plant.step(panda.gravity(plant.q) + 1.0)
    rows = [r for r in range(lean.datas[0].nefc) if lean.datas[0].efc_type[r] == mujoco.mjtConstraint.mjCNSTR_FRICTION_DOF]
    assert len(rows) >= 3
    for plant in (lean, ref):
        d = plant.datas[0]
        d.efc_force[rows[0]] = -0.0
        d.efc_id[rows[2]] = d.efc_id[rows[1]]  # two rows on one dof: summed, in row order
        d.efc_force[rows[1]], d.efc_force[rows[2]] = 0.1, 1e-17
    _same(lean.joint_losses(), ref.joint_losses(), "edited rows")
    assert calls["general"] == 0


@pytest.mark.parametrize("fault", ["warning", "time", "nan", "fast"])
def test_faults_after_mj_step_raise_alike(demo_pair, fault, monkeypatch):
    """What _check looks for, injected after mj_step: both paths raise the same SimulationDiverged."""
    panda, lean, ref, calls = demo_pair
    step = mujoco.mj_step

    def faulty(m, d):
        step(m, d)
        if fault == "warning":  # a warning without MuJoCo's reset (as mjWARN_BADCTRL would be)
            d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number += 1
        elif fault == "time":
            d.time += 0.5
        elif fault == "nan":
            d.qpos[2] = float("nan")
        else:
            d.qvel[-1] = -51.0

    for plant in (lean, ref):
        plant.step(panda.gravity(plant.q))
    before = lean._state.copy()
    monkeypatch.setattr(mujoco, "mj_step", faulty)
    ea, eb = _error(lean, panda.gravity(lean.q)), _error(ref, panda.gravity(ref.q))
    assert ea is not None and ea[0] is SimulationDiverged and ea == eb, (ea, eb)
    _same(lean._state, before, "state kept")
    monkeypatch.setattr(mujoco, "mj_step", step)
    _same_state(lean.step(panda.gravity(lean.q)), ref.step(panda.gravity(ref.q)), "after the fault")
    assert calls["general"] == 0


ARMS = Path(__file__).parent / "data" / "arms"


def _fingers_mid_chain(tmp_path) -> Path:
    """The gripper arm with its fingers on link3, before the last arm joint in qpos order (test_shipped_arms)."""
    text = (ARMS / "gripper_arm.xml").read_text()
    hand = re.search(r"(\s*<body name=\"left_finger\".*?</body>\s*<body name=\"right_finger\".*?</body>)", text, re.S)[1]
    link4 = '<body name="link4" pos="0 0 0.25">'
    text = text.replace(hand, "").replace(link4, hand + "\n" + link4)
    text = text.replace('qpos="0.2 0.4 1.1 0.3 0.03 0.03"', 'qpos="0.2 0.4 1.1 0.03 0.03 0.3"')
    p = tmp_path / "arm.xml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("arm", ["gripper", "fingers_mid_chain", "ur5e", "servo", "coupled", "continuous"])
def test_other_arms_match_the_general_path(arm, tmp_path):
    """Held fingers (servo, equality, activation), arm columns that are not one run of qpos, other arms."""
    path = _fingers_mid_chain(tmp_path) if arm == "fingers_mid_chain" else (
        Path("assets/ur5e.xml") if arm == "ur5e" else ARMS / f"{arm}_arm.xml")
    pert = PerturbationConfig()
    lean, ref = (MujocoPlant(1, path=path, perturbation=pert, seed=4) for _ in range(2))
    ref._lean = False
    if arm == "fingers_mid_chain":
        assert not isinstance(lean._qsel, slice)
    n, rng = lean.n_dof, np.random.default_rng(5)
    body = lean.nominal_model.nbody - 1
    for k in range(120):
        q = lean.q
        tau = lean.kin.gravity(q) + torch.tensor(rng.normal(scale=1.0, size=(1, n)))
        f = torch.tensor(rng.normal(scale=3.0, size=(1, 3 if k % 2 else 6))) if k % 5 else None
        R = lean.kin.fk(q)[1] if k % 3 else None
        bw = {body: torch.tensor(rng.normal(size=6))} if k % 10 == 3 else None
        _same_state(lean.step(tau, f, tcp_rotation=R, body_wrench=bw), ref.step(tau, f, tcp_rotation=R, body_wrench=bw),
                    f"{arm} step {k}")
        _same(lean.joint_losses(), ref.joint_losses(), f"{arm} step {k}: joint_losses")
        _same(lean._ctrl, ref._ctrl, f"{arm} step {k}: control buffer")
    _same(lean._state, ref._state, f"{arm}: state vector")
    _same(lean.datas[0].qpos, ref.datas[0].qpos, f"{arm}: qpos with the held joints")
    _same(lean.datas[0].act, ref.datas[0].act, f"{arm}: activations")
