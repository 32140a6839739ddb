"""Atomic checkpoint files for resumable training loops."""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any


def atomic_write(write: Callable[[str], None], path: Path) -> None:
    """``write(tmp)`` then rename over ``path``: a kill never leaves a half-written checkpoint."""
    tmp = path.with_name(path.name + ".tmp")
    write(str(tmp))
    os.replace(tmp, path)


STATE, OPTIM = "state.json", "optim.pt"


def load_checkpoint(workdir: Path, model: Any, opt: Any, weights: str) -> dict[str, Any] | None:
    """Restore ``model`` and ``opt`` from ``workdir`` and return the saved state, or None when
    there is no checkpoint yet (the state file is written last, so its presence means complete)."""
    import torch
    from safetensors.torch import load_file

    state_path = Path(workdir) / STATE
    if not state_path.exists():
        return None
    model.load_state_dict(load_file(Path(workdir) / weights))
    # map to CPU: the optimizer moves its state to its parameters' device (a GPU run resumes anywhere)
    opt.load_state_dict(torch.load(Path(workdir) / OPTIM, weights_only=True, map_location="cpu"))
    return json.loads(state_path.read_text())


def save_checkpoint(workdir: Path, model: Any, opt: Any, weights: str, state: dict[str, Any]) -> None:
    """Weights, optimizer, then the state (the commit marker), each replaced atomically."""
    import torch
    from safetensors.torch import save_file

    atomic_write(lambda p: save_file(model.state_dict(), p), Path(workdir) / weights)
    atomic_write(lambda p: torch.save(opt.state_dict(), p), Path(workdir) / OPTIM)
    atomic_write(lambda p: Path(p).write_text(json.dumps(state)), Path(workdir) / STATE)
