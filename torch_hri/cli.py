"""Shared CLI conventions: one-line error messages and a non-zero exit on failure."""

from __future__ import annotations

import sys
from typing import Callable, Sequence


def run_cli(main: Callable[[Sequence[str] | None], int | None], argv: Sequence[str] | None = None) -> int:
    """Call ``main(argv)``; turn expected errors into ``error: ...`` on stderr and exit code 1."""
    try:
        rc = main(argv)
    except (ValueError, TypeError, FileNotFoundError, RuntimeError, KeyError) as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        print(f"error: {msg}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)
