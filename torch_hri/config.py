"""Typed dataclass configs loaded from YAML with ``--set section.key=value`` overrides.

A config is a (possibly nested) dataclass whose defaults reproduce the paper. Values in
YAML files and ``--set`` overrides are parsed with YAML syntax, so ``--set sim.q0=[0.4,-0.1]``
gives a list and ``--set gamma=0.99`` a float. Unknown keys are errors listing the valid keys.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import types
import typing
from pathlib import Path
from typing import Any, Sequence, TypeVar

import yaml

from .resources import resolve_config

T = TypeVar("T")

__all__ = [
    "ConfigError",
    "OutputSection",
    "valid_keys",
    "mapping_keys",
    "to_dict",
    "from_dict",
    "apply_overrides",
    "load_config",
    "add_config_arguments",
    "config_from_args",
    "with_plugins",
]


class ConfigError(ValueError):
    """Raised for unknown keys, bad values or unreadable config files."""


#: The largest config file (and ``--set`` value) read, in bytes: a config is a page of settings, and a
#: larger file is refused before it is parsed.
MAX_CONFIG_BYTES = 1 << 20


class _StrictLoader(yaml.SafeLoader):
    """PyYAML's safe loader without the two things a config never needs and an attacker can use:
    aliases (``&a`` / ``*a``: a few lines of them expand to gigabytes, the "billion laughs") are
    refused, and a key given twice in one mapping is an error instead of the last one winning."""

    def compose_node(self, parent, index):  # noqa: D401 - PyYAML's hook
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise ConfigError(f"YAML alias '*{event.anchor}' at line {event.start_mark.line + 1}: aliases are not "
                              f"allowed in configs; write the value out")
        return super().compose_node(parent, index)

    def construct_mapping(self, node, deep=False):  # noqa: D401 - PyYAML's hook
        seen = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":  # `<<: {...}` is merged by PyYAML itself
                continue
            key = self.construct_object(key_node, deep=deep)
            try:
                hash(key)
            except TypeError:
                raise ConfigError(f"the key at line {key_node.start_mark.line + 1} is a list or mapping; config keys "
                                  f"are names") from None
            if key in seen:
                raise ConfigError(f"key '{key}' appears twice in one mapping (line {key_node.start_mark.line + 1}); "
                                  f"give it once")
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def _yaml_load(text: str):
    return yaml.load(text, Loader=_StrictLoader)  # noqa: S506 - a SafeLoader subclass


def _short(value: Any, limit: int = 120) -> str:
    """``repr(value)`` cut to ``limit`` characters: an error line must stay one short line."""
    r = repr(value)
    return r if len(r) <= limit else r[: limit - 1] + "…"


@dataclasses.dataclass
class OutputSection:
    """The ``output:`` keys every experiment shares; experiments subclass it to add their own
    (``tb_every``, ``docs_copy``, ``log_every``, ...)."""

    plots: bool = True  # write the report figures (PNG)
    tensorboard: bool = True  # write TensorBoard events under DIR/tb
    progress: bool = True  # show a progress bar on stderr


def _is_dataclass_type(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _field_types(cls: type) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def _is_mapping_type(tp: Any) -> bool:
    return tp is dict or typing.get_origin(tp) is dict


def mapping_keys(cls: type, prefix: str = "") -> list[str]:
    """The dotted keys of a config's free-form mapping fields (``dict``-typed, e.g. ``controller_options``):
    an override may reach inside them (``--set controller_options.my_pd.kp=200``); their contents are
    validated by whoever reads them."""
    keys: list[str] = []
    for name, tp in _field_types(cls).items():
        if _is_dataclass_type(tp):
            keys.extend(mapping_keys(tp, prefix + name + "."))
        elif _is_mapping_type(tp):
            keys.append(prefix + name)
    return keys


def valid_keys(cls: type, prefix: str = "") -> list[str]:
    """All dotted leaf keys of a config dataclass, e.g. ``['env.mass', ..., 'gamma']``."""
    keys: list[str] = []
    for name, tp in _field_types(cls).items():
        if _is_dataclass_type(tp):
            keys.extend(valid_keys(tp, prefix + name + "."))
        else:
            keys.append(prefix + name)
    return keys


def to_dict(cfg: Any) -> dict[str, Any]:
    """Nested plain-python dict of a config instance (JSON/YAML serialisable)."""
    return dataclasses.asdict(cfg)


def _coerce(value: Any, tp: Any, key: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, key)
            except ConfigError as e:  # try the next alternative
                errors.append(str(e))
        raise ConfigError(f"config key '{key}': value {_short(value)} matches none of {tp}")
    if _is_mapping_type(tp):
        if not isinstance(value, dict) or not all(isinstance(k, str) for k in value):
            raise ConfigError(f"config key '{key}': expected a mapping like {{name: {{key: value}}}}, got {_short(value)}")
        return copy.deepcopy(value)
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"config key '{key}': {_short(value)} is not one of {list(args)}")
        return value
    if origin in (list, tuple, Sequence) or tp in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"config key '{key}': expected a list like [a,b], got {_short(value)}")
        inner = args[0] if args else Any
        if origin is tuple and len(args) > 1 and args[1] is not Ellipsis:
            if len(value) != len(args):
                raise ConfigError(f"config key '{key}': expected {len(args)} entries, got {len(value)}")
            return tuple(_coerce(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
        out = [_coerce(v, inner, f"{key}[{i}]") for i, v in enumerate(value)]
        return tuple(out) if origin is tuple else out
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"config key '{key}': expected true/false, got {_short(value)}")
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise ConfigError(f"config key '{key}': expected an integer, got {_short(value)}")
        return value
    if tp is float:
        if isinstance(value, str):
            # YAML 1.1 reads "1e-3" (no dot) as a string; accept any float literal.
            try:
                value = float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"config key '{key}': expected a number, got {_short(value)}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"config key '{key}': expected a string, got {_short(value)}")
        return value
    return value


def from_dict(cls: type[T], data: dict[str, Any] | None, prefix: str = "") -> T:
    """Build ``cls`` from a nested dict; missing keys keep their defaults, unknown keys raise."""
    data = dict(data or {})
    types_ = _field_types(cls)
    unknown = [k for k in data if k not in types_]
    if unknown:
        raise ConfigError(
            f"unknown config key '{prefix}{unknown[0]}'; valid keys: {', '.join(valid_keys(cls, prefix))}"
        )
    kwargs = {}
    for name, tp in types_.items():
        if name not in data:
            continue
        key = prefix + name
        if _is_dataclass_type(tp):
            if not isinstance(data[name], dict):
                raise ConfigError(f"config key '{key}' is a section; expected a mapping, got {_short(data[name])}")
            kwargs[name] = from_dict(tp, data[name], key + ".")
        else:
            kwargs[name] = _coerce(data[name], tp, key)
    cfg = cls(**kwargs)
    return cfg


def _parse_value(text: str, key: str = "") -> Any:
    size = len(text.encode(errors="surrogateescape"))
    if size > MAX_CONFIG_BYTES:
        raise ConfigError(f"config key '{key}': override value of {size} bytes; at most "
                          f"{MAX_CONFIG_BYTES} are read")
    try:
        return _yaml_load(text)
    except ConfigError as e:
        raise ConfigError(f"config key '{key}': {e}") from None
    except yaml.YAMLError as e:
        first = " ".join(str(e).split())[:120]  # YAML's message spans lines; the CLI prints one
        raise ConfigError(f"config key '{key}': cannot parse override value {_short(text)} ({first})") from None


def apply_overrides(cfg: T, overrides: Sequence[str]) -> T:
    """Return a copy of ``cfg`` with ``section.key=value`` overrides applied (YAML values)."""
    data = to_dict(cfg)
    cls = type(cfg)
    keys = valid_keys(cls)
    maps = mapping_keys(cls)
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {_short(item)} must look like section.key=value")
        key, text = item.split("=", 1)
        key = key.strip()
        inside = next((m for m in maps if key.startswith(m + ".") and key != m + "."), None)
        if key not in keys and inside is None:
            raise ConfigError(f"unknown config key '{key}'; valid keys: {', '.join(keys)}")
        node = data
        parts = key.split(".")
        for i, p in enumerate(parts[:-1]):
            if inside is not None and i >= inside.count("."):  # inside a mapping: make the path
                nxt = node.get(p)
                if nxt is None:
                    nxt = node[p] = {}
                elif not isinstance(nxt, dict):
                    raise ConfigError(f"config key '{key}': '{'.'.join(parts[:i + 1])}' holds {_short(nxt)}, not a mapping")
            node = node[p]
        node[parts[-1]] = _parse_value(text, key)
    return from_dict(cls, data)


def load_config(cls: type[T], path: str | Path | None = None, overrides: Sequence[str] = ()) -> T:
    """Defaults of ``cls``, updated by the YAML file at ``path`` (if given), then by ``overrides``.

    ``path`` that does not exist but names a shipped config (``configs/hri_demo.yaml``) loads the
    shipped one, so the documented commands work from any directory (``torch_hri.resources``).
    """
    data: dict[str, Any] = {}
    if path is not None:
        p = resolve_config(path)
        if p.is_dir():
            raise ConfigError(f"config file '{p}' is a directory; expected a YAML file")
        if not p.is_file():
            raise ConfigError(f"config file '{p}' does not exist")
        size = p.stat().st_size
        if size > MAX_CONFIG_BYTES:
            raise ConfigError(f"config file '{p}' is {size} bytes; a config is at most {MAX_CONFIG_BYTES} bytes")
        try:
            data = _yaml_load(p.read_text()) or {}
        except ConfigError as e:
            raise ConfigError(f"config file '{p}': {e}") from None
        except yaml.YAMLError as e:
            first = " ".join(str(e).split())[:160]  # YAML's message spans lines; the CLI prints one
            raise ConfigError(f"config file '{p}' is not valid YAML: {first}") from None
        except (OSError, UnicodeDecodeError) as e:
            raise ConfigError(f"config file '{p}' cannot be read as UTF-8 text ({type(e).__name__})") from None
        if not isinstance(data, dict):
            raise ConfigError(f"config file '{p}' must hold a mapping at top level")
    cfg = from_dict(cls, data)
    return apply_overrides(cfg, overrides)


def add_config_arguments(parser: argparse.ArgumentParser, default_config: str | None = None,
                         plugins: bool = False) -> None:
    """Add ``--config PATH`` and repeatable ``--set key=value`` to a CLI parser; with ``plugins``, also
    repeatable ``--plugin FILE.py`` (controllers of :mod:`torch_hri.inner.registry`; the config needs a
    ``plugins`` key)."""
    parser.add_argument("--config", default=default_config,
                        help="YAML config file" + (f" (default: the shipped {default_config})" if default_config
                                                   else " (default: the config dataclass's defaults)"))
    if plugins:
        parser.add_argument("--plugin", dest="plugins", action="append", default=[], metavar="FILE.py",
                            help="a Python file that registers controllers (register_controller); repeatable; "
                                 "then list them with --set controllers=[pd,NAME]")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config key, e.g. --set gamma=0.99 or --set sim.q0=[0.4,-0.1] (repeatable)",
    )


def config_from_args(cls: type[T], args: argparse.Namespace) -> T:
    """The config of a CLI run: :func:`load_config` with ``args.config`` and ``args.overrides``.

    ``args`` is the namespace of a parser set up by :func:`add_config_arguments`. Raises ConfigError
    for a missing or malformed file, an unknown key or a bad value.
    """
    return with_plugins(load_config(cls, args.config, args.overrides), args)


def with_plugins(cfg: T, args: argparse.Namespace) -> T:
    """``cfg`` with the ``--plugin`` files of ``args`` appended to its ``plugins``, every entry made
    absolute (relative paths, from ``--plugin`` or the config's ``plugins:``, are read from the working
    directory) and listed once, so config.yaml, a resumed run and worker processes find the same files
    from any directory. The ``--plugin`` files are loaded now, so that a broken one is a one-line error
    before anything runs. A no-op for a config without a ``plugins`` key."""
    files = list(getattr(args, "plugins", None) or [])
    if not hasattr(cfg, "plugins"):
        if files:
            raise ConfigError(f"--plugin: this command builds no controllers; got {files[0]!r}")
        return cfg
    from .inner.registry import load_plugins

    if files:
        load_plugins(files, key="--plugin")
    merged: list[str] = []
    for f in list(cfg.plugins) + files:
        p = Path(f).expanduser()
        a = str(p.resolve()) if p.exists() else str(f)
        if a not in merged:
            merged.append(a)
    cfg.plugins = merged
    return cfg