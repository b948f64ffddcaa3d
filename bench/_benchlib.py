"""Helpers shared by the benchmark programs (not a benchmark itself: ``make bench`` skips ``_*.py``)."""

from __future__ import annotations

from pathlib import Path
import shlex
import sys


def command_line() -> str:
    """This run's command line, the interpreter relative to the working directory when below it."""
    exe = Path(sys.executable)
    try:
        exe = exe.relative_to(Path.cwd())
    except ValueError:
        pass
    return shlex.join([str(exe), *sys.argv])
