"""A log of JSON messages on topics with registered schemas, built by a stage in memory (pure data).

The store writes it as an MCAP file (:mod:`vln3d.store.mcap_io`); Foxglove opens it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import orjson


@dataclass(frozen=True)
class Schema:
    """A registered message schema (``jsonschema`` encoding by default)."""

    name: str
    data: dict[str, Any]
    encoding: str = "jsonschema"


@dataclass
class McapLog:
    """An in-memory MCAP log: messages per topic, written by the store on publish."""

    messages: list[tuple[str, Schema, int, bytes]] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)

    def add(self, topic: str, schema: Schema, message: dict[str, Any] | bytes, log_time_ns: int) -> None:
        """Append one message. ``log_time_ns`` must be deterministic (not the wall clock)."""
        data = message if isinstance(message, bytes) else orjson.dumps(message)
        self.messages.append((topic, schema, int(log_time_ns), data))

    def topic_counts(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        for topic, _, _, _ in self.messages:
            counts[topic] = counts.get(topic, 0) + 1
        return dict(sorted(counts.items()))
