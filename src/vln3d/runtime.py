"""What a unit ran on, noted by the stage and kept in its run record (``record["runtime"]``).

A stage calls :func:`note` (``device="cuda:0", precision="bf16"``); the engine runs each stage
call inside :func:`recording` and writes what was noted beside the record's ``env``. Outside a
recording (a stage called directly, a test) :func:`note` does nothing. Provenance only: never
keyed, never part of an output's bytes.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from contextvars import ContextVar
from typing import Any

_NOTES: ContextVar[dict[str, Any] | None] = ContextVar("vln3d_runtime_notes", default=None)


@contextlib.contextmanager
def recording() -> Iterator[dict[str, Any]]:
    """Collect the :func:`note` calls made inside into the yielded dict."""
    notes: dict[str, Any] = {}
    token = _NOTES.set(notes)
    try:
        yield notes
    finally:
        _NOTES.reset(token)


def note(**values: Any) -> None:
    """Record JSON-able facts about how this unit ran (its device, precision...)."""
    notes = _NOTES.get()
    if notes is not None:
        notes.update(values)


def compute_note(device: Any, precision: str = "fp32", tf32: bool = False, **more: Any) -> None:
    """The torch stages' note: the device they ran on (``cuda:0``, ``cpu``), with its name on a GPU."""
    import torch

    dev = torch.device(device)
    facts: dict[str, Any] = {"device": str(dev), "precision": precision, "tf32": tf32, **more}
    if dev.type == "cuda":
        facts["gpu"] = torch.cuda.get_device_name(dev)
    note(**facts)
