"""Atomic checkpoint files for resumable training loops (written through :mod:`vln3d.atomic`)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from vln3d.atomic import replacing, write_bytes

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

    with replacing(Path(workdir) / weights) as tmp:  # from the host: a GPU run resumes anywhere
        save_file({k: v.detach().cpu() for k, v in model.state_dict().items()}, str(tmp))
    with replacing(Path(workdir) / OPTIM) as tmp:
        torch.save(opt.state_dict(), tmp)
    write_bytes(Path(workdir) / STATE, json.dumps(state).encode(), durable=False)
