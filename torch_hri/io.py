"""File I/O: atomic writes (temp file + rename) and safe loading of torch files.

Every ``.pt`` file the library reads may come from someone else, so none is unpickled with
arbitrary objects: :func:`safe_torch_load` uses ``torch.load(weights_only=True)`` (tensors, numbers,
strings and plain containers only) and checks the file's ``format`` marker, so a crafted file
cannot run code and a file that is not ours is a one-line error.
"""

from __future__ import annotations

import json
import pickle
import re
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import torch

__all__ = ["atomic_torch_save", "atomic_write_json", "atomic_write_text", "to_jsonable", "safe_torch_load"]


def _read_umask() -> int:
    mask = os.umask(0)  # the only portable way to read it; done once, at import, before any thread
    os.umask(mask)
    return mask


#: what ``open()`` gives a new file under the process umask (mkstemp's temp file is 0600)
_FILE_MODE = 0o666 & ~_read_umask()


def _atomic_write(path: str | Path, write) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        try:  # results are ordinary files, readable as the umask allows; a filesystem without modes is fine
            os.chmod(tmp, _FILE_MODE)
        except OSError:
            pass
        os.replace(tmp, path)  # atomic on POSIX: readers never see a half-written file
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_torch_save(obj: Any, path: str | Path) -> Path:
    """``torch.save(obj)`` to ``path`` atomically: written to a temp file in the same folder, fsynced, renamed.

    Missing parent folders are created. A reader never sees a half-written file, and on any error the
    temp file is removed and the exception re-raised (an existing ``path`` is left as it was).
    Returns ``path`` as a :class:`~pathlib.Path`.
    """
    return _atomic_write(path, lambda f: torch.save(obj, f))


def to_jsonable(x: Any) -> Any:
    """Tensors/arrays -> nested lists; non-finite floats -> None (JSON has no NaN)."""
    if isinstance(x, torch.Tensor):
        return to_jsonable(x.detach().cpu().tolist())
    if hasattr(x, "tolist") and not isinstance(x, (str, bytes)):
        return to_jsonable(x.tolist())
    if isinstance(x, dict):
        return {str(k): to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_jsonable(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def atomic_write_json(obj: Any, path: str | Path) -> Path:
    """Write ``obj`` as indented JSON to ``path`` atomically (see :func:`atomic_torch_save`).

    ``obj`` is first passed through :func:`to_jsonable` (tensors and arrays become lists, NaN/inf
    become ``null``). Raises TypeError if something in it is still not JSON-serialisable; nothing is
    written then. Returns ``path`` as a :class:`~pathlib.Path`.
    """
    text = json.dumps(to_jsonable(obj), indent=2)
    return _atomic_write(path, lambda f: f.write(text.encode()))


def atomic_write_text(text: str, path: str | Path) -> Path:
    """Write the string ``text`` (UTF-8) to ``path`` atomically (see :func:`atomic_torch_save`); returns the Path."""
    return _atomic_write(path, lambda f: f.write(text.encode()))


def safe_torch_load(path: str | Path, what: str = "file", fmt: str | None = None) -> Any:
    """Load a torch file without unpickling arbitrary objects; errors name ``what`` and the path.

    ``fmt``: the expected value of the file's top-level ``"format"`` key (a dict is then required).
    Raises FileNotFoundError for a missing file and ValueError for a file that is empty, truncated,
    not a torch file, holds objects other than tensors and plain containers, or has another format.
    """
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{what} '{p}' is a directory; expected a file")
    if not p.is_file():
        raise FileNotFoundError(f"{what} '{p}' does not exist")
    if p.stat().st_size == 0:
        raise ValueError(f"{what} '{p}': the file is empty")
    try:
        obj = torch.load(p, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        found = re.search(r"WeightsUnpickler error:\s*([^\n]+)", str(e))
        first = found.group(1) if found else (str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__)
        if "Unsupported global" in str(e) or "GLOBAL" in str(e):
            raise ValueError(f"{what} '{p}': refused to load, it holds Python objects other than tensors and plain "
                             f"containers (not a torch_hri file; loading it could run code)") from None
        raise ValueError(f"{what} '{p}': not a readable torch file ({first[:120]})") from None
    except (RuntimeError, EOFError, OSError, ValueError, TypeError, AttributeError, IndexError, KeyError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ValueError(f"{what} '{p}': not a readable torch file, truncated or corrupt ({first[:120]})") from None
    if fmt is not None and (not isinstance(obj, dict) or obj.get("format") != fmt):
        raise ValueError(f"{what} '{p}': not a {fmt} file")
    return obj
