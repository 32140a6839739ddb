"""Atomic checkpoint files for resumable training loops."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path


def atomic_write(write: Callable[[str], None], path: Path) -> None:
    """``write(tmp)`` then rename over ``path``: a kill never leaves a half-written checkpoint."""
    tmp = path.with_name(path.name + ".tmp")
    write(str(tmp))
    os.replace(tmp, path)
