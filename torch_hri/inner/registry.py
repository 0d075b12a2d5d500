"""The controller registry: one place that maps a controller name to its options and its builder.

Every command that takes ``controllers:`` (``panda tracking``, ``tracking --robot``, ``inner eval``,
``panda trials``, the sweeps over them) resolves the names through this module, so a controller
registered here runs in all of them. A researcher's own law joins without touching the package::

    # my_laws.py
    from dataclasses import dataclass, field
    from torch_hri.inner import ControlModule, register_controller

    @dataclass
    class MyPDOptions:
        kp: float = 100.0

    @register_controller("my_pd", options=MyPDOptions)
    class MyPD(ControlModule):
        def __init__(self, robot, options: MyPDOptions):
            ...

    torch-hri panda tracking --config configs/panda_tracking.yaml --plugin my_laws.py \\
        --set controllers=[pd,my_pd] --set controller_options.my_pd.kp=200

The contract of a registered class: a :class:`~torch_hri.inner.contract.ControlModule` whose
constructor takes ``(robot, options)``: the command's robot model (a ``DynamicModel`` of
:mod:`torch_hri.robots.base`: ``n_dof``, ``jacobian``, ``mass_matrix``, ``gravity``, ``q_min``/``q_max``,
``torque_limit`` on the arms) and an instance of the ``options`` dataclass (every field with a
default; ``None`` for a controller without options). Its options come from the config section
``controller_options.<name>`` and are validated like every config section (unknown keys, wrong
types: a one-line error naming the key) before anything runs. A class that needs more than the
robot (the task's reference, the barrier, the control period) may define a classmethod
``from_context(ctx, options)`` taking a :class:`ControllerContext`.

The shipped controllers are registered here too, each with one builder per config dialect it is
built from (``"arm"``: :mod:`torch_hri.experiments.arm_tracking`'s sections; ``"two_link"``:
:mod:`torch_hri.inner.config`'s; ``"generalization"``: the study variants of
:mod:`torch_hri.experiments.generalization`, registered by that module); a plugin controller is built
the same way in every dialect.

A plugin file is Python code and runs with your permissions: load only files you trust.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.util
import re
import sys
from pathlib import Path
from typing import Any, Callable, Dict, Iterable, List, Optional, Sequence

__all__ = [
    "ControllerSpec",
    "ControllerContext",
    "PluginError",
    "DIALECTS",
    "register_controller",
    "controller_spec",
    "controller_names",
    "registered_controllers",
    "resolve_controllers",
    "build_controller",
    "load_plugins",
    "plugin_digests",
    "check_controller",
    "options_field",
    "plugins_field",
]

#: The config dialects the shipped controllers are built from (see the module docstring).
DIALECTS = ("arm", "two_link")

_NAME = re.compile(r"^[a-z_][a-z0-9_]*$")


def options_field():
    """The ``controller_options`` field of an experiment config: ``{name: {key: value}}``, the options of
    registered controllers that take them (checked by :func:`resolve_controllers`)."""
    return dataclasses.field(default_factory=dict)


def plugins_field():
    """The ``plugins`` field of an experiment config: plugin files (``--plugin FILE.py``) defining
    controllers, stored absolute (:func:`torch_hri.config.with_plugins`)."""
    return dataclasses.field(default_factory=list)


class PluginError(ValueError):
    """A plugin file that cannot be loaded, or a registration that breaks the registry's rules."""


@dataclasses.dataclass
class ControllerContext:
    """What a command hands a controller builder.

    Attributes:
        robot: the controllers' robot model (n joints).
        dialect: the config dialect of the command, one of :data:`DIALECTS`.
        config: the command's (resolved) config object; the shipped builders read their sections there.
        settings: the arm dialect's learned-controller settings block (``tuned`` or ``paper``), else None.
        reference: the task's joint reference (``q_r``: (T, n), ...) where the command has one.
        barrier: the ABLF constraint set of the command (the one its metrics check), or None.
        dt: the control period [s].
        validate: whether the controllers check their inputs in eager ``forward``.
        oracle_model: the true plant dynamics for the model-based oracle (two-link dialect), or None.
        checkpoint: a network checkpoint file the command was given (the generalisation study), or None.
    """

    robot: Any
    dialect: str
    config: Any = None
    settings: Any = None
    reference: Any = None
    barrier: Any = None
    dt: float = 1e-3
    validate: bool = True
    oracle_model: Any = None
    checkpoint: Optional[str] = None


@dataclasses.dataclass(frozen=True)
class ControllerSpec:
    """One registered controller.

    Attributes:
        name: the name in ``controllers:`` lists and result files.
        options: the options dataclass (``controller_options.<name>``), or None for none.
        builders: ``{dialect: builder(ctx, options)}`` for a shipped controller; ``{"*": ...}`` for
            one that is built the same way everywhere (every registered class).
        origin: where it was registered: a module name, or the plugin file's path.
        description: one line for listings.
    """

    name: str
    options: Optional[type]
    builders: Dict[str, Callable[[ControllerContext, Any], Any]]
    origin: str
    description: str = ""

    def supports(self, dialect: str) -> bool:
        """Whether it can be built in ``dialect``."""
        return "*" in self.builders or dialect in self.builders

    def build(self, ctx: ControllerContext, options: Any = None):
        """The controller for ``ctx`` with ``options`` (an instance of :attr:`options`; None: its defaults)."""
        if options is None and self.options is not None:
            options = self.options()
        fn = self.builders.get(ctx.dialect, self.builders.get("*"))
        if fn is None:
            raise ValueError(f"controllers: {self.name!r} cannot be built by this command (it supports "
                             f"{', '.join(sorted(self.builders))}; this command is {ctx.dialect!r})")
        return fn(ctx, options)


_REGISTRY: Dict[str, ControllerSpec] = {}
_PLUGINS: Dict[str, List[str]] = {}  # resolved plugin path -> the names it registered
_LOADING: List[str] = []  # the plugin file being imported (its path becomes the origin)


def _check_options(name: str, options) -> None:
    if options is None:
        return
    if not (isinstance(options, type) and dataclasses.is_dataclass(options)):
        raise PluginError(f"register_controller({name!r}): options must be a dataclass type, got {options!r}")
    try:
        options()
    except TypeError as e:
        raise PluginError(f"register_controller({name!r}): every field of {options.__name__} needs a default "
                          f"({e})") from None


def _register(spec: ControllerSpec, replace: bool) -> None:
    if not _NAME.match(spec.name):
        raise PluginError(f"register_controller: name {spec.name!r} must be lower-case letters, digits and '_' "
                          f"(it becomes a config key and a result key)")
    old = _REGISTRY.get(spec.name)
    if old is not None and old.origin == "torch_hri" and spec.origin != "torch_hri":
        raise PluginError(f"register_controller: {spec.name!r} is a shipped controller and cannot be replaced; "
                          f"choose another name")
    if old is not None and not replace and old.origin != spec.origin:
        raise PluginError(f"register_controller: {spec.name!r} is already registered by {old.origin}; "
                          f"choose another name")
    _REGISTRY[spec.name] = spec


def register_controller(name: str, options: Optional[type] = None, *, description: str = "",
                        replace: bool = False):
    """Class decorator: register a :class:`~torch_hri.inner.contract.ControlModule` subclass under ``name``.

    The class is built as ``cls(robot, options)`` (or ``cls.from_context(ctx, options)`` when it
    defines that classmethod) with ``options`` an instance of the ``options`` dataclass read from
    ``controller_options.<name>``. Returns the class unchanged.

    Raises:
        PluginError: a name that is not ``[a-z_][a-z0-9_]*``, a shipped controller's name, a name
            registered from another file (unless ``replace``), options that are not a dataclass with
            defaults, or a class that is not a ControlModule subclass.
    """
    _check_options(name, options)

    def deco(cls):
        from .contract import ControlModule

        if not (isinstance(cls, type) and issubclass(cls, ControlModule)):
            raise PluginError(f"register_controller({name!r}): expected a ControlModule subclass, got {cls!r}")
        make = getattr(cls, "from_context", None)

        def build(ctx: ControllerContext, opts):
            return make(ctx, opts) if make is not None else cls(ctx.robot, opts)

        origin = _LOADING[-1] if _LOADING else _source_of(cls)
        doc = description or ((cls.__doc__ or "").strip().splitlines() or [""])[0]
        _register(ControllerSpec(name, options, {"*": build}, origin, doc), replace)
        return cls

    return deco


def _source_of(cls) -> str:
    """The resolved file a class was defined in (so importing a plugin file as a module and loading it
    with ``--plugin`` is one origin, not a clash), else its qualified name."""
    import inspect

    try:
        return str(Path(inspect.getfile(cls)).resolve())
    except (TypeError, OSError):
        return f"{cls.__module__}.{cls.__qualname__}"


def _register_builtin(name: str, builders: Dict[str, Callable], description: str,
                      options: Optional[type] = None) -> None:
    """Register a shipped controller with one builder per dialect (used by the modules that own them)."""
    _check_options(name, options)
    origin = "torch_hri"
    old = _REGISTRY.get(name)
    if old is not None and old.origin == origin:
        builders = {**old.builders, **builders}
        description = old.description or description
    _register(ControllerSpec(name, options, dict(builders), origin, description), replace=True)


def _ensure_builtins() -> None:
    from . import builtin_controllers  # noqa: F401  (registers the shipped controllers on import)


def controller_spec(name: str) -> ControllerSpec:
    """The spec of ``name``; ValueError listing the registered names if there is none."""
    _ensure_builtins()
    spec = _REGISTRY.get(name)
    if spec is None:
        raise ValueError(f"controllers: unknown controller {name!r}; registered: {', '.join(sorted(_REGISTRY))} "
                         f"(a plugin's controllers need --plugin FILE.py)")
    return spec


def controller_names(dialect: Optional[str] = None) -> List[str]:
    """Registered names (those buildable in ``dialect`` when given), sorted."""
    _ensure_builtins()
    return sorted(n for n, s in _REGISTRY.items() if dialect is None or s.supports(dialect))


def registered_controllers() -> Dict[str, ControllerSpec]:
    """A copy of the registry, ``{name: spec}``."""
    _ensure_builtins()
    return dict(_REGISTRY)


def resolve_controllers(names: Sequence[str], dialect: str, options: Optional[Dict[str, Any]] = None,
                        key: str = "controllers", check_unused: bool = True) -> Dict[str, Any]:
    """Check a ``controllers:`` list and its ``controller_options`` against the registry, build nothing.

    Returns ``{name: options instance or None}`` in list order. Raises ValueError (one line, naming
    the key) for an empty list, an unknown or twice-listed name, a name this dialect cannot build,
    ``controller_options`` for an unregistered name, for a controller without options or for one
    that is not listed (its options would be unused), or an unknown key / bad value inside
    ``controller_options.<name>``. ``check_unused=False``: a builder of a subset of the list (the
    list itself was checked whole).
    """
    from ..config import from_dict

    _ensure_builtins()
    if not names:
        raise ValueError(f"{key}: expected at least one controller name")
    options = dict(options or {})
    for n in options:
        if n not in _REGISTRY:
            raise ValueError(f"controller_options.{n}: no controller {n!r} is registered; registered: "
                             f"{', '.join(sorted(_REGISTRY))}")
        if _REGISTRY[n].options is None:
            raise ValueError(f"controller_options.{n}: controller {n!r} takes no options here (the shipped "
                             f"controllers read their config sections)")
        if not isinstance(options[n], dict):
            raise ValueError(f"controller_options.{n}: expected a mapping of option keys, got {options[n]!r}")
    out: Dict[str, Any] = {}
    for n in names:
        if n in out:
            raise ValueError(f"{key}: {n!r} listed twice")
        if n not in _REGISTRY:
            raise ValueError(f"{key}: unknown controller {n!r}; valid: {', '.join(controller_names(dialect))} "
                             f"(a plugin's controllers need --plugin FILE.py)")
        if not _REGISTRY[n].supports(dialect):
            where = ", ".join(sorted(_REGISTRY[n].builders))
            raise ValueError(f"{key}: controller {n!r} is not built by this command (it is built by the {where} "
                             f"commands); valid here: {', '.join(controller_names(dialect))}")
        spec = _REGISTRY[n]
        out[n] = None if spec.options is None else from_dict(spec.options, options.get(n), f"controller_options.{n}.")
    unused = [n for n in options if n not in out]
    if unused and check_unused:  # a value that never arrives is an error, as everywhere in the configs
        raise ValueError(f"controller_options.{unused[0]}: {unused[0]!r} is not in {key} ({', '.join(out)}), so "
                         f"these options would be unused; list it or remove them")
    return out


def build_controller(name: str, ctx: ControllerContext, options: Any = None):
    """Build one registered controller for ``ctx`` (``options``: its options instance; None: defaults).

    A plugin constructor that raises is reported as one line naming the controller and its origin.
    """
    spec = controller_spec(name)
    if spec.origin == "torch_hri":
        return spec.build(ctx, options)
    try:
        return spec.build(ctx, options)
    except Exception as e:  # noqa: BLE001 - a user's constructor: say whose it is, keep one line
        msg = " ".join(str(e).split()) or type(e).__name__
        raise ValueError(f"controller {name!r} ({spec.origin}): {type(e).__name__}: {msg}") from e


def _restore(snapshot: Dict[str, ControllerSpec], mod_name: str) -> None:
    """Undo a failed plugin import: the registry as it was and no half-imported module."""
    _REGISTRY.clear()
    _REGISTRY.update(snapshot)
    sys.modules.pop(mod_name, None)


def plugin_digests(paths: Iterable[str]) -> Dict[str, str]:
    """``{resolved path: sha256 of its bytes}``: what a run records, and what its resume key checks, so
    a plugin edited between two runs is a different study, not a stale one."""
    out = {}
    for p in paths:
        path = Path(p).expanduser().resolve()
        out[str(path)] = hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else "missing"
    return out


def load_plugins(paths: Iterable[str], key: str = "plugins") -> List[str]:
    """Import each plugin file once (a second load of the same file is a no-op) and return the names
    the files registered.

    ``key`` names where the paths came from in the messages (``--plugin`` or the config key ``plugins``).

    Raises:
        PluginError: one line naming the file when it does not exist, is not a ``.py`` file, fails
            to import (the exception's type and message, ``SystemExit`` included; the registry is left
            as it was), or registers no controller.
    """
    names: List[str] = []
    for p in paths:
        path = Path(p).expanduser()
        if not path.is_file():
            raise PluginError(f"{key}: '{p}' does not exist or is not a file")
        if path.suffix != ".py":
            raise PluginError(f"{key}: '{p}' is not a Python file (.py)")
        resolved = str(path.resolve())
        if resolved in _PLUGINS:
            names += _PLUGINS[resolved]
            continue
        _ensure_builtins()
        before = set(_REGISTRY)
        snapshot = dict(_REGISTRY)
        mod_name = "torch_hri_plugin_" + re.sub(r"\W", "_", path.stem) + "_" + hashlib.sha1(resolved.encode()).hexdigest()[:8]
        spec = importlib.util.spec_from_file_location(mod_name, resolved)
        if spec is None or spec.loader is None:
            raise PluginError(f"{key}: '{p}' cannot be imported as a Python module")
        module = importlib.util.module_from_spec(spec)
        sys.modules[mod_name] = module
        _LOADING.append(resolved)
        try:
            spec.loader.exec_module(module)
        except KeyboardInterrupt:
            _restore(snapshot, mod_name)
            raise
        except BaseException as e:  # noqa: BLE001 - any failure of a user's file (SystemExit too) is one line
            _restore(snapshot, mod_name)
            msg = " ".join(str(e).split()) or type(e).__name__
            raise PluginError(f"{key}: '{p}' failed to import: {type(e).__name__}: {msg}") from None
        finally:
            _LOADING.pop()
        added = sorted(set(_REGISTRY) - before) or sorted(n for n, s in _REGISTRY.items() if s.origin == resolved)
        if not added:
            raise PluginError(f"{key}: '{p}' registered no controller (decorate a ControlModule subclass "
                              f"with @register_controller(name, options=...))")
        _PLUGINS[resolved] = added
        names += added
    return names


def _tensor_kind(ctrl, robot):
    """(dtype, device) the command will feed: the controller's own (its ``dtype``/``device`` or first
    floating tensor), else the robot model's, else float64 on the CPU."""
    import torch

    for owner in (ctrl, robot):
        dt, dev = getattr(owner, "dtype", None), getattr(owner, "device", None)
        if isinstance(dt, torch.dtype) and dt.is_floating_point:
            return dt, dev if isinstance(dev, torch.device) else torch.device("cpu")
        tensors = list(owner.parameters()) + list(owner.buffers()) if isinstance(owner, torch.nn.Module) else [
            v for v in vars(owner).values() if isinstance(v, torch.Tensor)]
        for t in tensors:
            if t.is_floating_point():
                return t.dtype, t.device
    return torch.float64, torch.device("cpu")


def check_controller(name: str, ctx: ControllerContext, options: Any = None, batch: int = 2) -> None:
    """Build a throwaway instance of a plugin controller and run one step on a batch of ``batch`` robots
    sitting on the reference (z1 = 0; the task's first sample when ``ctx.reference`` has one, else the
    robot's home or zeros), so a constructor that rejects its options or a ``forward`` that breaks the
    contract (τ not (B, n) and finite, diag not a ``ControlDiag`` with z1 = q − q_r) is a one-line
    error naming the controller before a command writes anything. Shipped controllers are skipped
    (the contract test holds them)."""
    import torch

    from .contract import ControlDiag

    spec = controller_spec(name)
    if spec.origin == "torch_hri":
        return
    ctrl = build_controller(name, ctx, options)
    robot = ctx.robot
    n, m = int(robot.n_dof), int(getattr(robot, "force_dim", 3))
    dtype, device = _tensor_kind(ctrl, robot)
    ref = ctx.reference
    if ref is not None and hasattr(ref, "q_r"):
        q_r, qd_r, qdd_r = (getattr(ref, k)[0] for k in ("q_r", "qd_r", "qdd_r"))
    else:
        home = getattr(robot, "q_home", None)
        q_r = torch.zeros(n) if home is None else torch.as_tensor(home)
        qd_r, qdd_r = torch.zeros(n), torch.zeros(n)
    q_r, qd_r, qdd_r = (x.to(dtype=dtype, device=device).expand(batch, n).clone() for x in (q_r, qd_r, qdd_r))
    f = torch.zeros(batch, m, dtype=dtype, device=device)
    where = f"controller {name!r} ({spec.origin})"
    try:
        ctrl.reset([batch])
        out = ctrl(q_r.clone(), qd_r.clone(), q_r, qd_r, qdd_r, f)
    except Exception as e:  # noqa: BLE001 - a user's forward: say whose it is, keep one line
        msg = " ".join(str(e).split()) or type(e).__name__
        raise ValueError(f"{where}: forward failed on a batch of {batch} robots on the reference: "
                         f"{type(e).__name__}: {msg}") from e
    if not (isinstance(out, tuple) and len(out) == 2):
        raise ValueError(f"{where}: forward must return (tau, diag), got {type(out).__name__}")
    tau, diag = out
    if not isinstance(tau, torch.Tensor) or tuple(tau.shape) != (batch, n):
        shape = tuple(tau.shape) if isinstance(tau, torch.Tensor) else type(tau).__name__
        raise ValueError(f"{where}: forward returned tau of shape {shape}; expected ({batch}, {n}) (batch, joints)")
    if not bool(torch.isfinite(tau).all()):
        raise ValueError(f"{where}: forward returned a non-finite tau on the reference (z1 = 0)")
    if not isinstance(diag, ControlDiag):
        raise ValueError(f"{where}: forward must return a ControlDiag as diag (torch_hri.inner.tracking_diag "
                         f"builds one), got {type(diag).__name__}")
    if tuple(diag.z1.shape) != (batch, n):
        raise ValueError(f"{where}: diag.z1 has shape {tuple(diag.z1.shape)}; expected ({batch}, {n})")
