"""The Table II comparison on every fixed-base arm of a MuJoCo Menagerie checkout, as one table.

    torch-hri tracking menagerie CHECKOUT --out DIR [--only NAME[,NAME]] [--arms FILE ...] [--duration S]
        [--timeout-s S] [--no-collisions] [--retry-failed] [--overwrite] [--config FILE] [--set key=value ...]
    python -m eval.menagerie_arms ...    bash scripts/menagerie_arms.sh CHECKOUT DIR [args ...]

Nothing of the Menagerie ships with torch-hri: fetch it yourself
(``git clone https://github.com/google-deepmind/mujoco_menagerie``).

**Discovery.** Every folder ``CHECKOUT/*/`` holding ``*.xml`` files (``--only`` restricts the folders;
``--arms`` names files instead). ``scene*.xml`` files are never models, ``*mjx*`` and ``*_nohand``-style
variants only when the folder has nothing else. Each remaining file is compiled (with ``--no-meshes``
when any of its mesh files is missing, as the run will be; without the textures whose image files are
missing, which only colour the visual geoms: the arm then runs from a copy of the file without them,
``DIR/arms/<folder>/<stem>.notextures.xml``, its includes inlined and its asset folders absolute) and checked by
:func:`torch_hri.robots.arm_spec.arm_spec`. Skipped, with the reason in the table's note: a model
without joints, a floating base (a free joint: humanoids, quadrupeds, drones), a ball joint, a slide
joint on the chain (a mobile base or linear axis), a second mechanism on the world (a bimanual model),
no joint between the world and the TCP (a hand or gripper on its own), fewer than 3 arm joints (a hand
on a wrist). A file MuJoCo cannot compile, or that ``arm_spec`` refuses for any other reason (an arm
it cannot drive), is recorded as failed with that one line. Of the files a folder holds that are arms,
the one its ``scene.xml`` includes wins, then a name the folder's name contains (``gen3`` in
``kinova_gen3``), then the first by name; the others are named in the note (``--arms`` runs them).

**Each arm** runs ``torch-hri tracking --robot FILE`` (:mod:`torch_hri.experiments.tracking`, the
robot-agnostic config unless ``--config``) in its own process, killed after ``--timeout-s`` (600 s),
with ``--set sim.t_final=<--duration>`` (5 s: one period of the circle) ``also_run_other_settings=false
ablations=false output.tensorboard=false`` and then the user's ``--set`` (which win). Its run directory
is ``DIR/arms/<folder>/<stem>/`` (result.json, figures), its output ``<stem>.log`` and its table row
``<stem>.record.json`` beside it, written as soon as it ends.

**Resume.** A second run into the same ``DIR`` keeps every arm whose command (file name, SHA-256 of the
file and of ``--config``, flags, ``--set`` list) is unchanged and whose result.json is there; a failed
arm is kept too unless ``--retry-failed``. ``--overwrite`` starts from scratch.

**Output.** ``DIR/menagerie_arms.json`` (``arms``: one record per folder or file, ``status`` one of
``ran``, ``partial`` (a controller failed: tracking's exit status 3), ``failed``, ``skipped``) and
``DIR/menagerie_arms.md``, also printed, with the columns: arm, DOF (arm joints), gripper held (the
file has held joints), ablf_nn / pd (the ratio of the *average* joint error, mean over samples and
joints of \\|q − q_r\\|: result.json ``ablf_over_pd``, the metric of the README's any-arm row), bounds
held (ablf_nn inside its barrier at every sample), torque-rate violations of ablf_nn / pd ((sample,
joint) pairs whose pre-limiter command changes faster than ``sensing.max_torque_rate``, 1000 N·m/s),
p99 torque rate / pd's (ablf_nn's command and its network's own torque ŴᵀS, each over PD's command p99),
run time [s] (the arm's process, start to end), note.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any, Optional, Sequence

import mujoco

from torch_hri.cli import EXIT_PARTIAL, experiment_parser
from torch_hri.config import apply_overrides, load_config, to_dict
from torch_hri.io import atomic_write_json, atomic_write_text
from torch_hri.robots.arm_spec import arm_spec
from torch_hri.robots.serial_arm import _mesh_file, compile_mjcf_file
from torch_hri.runs import prepare_run_dir, provenance, read_stamp

from .arm_tracking import PandaTrackingConfig, robot_agnostic_config

__all__ = ["Candidate", "discover", "probe", "arm_command", "model_copy", "summarise", "table", "main", "COMMAND",
           "SHORT_OVERRIDES", "DEFAULT_TIMEOUT_S", "RECORD_FORMAT"]

#: the command as run.json and provenance record it
COMMAND = "tracking menagerie"
#: format tag of menagerie_arms.json and of each arm's record
RECORD_FORMAT = "torch_hri.menagerie_arms/1"
#: applied before the user's --set: a table needs the main comparison only
SHORT_OVERRIDES = ("also_run_other_settings=false", "ablations=false", "output.tensorboard=false")
#: seconds an arm's tracking run may take before it is killed
DEFAULT_TIMEOUT_S = 600.0
#: an arm needs at least this many joints on its chain: fewer is a hand on a wrist or a pan-tilt unit
MIN_ARM_JOINTS = 3

_DEMOTED = re.compile(r"mjx|no_?(hand|gripper|grip|ee|tool)|without", re.IGNORECASE)
_INCLUDE = re.compile(r"<include\s[^>]*file\s*=\s*[\"']([^\"']+)[\"']", re.IGNORECASE)
# arm_spec's refusals that say "this is no fixed-base serial arm" rather than "this arm cannot be driven"
_NOT_AN_ARM = ((re.compile(r"slide joint on the chain|no chain of hinge joints hangs off the world"),
                "a mobile base or linear axis on the chain, not a serial arm of hinges"),
               (re.compile(r"does not hang off it"), "more than one mechanism on the world (a bimanual or "
                                                      "multi-robot model)"),
               (re.compile(r"chain from the world to the TCP .* has no joints"),
                "no joint between the world and the TCP (a hand or gripper on its own)"))


@dataclasses.dataclass
class Candidate:
    """One model file and what the probe found: ``status`` is ``"arm"`` (tracking can be tried),
    ``"skipped"`` (not a fixed-base serial arm) or ``"failed"`` (broken, or an arm ``arm_spec`` refuses);
    ``reason`` the one line why (empty for an arm); the arm's facts when ``arm_spec`` accepted it."""

    path: Path
    name: str  # "<folder>/<file>" as the table shows it
    status: str = "arm"
    reason: str = ""
    n_dof: Optional[int] = None
    arm_joints: list[str] = dataclasses.field(default_factory=list)
    held_joints: list[str] = dataclasses.field(default_factory=list)
    continuous_joints: list[str] = dataclasses.field(default_factory=list)
    missing_meshes: int = 0  # mesh files the model names that are not on disk
    missing_textures: list[str] = dataclasses.field(default_factory=list)  # texture files not on disk (dropped)
    others: list[str] = dataclasses.field(default_factory=list)  # the folder's other arm files
    slug: str = ""  # its folder under DIR/arms ("<folder>/<stem>"); empty: from the name

    def __post_init__(self) -> None:
        if not self.slug:
            self.slug = _slug(self.name)


def _strip(msg: str, path: Path, name: str) -> str:
    """``msg`` with the file's absolute path replaced by its table name (the table stays readable)."""
    return " ".join(msg.replace(str(path), name).split())


def _missing_meshes(path: Path) -> int:
    spec = mujoco.MjSpec.from_file(str(path))
    return sum(1 for mesh in spec.meshes if mesh.file and not _mesh_file(path, spec, mesh.file).is_file())


# a <texture>'s image files: one, or the six faces of a cube map
_TEXTURE_FILES = ("file", "fileright", "fileleft", "fileup", "filedown", "filefront", "fileback")


def _expanded(path: Path) -> ET.Element:
    """The MJCF tree of ``path`` with every ``<include>`` replaced by the children of its file's root
    (include files are named relative to the main file's folder, as MuJoCo reads them)."""
    root = ET.parse(path).getroot()

    def expand(el: ET.Element, depth: int) -> None:
        for i, child in reversed(list(enumerate(el))):
            if child.tag == "include" and child.get("file"):
                if depth > 20:
                    raise ValueError(f"{path}: <include> nested more than 20 deep")
                sub = ET.parse(path.parent / child.get("file")).getroot()
                expand(sub, depth + 1)
                el.remove(child)
                for k, grand in enumerate(list(sub)):
                    el.insert(i + k, grand)
            else:
                expand(child, depth)

    expand(root, 0)
    return root


def _texture_dir(path: Path, spec: "mujoco.MjSpec") -> Path:
    """The folder MuJoCo reads texture files from: the compiler's ``texturedir`` (or ``assetdir``) under
    the model file's folder."""
    return path.parent / (spec.texturedir or "")


def _missing_texture_elements(path: Path, spec: "mujoco.MjSpec", root: ET.Element) -> list[tuple[ET.Element, str]]:
    """``(texture element, its missing file)`` of each ``<texture>`` of the expanded tree ``root`` whose image
    file is not on disk (a builtin texture has none)."""
    folder, out = _texture_dir(path, spec), []
    for tex in root.iter("texture"):
        for attr in _TEXTURE_FILES:
            f = tex.get(attr)
            if not f:
                continue
            q = Path(Path(f).name if spec.strippath else f)
            if not (q if q.is_absolute() else folder / q).is_file():
                out.append((tex, f))
                break
    return out


def _missing_textures(path: Path) -> list[str]:
    """The image files of ``path``'s textures that are not on disk (MuJoCo cannot compile the model with them)."""
    spec = mujoco.MjSpec.from_file(str(path))
    if not len(spec.textures):
        return []
    return [f for _, f in _missing_texture_elements(path, spec, _expanded(path))]


def _without_textures(path: Path, dest: Path) -> Path:
    """Write to ``dest`` the MJCF ``path`` without its textures whose image files are missing: the textures
    and every material's reference to them removed (they only colour visual geoms), ``<include>``s inlined,
    the compiler's ``meshdir`` and ``texturedir`` made absolute (so that the meshes and the other textures
    resolve from ``dest`` as they do from ``path``). Returns ``dest``."""
    spec = mujoco.MjSpec.from_file(str(path))
    root = _expanded(path)
    gone = set()
    for tex, f in _missing_texture_elements(path, spec, root):
        # an unnamed texture is named after its file, as MuJoCo names it
        gone.add(tex.get("name") or Path(tex.get("file") or f).stem)
        for parent in root.iter():
            if tex in list(parent):
                parent.remove(tex)
                break
    for mat in root.iter("material"):
        if mat.get("texture") in gone:
            del mat.attrib["texture"]
        for layer in [el for el in mat if el.tag == "layer" and el.get("texture") in gone]:
            mat.remove(layer)
    compilers = [el for el in root if el.tag == "compiler"]
    if not compilers:
        compilers = [ET.Element("compiler")]
        root.insert(0, compilers[0])
    for el in compilers:
        for attr in ("assetdir", "meshdir", "texturedir"):
            el.attrib.pop(attr, None)
    compilers[0].set("meshdir", str((path.parent / (spec.meshdir or "")).resolve()))
    compilers[0].set("texturedir", str(_texture_dir(path, spec).resolve()))
    dest.parent.mkdir(parents=True, exist_ok=True)
    note = (f"<!-- {path.name} without the textures {', '.join(sorted(gone))} (their files are missing), "
            f"written by torch-hri tracking menagerie from {path.resolve()} -->\n")
    atomic_write_text(note + ET.tostring(root, encoding="unicode") + "\n", dest)
    return dest


def probe(path: str | Path, name: str | None = None) -> Candidate:
    """Compile ``path`` (without its meshes, else as the tracking run will) and classify it.

    Returns a :class:`Candidate` whose ``status`` says whether tracking can be tried (``"arm"``), the file
    is no fixed-base serial arm (``"skipped"``: no joints, a free or ball joint, a mobile base, a second
    mechanism, no arm joint, fewer than :data:`MIN_ARM_JOINTS`) or cannot be used (``"failed"``: MuJoCo
    cannot compile it, or ``arm_spec`` refuses the arm), with a one-line ``reason``.
    """
    path = Path(path)
    c = Candidate(path=path, name=name or f"{path.parent.name}/{path.name}")
    with tempfile.TemporaryDirectory(prefix="torch_hri_menagerie_") as tmp:
        src = path
        try:
            c.missing_meshes = _missing_meshes(path)
            c.missing_textures = _missing_textures(path)
            if c.missing_textures:  # compile what the run will: the copy without them
                src = _without_textures(path, Path(tmp) / path.name)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # the run itself warns about dropped meshes; a probe stays quiet
                try:
                    # the structure is all a probe reads, and a checkout's humanoids carry megabytes of meshes
                    model = compile_mjcf_file(src, no_meshes=True, warn=False)
                except ValueError:  # a body whose inertia comes from its meshes: compile it as the run will
                    model = compile_mjcf_file(src, no_meshes=c.missing_meshes > 0, warn=False)
        except (ValueError, OSError, ET.ParseError) as e:
            msg = _strip(f"MuJoCo cannot compile the model: {e}", src, c.name)
            c.status, c.reason = "failed", _strip(msg, path, c.name)
            return c
    kinds = [int(t) for t in model.jnt_type]
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) or f"joint{j}" for j in range(model.njnt)]
    if not kinds:
        c.status, c.reason = "skipped", "no joints (a camera, a prop or a fixed scene, not an arm)"
        return c
    for kind, what in ((mujoco.mjtJoint.mjJNT_FREE, "floating base (free joint '{}'): a humanoid, quadruped, "
                                                    "drone or other mobile robot, not a fixed-base arm"),
                       (mujoco.mjtJoint.mjJNT_BALL, "ball joint '{}': not a serial arm of hinges")):
        hit = [n for n, k in zip(names, kinds) if k == int(kind)]
        if hit:
            c.status, c.reason = "skipped", what.format(hit[0])
            return c
    try:
        spec = arm_spec(model, source=c.name)
    except ValueError as e:
        msg = _strip(str(e), path, c.name)
        for pattern, what in _NOT_AN_ARM:
            if pattern.search(msg):
                c.status, c.reason = "skipped", f"{what}: {msg}"
                return c
        c.status, c.reason = "failed", f"refused: {msg}"
        return c
    c.n_dof, c.arm_joints = spec.n_dof, list(spec.arm_joints)
    c.held_joints, c.continuous_joints = list(spec.held_joints), list(spec.continuous_joints)
    if spec.n_dof < MIN_ARM_JOINTS:
        c.status = "skipped"
        c.reason = (f"{spec.n_dof} joint(s) on the chain to the TCP '{spec.tcp}' and {len(spec.held_joints)} held: "
                    f"a hand, gripper or wrist, not an arm")
    return c


def _rank(path: Path, included: set[str]) -> tuple:
    """Sort key of a folder's files: the main model first (not an mjx/nohand variant, included by the
    folder's scene, named like the folder), then by name."""
    folder = re.sub(r"[^a-z0-9]", "", path.parent.name.lower())
    stem = re.sub(r"[^a-z0-9]", "", path.stem.lower())
    return (bool(_DEMOTED.search(path.stem)), path.name not in included, not (stem and stem in folder), path.name)


def _scene_includes(folder: Path) -> set[str]:
    out: set[str] = set()
    for scene in folder.glob("*.xml"):
        if "scene" in scene.stem.lower():
            try:
                out.update(Path(f).name for f in _INCLUDE.findall(scene.read_text(errors="replace")))
            except OSError:
                continue
    return out


def discover(checkout: str | Path, only: Sequence[str] = ()) -> list[Candidate]:
    """The model file of every folder ``checkout/*/`` that holds ``*.xml`` files (``only``: those folders).

    Returns one :class:`Candidate` per folder, sorted by folder name: the main arm file (see the module
    docstring), or, when none of its files is an arm, its first-ranked file with the reason it is
    skipped or failed.

    Raises:
        ValueError: ``checkout`` is no folder, or an ``only`` name is no folder of it (one line).
    """
    root = Path(checkout)
    if not root.is_dir():
        raise ValueError(f"CHECKOUT: '{checkout}' is not a directory (clone "
                         f"https://github.com/google-deepmind/mujoco_menagerie)")
    folders = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    if only:
        known = {p.name: p for p in folders}
        bad = [n for n in only if n not in known]
        if bad:
            raise ValueError(f"--only: no folder '{bad[0]}' in '{root}' (it has {len(folders)}: "
                             f"{', '.join(p.name for p in folders[:8])}{', ...' if len(folders) > 8 else ''})")
        folders = [known[n] for n in dict.fromkeys(only)]
    out = []
    for folder in folders:
        files = [p for p in folder.glob("*.xml") if p.is_file() and "scene" not in p.stem.lower()]
        if not files:
            continue
        included = _scene_includes(folder)
        files.sort(key=lambda p: _rank(p, included))
        preferred = [p for p in files if not _DEMOTED.search(p.stem)] or files
        probes = [probe(p, f"{folder.name}/{p.name}") for p in preferred]
        arms = [c for c in probes if c.status == "arm"]
        main = arms[0] if arms else probes[0]
        main.others = [c.path.name for c in arms[1:]]
        out.append(main)
    return out


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def model_copy(run_dir: Path) -> Path:
    """Where the run into ``run_dir`` of a file with missing texture files finds its copy without them."""
    return run_dir.with_name(f"{run_dir.name}.notextures.xml")


def arm_command(c: Candidate, run_dir: Path, args_tail: Sequence[str],
                config: Optional[Path]) -> tuple[list[str], dict]:
    """The tracking run of candidate ``c`` into ``run_dir``: ``(argv, key)``. ``argv`` starts with this
    Python; ``key`` is what resume compares (the table name, the SHA-256 of the file and of ``config``,
    the flags and ``--set`` list ``args_tail``, and ``--no-meshes`` when a mesh file is missing; the
    dropped texture files when some are missing, the run then being of :func:`model_copy`)."""
    flags = (["--no-meshes"] if c.missing_meshes else []) + list(args_tail)
    robot = model_copy(run_dir) if c.missing_textures else c.path
    argv = [sys.executable, "-m", "torch_hri.experiments.cli", "tracking", "--robot", str(robot), *flags,
            *(["--config", str(config)] if config is not None else []), "--out", str(run_dir), "--overwrite"]
    # names and contents, not paths: a checkout moved elsewhere resumes, an edited file reruns
    key = {"arm": c.name, "sha256": _sha256(c.path), "args": flags,
           "config_sha256": None if config is None else _sha256(config)}
    if c.missing_textures:
        key["dropped_textures"] = sorted(c.missing_textures)
    return argv, key


def _stop(proc: subprocess.Popen) -> None:
    """End the arm's process and whatever it started (its own session: one process group)."""
    for sig, wait in ((signal.SIGTERM, 10.0), (signal.SIGKILL, 30.0)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=wait)
            return
        except subprocess.TimeoutExpired:
            continue


def _run(argv: list[str], log: Path, timeout_s: float) -> tuple[Optional[int], float]:
    """Run ``argv`` with its output in ``log``; ``(exit status or None on timeout, wall seconds)``."""
    log.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with open(log, "wb") as f:
        # a session of its own, so that a timeout ends the run's workers too and Ctrl-C reaches us only
        proc = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True)
        try:
            rc: Optional[int] = proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            _stop(proc)
            rc = None
        except BaseException:
            _stop(proc)
            raise
    return rc, time.perf_counter() - t0


def _error_line(log: Path, c: Candidate) -> str:
    """The run's last ``error:`` line (the CLI's one-line reason), else its last line."""
    try:
        lines = [ln.strip() for ln in log.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return "no output"
    errs = [ln for ln in lines if ln.startswith("error: ")]
    last = errs[-1][len("error: "):] if errs else (lines[-1] if lines else "no output")
    return _strip(last, c.path, c.name)


def _controller(result: dict, name: str) -> Optional[dict]:
    m = result.get("controllers", {}).get(name)
    return None if m is None or m.get("failed") else m


def summarise(result: dict) -> dict:
    """The table's facts from one tracking result.json: ``n_dof``, ``arm_joints``, ``held_joints``,
    ``continuous_joints``, ``gripper_held``, ``torque_limit_source``, ``ablf_over_pd`` (average-error
    ratio; None unless both ran), per controller ``controllers: {name: {average_error, rms_error,
    bounds_held, joint_limit_violations, torque_rate_violations, p99_torque_rate, p99_network_torque_rate,
    network_torque_rate_violations} or {failed, error,
    t_failed_s}}``, ``failed`` (the dotted paths), ``max_torque_rate`` (the rate limit the violations
    count against, None with sensing off), ``slowed`` ({pd, pid, ablf, adaptive_nn: the stiffness scale}
    of the derived gains the stability check slowed, for the settings block the run used) and
    ``contacts`` (body pairs in contact at home or along the task)."""
    robot = result.get("robot", {})
    ctrls = {}
    for name, m in result.get("controllers", {}).items():
        if m.get("failed"):
            ctrls[name] = {"failed": True, "error": m.get("error"), "t_failed_s": m.get("t_failed_s")}
        else:
            ctrls[name] = {k: m.get(k) for k in ("average_error", "rms_error", "bounds_held", "joint_limit_violations",
                                                  "torque_rate_violations", "p99_torque_rate",
                                                  "p99_network_torque_rate", "network_torque_rate_violations")}
    derived = robot.get("derived_defaults") or robot.get("derived") or {}
    stab = (derived.get("stability") or {}).get("controllers", {})
    block = result.get("settings", "tuned")
    # the check covers both settings blocks; only the block the run used drives its controllers
    slowed = {n.split(".")[-1]: r.get("scale") for n, r in stab.items()
              if (("." not in n) or n.startswith(block + ".")) and not r.get("explicit")
              and r.get("scale") is not None and r["scale"] < 1.0}
    sensing = result.get("sensing") or {}
    return {"n_dof": robot.get("n_dof"), "arm_joints": robot.get("arm_joints", []),
            "held_joints": robot.get("held_joints", []), "continuous_joints": robot.get("continuous_joints", []),
            "gripper_held": bool(robot.get("held_joints")), "torque_limit_source": robot.get("torque_limit_source"),
            "ablf_over_pd": result.get("ablf_over_pd"), "controllers": ctrls, "failed": result.get("failed", []),
            "max_torque_rate": sensing.get("max_torque_rate") if sensing.get("enabled") else None,
            "slowed": slowed, "contacts": len({tuple(c["bodies"]) for c in result.get("collisions", [])})}


def _notes(rec: dict) -> list[str]:
    """The note column's parts for a record that ran (failed controllers, slowed gains, ...)."""
    s = rec.get("summary") or {}
    out = []
    for path in s.get("failed", []):
        name = path.rsplit(".", 1)[-1]
        m = s["controllers"].get(name, {})
        t = m.get("t_failed_s")
        out.append(f"{name} failed" + (f" at {t:.3g} s" if t is not None else "") + f": {m.get('error')}")
    for name, m in s.get("controllers", {}).items():
        if not m.get("failed") and m.get("joint_limit_violations"):
            out.append(f"{name}: {m['joint_limit_violations']} joint-limit violations")
    if s.get("slowed"):
        out.append("derived gains slowed for stability (smallest joint's stiffness ×): "
                   + ", ".join(f"{n} {v:.2g}" for n, v in s["slowed"].items()))
    if s.get("torque_limit_source") == "estimated":
        out.append("torque limits estimated (no forcerange)")
    if s.get("contacts"):
        out.append(f"contacts between {s['contacts']} body pair(s)")
    return out


def _cell(text: Any) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def table(records: Sequence[dict], max_rate: Optional[float] = None) -> str:
    """The Markdown table of ``records`` (menagerie_arms.json ``arms``): one row per folder or file, the
    columns of the module docstring. ``max_rate``: the torque-rate limit named in the header."""
    rate = f"> {max_rate:g} N·m/s" if max_rate else "> limit"
    rows = [f"| arm | DOF | gripper held | ablf_nn / pd | bounds held | torque-rate violations {rate} "
            f"(ablf_nn / pd) | p99 torque rate / pd's (ablf_nn command; its network) | run time [s] | note |",
            "|---|---|---|---|---|---|---|---|---|"]
    for r in records:
        s = r.get("summary") or {}
        dof = s.get("n_dof", r.get("n_dof"))
        held = s.get("held_joints", r.get("held_joints"))
        ratio = s.get("ablf_over_pd")
        ab, pd = (s.get("controllers") or {}).get("ablf_nn") or {}, (s.get("controllers") or {}).get("pd") or {}
        bounds = "—" if ab.get("failed") or "bounds_held" not in ab else ("yes" if ab["bounds_held"] else "no")

        def viol(m: dict) -> str:
            v = m.get("torque_rate_violations")
            return "—" if m.get("failed") or v is None else str(v)

        rates = "—" if not s else f"{viol(ab)} / {viol(pd)}"

        def p99_over_pd(key: str) -> str:
            v, ref = ab.get(key), pd.get("p99_torque_rate")
            return "—" if ab.get("failed") or pd.get("failed") or v is None or not ref else f"{v / ref:.2g}"

        p99 = "—" if not s else f"{p99_over_pd('p99_torque_rate')}; {p99_over_pd('p99_network_torque_rate')}"
        notes = []
        if r["status"] == "skipped":
            notes.append(f"skipped: {r['reason']}")
        elif r["status"] == "failed":
            notes.append(f"failed: {r['reason']}")
        notes += _notes(r)
        if r.get("no_meshes"):
            notes.append("--no-meshes (mesh files missing)")
        if r.get("dropped_textures"):
            notes.append(f"texture file(s) missing, textures dropped: {', '.join(r['dropped_textures'])}")
        if r.get("others"):
            notes.append(f"other arm files here: {', '.join(r['others'])} (--arms runs them)")
        t = r.get("run_time_s")
        rows.append("| " + " | ".join(_cell(x) for x in (
            r["arm"], "—" if dof is None else dof, "—" if dof is None else ("yes" if held else "no"),
            "—" if ratio is None else f"{ratio:.3g}", bounds, rates, p99, "—" if t is None else f"{t:.1f}",
            "; ".join(notes) or "")) + " |")
    return "\n".join(rows)


def _explicit(files: Sequence[str], checkout: Optional[Path]) -> list[Candidate]:
    """Candidates of ``--arms``: each file as given, else under CHECKOUT; named ``<folder>/<file>``."""
    out, seen = [], set()
    for f in files:
        p = Path(f)
        if not p.is_file() and checkout is not None and (checkout / f).is_file():
            p = checkout / f
        if not p.is_file():
            raise ValueError(f"--arms: '{f}' is not a file" + (f" (nor under '{checkout}')" if checkout else ""))
        p = p.resolve()
        name = f"{p.parent.name}/{p.name}"
        if checkout is not None and p.is_relative_to(checkout.resolve()):
            name = str(p.relative_to(checkout.resolve()))
        c = probe(p, name)
        base, k = c.slug, 2
        while c.slug in seen:  # two files of the same name elsewhere get their own run folders
            c.slug, k = f"{base}_{k}", k + 1
        seen.add(c.slug)
        out.append(c)
    return out


def _slug(name: str) -> str:
    """The run's folder under DIR/arms: ``<folder>/<stem>`` of the table name, made path-safe."""
    parts = [re.sub(r"[^A-Za-z0-9._-]+", "_", part).strip(".") or "_" for part in Path(name).with_suffix("").parts]
    return "/".join(parts)


def _probe_record(c: Candidate) -> dict:
    return {"arm": c.name, "file": str(c.path), "status": c.status, "reason": c.reason, "n_dof": c.n_dof,
            "arm_joints": c.arm_joints, "held_joints": c.held_joints, "continuous_joints": c.continuous_joints,
            "no_meshes": c.missing_meshes > 0, "dropped_textures": list(c.missing_textures), "others": c.others,
            "summary": None, "run_time_s": None}


def _read_json(path: Path) -> Optional[dict]:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _run_arm(c: Candidate, out: Path, args_tail: Sequence[str], config: Optional[Path], timeout_s: float,
             retry_failed: bool, tag: str) -> dict:
    """Run (or keep, on resume) one arm's tracking; returns its table record, also written beside its run."""
    rec = _probe_record(c)
    arms = out / "arms"
    run_dir, log, rec_path = arms / c.slug, arms / f"{c.slug}.log", arms / f"{c.slug}.record.json"
    argv, key = arm_command(c, run_dir, args_tail, config)
    rec.update(command=argv[3:], key=key, run_dir=str(run_dir.relative_to(out)), log=str(log.relative_to(out)))
    old = _read_json(rec_path)
    # a run killed at the old --timeout-s deserves the longer time it is given now
    longer = old is not None and old.get("timed_out") and timeout_s > float(old.get("timeout_s") or 0.0)
    if old is not None and old.get("key") == key and (
            (old.get("status") in ("ran", "partial") and (run_dir / "result.json").is_file())
            or (old.get("status") == "failed" and not retry_failed and not longer)):
        kept = ("file", "others", "no_meshes", "dropped_textures", "command", "run_dir", "log")
        old.update({k: rec[k] for k in kept}, resumed=True)
        print(f"{tag} {c.name}: unchanged, kept ({old['status']}"
              + (f": {old['reason']}" if old.get("reason") else "") + ")", flush=True)
        return old
    print(f"{tag} {c.name} ({c.n_dof} joints{', gripper held' if c.held_joints else ''}"
          f"{', --no-meshes' if c.missing_meshes else ''}"
          f"{', without its missing textures' if c.missing_textures else ''}): running tracking, "
          f"timeout {timeout_s:g} s", flush=True)
    try:
        stale = read_stamp(run_dir) if run_dir.is_dir() else None
    except ValueError:
        stale = None
    if stale is not None and stale.get("command") == "tracking":
        # an earlier command's run: if this one is refused or killed before it claims the folder, no old
        # result.json may sit there looking like this command's
        shutil.rmtree(run_dir)
    if c.missing_textures:
        _without_textures(c.path, model_copy(run_dir))
    rc, wall = _run(argv, log, timeout_s)
    rec.update(run_time_s=wall, exit_status=rc, timed_out=rc is None, timeout_s=timeout_s, resumed=False)
    result = _read_json(run_dir / "result.json") if rc in (0, EXIT_PARTIAL) else None
    if rc is None:
        rec.update(status="failed", reason=f"timed out after {timeout_s:g} s (--timeout-s)")
    elif result is None:
        why = _error_line(log, c)
        rec.update(status="failed", reason=why if rc > 0 else f"crashed (signal {-rc}): {why}")
    else:
        rec.update(status="partial" if result.get("failed") else "ran", summary=summarise(result),
                   result=str((run_dir / "result.json").relative_to(out)))
    atomic_write_json(rec, rec_path)
    if rec["summary"] is not None:
        r = rec["summary"]["ablf_over_pd"]
        ab = rec["summary"]["controllers"].get("ablf_nn", {})
        print(f"{tag} {c.name}: {rec['status']} in {wall:.0f} s, ablf_nn / pd = "
              f"{'—' if r is None else f'{r:.3g}'}, bounds held {ab.get('bounds_held', '—')}"
              + (f", failed: {', '.join(rec['summary']['failed'])}" if rec["summary"]["failed"] else ""), flush=True)
    else:
        print(f"{tag} {c.name}: failed in {wall:.0f} s: {rec['reason']}", flush=True)
    return rec


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """Run the Table II comparison on every arm of a Menagerie checkout (``torch-hri tracking menagerie``).

    Args:
        argv: the command-line arguments without the program name (None: ``sys.argv[1:]``).
        prog: program name shown in usage and errors.

    Returns:
        The exit status: 0 when every arm that was not skipped ran all its controllers to the end;
        :data:`torch_hri.cli.EXIT_PARTIAL` (3) when an arm failed (refused, crashed, timed out) or a
        controller failed on one: the table records each with its one-line reason. argparse exits with 2
        on a usage error.

    Raises:
        ValueError: a bad config key or value, a CHECKOUT that is no folder, an ``--only`` name that is no
            folder of it, an ``--arms`` file that does not exist, no model file found, or an ``--out``
            holding another command's run (one line; nothing written).
    """
    parser = experiment_parser(prog or "python -m eval.menagerie_arms", __doc__, config=PandaTrackingConfig,
                               defaults=lambda: apply_overrides(robot_agnostic_config(), SHORT_OVERRIDES),
                               defaults_label="the robot-agnostic config of torch-hri tracking (per-joint values "
                                              "null) with the table's " + ", ".join(SHORT_OVERRIDES))
    parser.add_argument("checkout", nargs="?", metavar="CHECKOUT", help="a MuJoCo Menagerie checkout (folders of "
                        "model files); optional with --arms")
    parser.add_argument("--only", action="append", default=[], metavar="NAME[,NAME]",
                        help="only these folders of CHECKOUT (repeatable)")
    parser.add_argument("--arms", nargs="+", default=None, metavar="FILE",
                        help="run these model files instead of discovering (as given, else under CHECKOUT)")
    parser.add_argument("--duration", type=float, default=5.0, metavar="S",
                        help="simulated seconds per arm (sim.t_final; default 5: one period of the circle)")
    parser.add_argument("--timeout-s", type=float, default=DEFAULT_TIMEOUT_S, metavar="S",
                        help=f"kill an arm's run after S seconds and record it as failed "
                             f"(default {DEFAULT_TIMEOUT_S:g})")
    parser.add_argument("--no-collisions", action="store_true", help="pass --no-collisions to every arm's run")
    parser.add_argument("--retry-failed", action="store_true", help="on resume, rerun the arms that failed before")
    args = parser.parse_args(argv)
    if args.checkout is None and not args.arms:
        parser.error("give CHECKOUT or --arms FILE ...")
    only = [n for item in args.only for n in item.split(",") if n]
    if only and args.arms:
        parser.error("--only selects folders to discover; --arms names files: give one of them")
    if not (args.duration > 0 and args.duration < float("inf")):
        parser.error(f"--duration: expected a finite time > 0 s, got {args.duration:g}")
    if not args.timeout_s > 0:
        parser.error(f"--timeout-s: expected seconds > 0, got {args.timeout_s:g}")
    base = robot_agnostic_config() if args.config is None else load_config(PandaTrackingConfig, args.config)
    # the user's --set come last, so they win over the table's short settings
    cfg = apply_overrides(base, [*SHORT_OVERRIDES, f"sim.t_final={args.duration!r}"])
    cfg = apply_overrides(cfg, args.overrides)
    cfg.validate()
    config = None if args.config is None else Path(args.config).resolve()
    checkout = None if args.checkout is None else Path(args.checkout)
    if not args.arms:
        print(f"looking for arms in {checkout}{' (' + ', '.join(only) + ')' if only else ''} ...", flush=True)
    candidates = _explicit(args.arms, checkout) if args.arms else discover(checkout, only)
    if not candidates:
        raise ValueError(f"CHECKOUT: no model files (*.xml) in the folders of '{checkout}'")
    out = prepare_run_dir(args.out, args.overwrite, resumable=True, command=COMMAND,
                          extra_records=("menagerie_arms.json", "menagerie_arms.md", "arms"))
    tail = [*(["--no-collisions"] if args.no_collisions else []),
            *[a for s in (*SHORT_OVERRIDES, f"sim.t_final={args.duration!r}", *args.overrides) for a in ("--set", s)]]
    runnable = [c for c in candidates if c.status == "arm"]
    print(f"{len(candidates)} model(s): {len(runnable)} arm(s) to run, "
          f"{sum(c.status == 'skipped' for c in candidates)} skipped, "
          f"{sum(c.status == 'failed' for c in candidates)} refused; sim.t_final = {cfg.sim.t_final:g} s", flush=True)
    doc = {"format": RECORD_FORMAT, "provenance": provenance(to_dict(cfg), COMMAND),
           "checkout": None if checkout is None else str(checkout.resolve()),
           "settings": {"t_final_s": cfg.sim.t_final, "timeout_s": args.timeout_s, "config": None if config is None
                        else str(config), "overrides": [*SHORT_OVERRIDES, f"sim.t_final={args.duration!r}",
                                                        *args.overrides], "no_collisions": args.no_collisions},
           "metric": "ablf_over_pd: controllers.ablf_nn.average_error / controllers.pd.average_error, the average "
                     "error being the mean over samples and joints of |q - q_r| (rad)",
           "arms": []}
    records: list[dict] = []
    k = 0
    for c in candidates:
        if c.status == "arm":
            k += 1
            records.append(_run_arm(c, out, tail, config, args.timeout_s, args.retry_failed,
                                    f"[{k}/{len(runnable)}]"))
        else:
            records.append(_probe_record(c))
            print(f"[-] {c.name}: {c.status}: {c.reason}", flush=True)
        doc["arms"] = records
        doc["summary"] = {s: sum(r["status"] == s for r in records) for s in ("ran", "partial", "failed", "skipped")}
        atomic_write_json(doc, out / "menagerie_arms.json")  # after every arm: an interrupted table keeps its rows
    rates = {r["summary"]["max_torque_rate"] for r in records if r.get("summary")} - {None}
    text = table(records, rates.pop() if len(rates) == 1 else None)
    s = doc["summary"]
    head = (f"# Table II on the arms of {checkout if checkout is not None else 'the --arms files'}\n\n"
            f"{s['ran']} ran, {s['partial']} partial (a controller failed), {s['failed']} failed, {s['skipped']} "
            f"skipped; {cfg.sim.t_final:g} s of the circle per arm. ablf_nn / pd: ratio of the average joint "
            f"error (mean over samples and joints of |q − q_r|, result.json ablf_over_pd); bounds held: ablf_nn's "
            f"barrier; torque-rate violations: (sample, joint) pairs of the pre-limiter command.\n\n")
    atomic_write_text(head + text + "\n", out / "menagerie_arms.md")
    print(text)
    print(f"wrote {out / 'menagerie_arms.json'} and {out / 'menagerie_arms.md'}")
    return EXIT_PARTIAL if s["failed"] or s["partial"] else 0
