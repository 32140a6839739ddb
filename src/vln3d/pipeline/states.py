"""The engine's words for where a unit stands and how it came out, as enums (the same strings the
CLI prints and its JSON holds; ``StrEnum`` members are those strings).

- :class:`State` — a planned unit against the store: FRESH (its record is there and current),
  STALE (there is an entry, but something it was made from changed: the cause says what),
  MISSING (never made here, or its objects are gone); while planning also BLOCKED and ERROR.
- :class:`Status` — a unit's result in a run: ok (computed), cached (found), failed, skipped (an
  input of its was not there); :attr:`Status.tick` is how a progress line counts it.
- :class:`Direction` — a transfer between the store and a remote: push or pull (defined with the
  transfers, in :mod:`vln3d.store.transfer`; named here with the engine's other words).

Everything else in the engine compares against these members, never against string literals
(tests/unit/test_states.py reads the source to keep it so).
"""

from __future__ import annotations

from enum import StrEnum

from vln3d.progress import Tick
from vln3d.store.transfer import Direction

__all__ = ["Direction", "State", "Status"]


class State(StrEnum):
    FRESH = "FRESH"
    STALE = "STALE"
    MISSING = "MISSING"
    BLOCKED = "BLOCKED"  # planning: an input is produced by a unit that is not there (its cause says which)
    ERROR = "ERROR"  # planning: its key could not be computed (a source that cannot be read)


class Status(StrEnum):
    OK = "ok"
    CACHED = "cached"
    FAILED = "failed"
    SKIPPED = "skipped"

    @property
    def done(self) -> bool:
        """Computed or found: its outputs are there for the units after it."""
        return self in (Status.OK, Status.CACHED)

    @property
    def tick(self) -> Tick:
        """How a progress line counts it (a skipped unit with the failed ones)."""
        return {Status.OK: Tick.DONE, Status.CACHED: Tick.CACHED}.get(self, Tick.FAILED)
