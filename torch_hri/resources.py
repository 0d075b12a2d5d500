"""Files that ship with torch-hri: the MJCF models (``assets/``) and the YAML configs (``configs/``).

In the repository the two folders sit at the top level; the wheel carries them as the data packages
``torch_hri.assets`` and ``torch_hri.configs`` (mapped in ``setup.py``), so an installed wheel, an
editable install and a plain checkout all find them through :func:`importlib.resources`. A checkout
run without any install (``PYTHONPATH=.``) falls back to the folders beside the package.

``resolve_config`` (and ``resolve_asset`` for ``--robot assets/ur5e.xml``) lets a command such as ``--config configs/panda_tracking.yaml`` work from any
directory: a path that exists is used as given, otherwise a shipped config of that file name is.
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path

__all__ = ["asset_path", "config_path", "shipped_configs", "resolve_config", "resolve_asset"]

_KINDS = ("assets", "configs")


def _folder(kind: str) -> Path:
    if kind not in _KINDS:
        raise ValueError(f"kind: expected one of {list(_KINDS)}, got {kind!r}")
    try:
        root = importlib.resources.files(f"torch_hri.{kind}")
        path = Path(str(root))
        if path.is_dir():
            return path
    except ModuleNotFoundError:  # a checkout used without installing: the data packages are not mapped
        pass
    return Path(__file__).resolve().parents[1] / kind


def asset_path(name: str) -> Path:
    """Path of a shipped MJCF model, e.g. ``asset_path("panda.xml")``; a missing name raises."""
    p = _folder("assets") / name
    if not p.is_file():
        have = sorted(x.name for x in _folder("assets").glob("*.xml"))
        raise FileNotFoundError(f"asset '{name}' is not shipped with torch_hri; shipped: {', '.join(have)}")
    return p


def shipped_configs() -> list[str]:
    """File names of the shipped YAML configs."""
    return sorted(x.name for x in _folder("configs").glob("*.yaml"))


def config_path(name: str) -> Path:
    """Path of a shipped config, e.g. ``config_path("hri_demo.yaml")``; a missing name raises."""
    p = _folder("configs") / name
    if not p.is_file():
        raise FileNotFoundError(f"config '{name}' is not shipped with torch_hri; shipped: {', '.join(shipped_configs())}")
    return p


def resolve_config(path: str | Path) -> Path:
    """``path`` if it names an existing file, else the shipped config with that file name.

    ``configs/hri_demo.yaml``, ``hri_demo.yaml`` and ``hri_demo`` all name the shipped demo config
    when no such file exists relative to the working directory.
    """
    p = Path(path)
    if p.is_file():
        return p
    name = p.name if p.suffix else p.name + ".yaml"
    if p.parent in (Path("."), Path("configs")):
        shipped = _folder("configs") / name
        if shipped.is_file():
            return shipped
    return p


def resolve_asset(path: str | Path) -> Path:
    """``path`` if it exists, else the shipped model of that file name when ``path`` is ``assets/NAME``
    or a bare ``NAME`` (so ``--robot assets/ur5e.xml`` works from any directory); else ``path``."""
    p = Path(path)
    if p.exists() or p.parent not in (Path("."), Path("assets")):
        return p
    shipped = _folder("assets") / p.name
    return shipped if shipped.is_file() else p
