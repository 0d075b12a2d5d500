"""The Table II comparison on any serial arm from its model file: PD vs PID vs adaptive NN vs ABLF + NN.

    python -m eval.tracking --robot FILE.xml --out DIR [--tcp SITE] [--no-meshes] [--config FILE.yaml] [--set key=value ...]
    torch-hri tracking --robot FILE.xml --out DIR ...

The arm file (MJCF, e.g. a MuJoCo Menagerie arm as it ships, gripper included) must satisfy
:mod:`torch_hri.robots.arm_spec`: the arm is the chain from the world to the TCP, of hinge joints,
each with an actuator with a force or control range (position servos are driven as torque motors);
every other joint (a gripper's) is held at home in the plant and its mass rides on the arm's model;
a hinge without a range is a continuous joint (constant barrier bound ``ablf.continuous_bound``).
A file that cannot be driven is refused with one line saying why. Conventions: the TCP is the site
``--tcp`` names, else a site ``tcp``, ``attachment_site``, ``link_tcp`` / ``*_tcp``, ``*grip*`` /
``*pinch*``, else the flange (the arm's last body); the home pose is the keyframe ``home``, else the
middle of the joint ranges; torque limits come from the actuators. Missing visual mesh files are
dropped with a warning (``--no-meshes``: all meshes); a missing mesh that gives a body its inertia is
an error.

The controllers' model is a :class:`~torch_hri.robots.SerialArm` of the file (pytorch-kinematics
frames, dynamics from the parsed inertials); the plant is the same file in MuJoCo, perturbed as
``sim`` says. The task is the circle of ``task.radius`` (0.1 m) in the world y-z plane around the
home TCP position, holding the home orientation.

Without ``--config`` the config is robot-agnostic: the sections and keys of
``configs/panda_tracking.yaml`` with every per-joint value null, i.e. derived from the model
(:mod:`torch_hri.inner.defaults`: gains from the joint inertia at home and the torque limits,
barrier bounds from the joint limits, network scales from the task's joint ranges and velocities).
With ``--config configs/panda_tracking.yaml --robot assets/panda.xml`` it runs exactly what
``eval.panda_tracking`` runs, with the generic model in place of the closed-form Panda (the numbers
agree to round-off). result.json has the per-controller keys of ``eval.panda_tracking`` and a
``robot`` record (file, joints, TCP, which defaults were derived and their values). A controller
that fails is recorded as failed by name and the run exits with status 3 after writing the others'
results (:mod:`torch_hri.experiments.arm_tracking`). The ``robot`` record also lists ``arm_joints``,
``held_joints`` (with ``held_modes``), ``continuous_joints`` and ``replaced_servos``.

Without ``--config`` the circle is placed and sized from the model (``task.radius`` null:
:mod:`torch_hri.tasks.placement`, recorded in result.json ``task.placement``), and the IK keeps q_r
``task.limit_margin`` inside the joint limits (null: the larger ``ablf.bound_margin`` + 0.02 rad),
clamping a joint there while the others follow the circle; a circle point out of reach is refused
in one line naming it. result.json ``collisions`` lists the contacts between the arm's bodies at
home and along the task (one warning line each); ``--no-collisions`` (``sim.collisions: false``)
switches contacts off in the plant.
"""

from __future__ import annotations

import sys
from typing import Sequence

from torch_hri.cli import experiment_parser
from torch_hri.config import apply_overrides, config_from_args, with_plugins
from torch_hri.resources import resolve_asset
from torch_hri.robots.serial_arm import SerialArm


from .arm_tracking import PandaTrackingConfig, robot_agnostic_config, run_experiment

__all__ = ["main"]


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """Run the Table II comparison on the arm of ``--robot`` (``torch-hri tracking``).

    Args:
        argv: the command-line arguments without the program name (None: ``sys.argv[1:]``).
        prog: program name shown in usage and errors.

    Returns:
        The exit status: 0; or :data:`torch_hri.cli.EXIT_PARTIAL` (3) when a controller failed (it
        raised, returned a non-finite torque, or drove the plant unstable): result.json records it by
        name with its cause and time and keeps the others' results, as ``panda tracking`` does. argparse
        exits with 2 on a usage error.

    Raises:
        FileNotFoundError / ValueError: a missing or undrivable robot file (one line naming what it
            lacks), a bad config key or value, a per-joint list of the wrong length, or an ``--out``
            holding another run.
    """
    parser = experiment_parser(prog or "python -m eval.tracking", __doc__, plugins=True, config=PandaTrackingConfig,
                               defaults=robot_agnostic_config,
                               defaults_label="the robot-agnostic config, per-joint values null: derived from --robot")
    parser.add_argument("--robot", required=True, help="MJCF file of the arm (the hinge chain world -> TCP, an "
                        "actuator per arm joint; a gripper's joints are held at home)")
    parser.add_argument("--tcp", default=None, help="TCP site (or body) name; default: site 'tcp', "
                        "else 'attachment_site', 'link_tcp' / '*_tcp', '*grip*' / '*pinch*', else the flange "
                        "(the arm's last body)")
    parser.add_argument("--no-meshes", action="store_true", help="compile the robot file without its mesh geoms "
                        "(missing visual meshes are dropped with a warning anyway)")
    parser.add_argument("--no-collisions", action="store_true", help="simulate no contacts between the arm's "
                        "geoms (sim.collisions: false); result.json lists the contacts at home and along the task "
                        "either way")
    args = parser.parse_args(argv)
    if args.config is None:
        cfg = with_plugins(apply_overrides(robot_agnostic_config(), args.overrides), args)
    else:
        cfg = config_from_args(PandaTrackingConfig, args)
    if args.no_collisions:
        cfg.sim.collisions = False
    cfg.validate()
    robot = SerialArm.from_file(resolve_asset(args.robot), tcp=args.tcp, no_meshes=args.no_meshes)
    if robot.xml is None:
        raise ValueError(f"--robot: '{args.robot}' is a URDF, which gives the model but no actuators to simulate; "
                         f"eval.tracking needs an MJCF file with one actuator per joint")
    if robot.spec.torque_limit_source == "estimated":
        print(f"warning: {args.robot} bounds no joint torque; using limits estimated from its gravity torques "
              f"{[round(x, 1) for x in robot.torque_limit.tolist()]} N·m (add forcerange to the actuators)",
              file=sys.stderr)
    info = {"home_source": robot.spec.home_source, "velocity_limit_source": robot.spec.velocity_limit_source,
            "torque_limit": robot.torque_limit.tolist(), "torque_limit_source": robot.spec.torque_limit_source,
            "arm_joints": list(robot.spec.arm_joints), "held_joints": list(robot.spec.held_joints),
            "held_modes": list(robot.spec.held_modes), "continuous_joints": list(robot.spec.continuous_joints),
            "replaced_servos": list(robot.spec.replaced_servos), "no_meshes": bool(args.no_meshes),
            "config": "robot-agnostic default" if args.config is None else str(args.config)}
    return run_experiment(cfg, robot, args.out, args.overwrite, "tracking", robot_info=info)
