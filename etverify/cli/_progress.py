"""The one-line progress display of the long commands (certify, timing-map): elapsed seconds
and a message, rewritten in place on stderr; silent under --quiet or --json or without a
terminal."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable


def progress_printer(args) -> tuple[Callable[[str], None], Callable[[], None]]:
    """``(progress(msg), done())`` for a command's parsed ``args``."""
    show = not (getattr(args, "quiet", False) or getattr(args, "json", False)) \
        and sys.stderr.isatty()
    t0 = time.perf_counter()

    def progress(msg: str) -> None:
        if show:
            print(f"\r[{time.perf_counter() - t0:6.1f} s] {msg}\033[K", end="", file=sys.stderr,
                  flush=True)

    def done() -> None:
        if show:
            print(file=sys.stderr)

    return progress, done
