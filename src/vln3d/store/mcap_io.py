"""MCAP artifacts: inspectable per-view records with registered schemas and provenance.

Stages build a :class:`vln3d.formats.McapLog` in memory (pure data); the store writes it with the ``mcap``
package through the same publish protocol as every other object, adding a ``provenance``
metadata record. Messages use JSON encoding with JSON-Schema schemas, so Foxglove opens them;
Foxglove schemas fit in the same way.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import orjson

from vln3d.formats.mcap_log import McapLog, Schema


def write_mcap(log: McapLog, path: Path, provenance: dict[str, str]) -> None:
    """Write ``log`` to ``path`` with a ``provenance`` metadata record."""
    from mcap.writer import Writer  # here, not at the top (nor make_reader): `pipeline status` reads no MCAP

    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="vln3d")
        schema_ids: dict[Schema | str, int] = {}
        channel_ids: dict[str, int] = {}
        for topic, schema, t, data in log.messages:
            skey = schema.name
            if skey not in schema_ids:
                schema_ids[skey] = w.register_schema(
                    name=schema.name, encoding=schema.encoding,
                    data=orjson.dumps(schema.data, option=orjson.OPT_SORT_KEYS),
                )
            if topic not in channel_ids:
                channel_ids[topic] = w.register_channel(
                    topic=topic, message_encoding="json", schema_id=schema_ids[skey]
                )
            w.add_message(channel_id=channel_ids[topic], log_time=t, data=data, publish_time=t)
        w.add_metadata("provenance", dict(sorted(provenance.items())))
        for name, meta in sorted(log.metadata.items()):
            w.add_metadata(name, dict(sorted(meta.items())))
        w.finish()


def summarize_mcap(path: Path) -> dict[str, Any]:
    """Topics with message counts and schema names, plus metadata records, of one MCAP file."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics: dict[str, dict[str, Any]] = {}
        if summary is not None and summary.statistics is not None:
            for cid, ch in summary.channels.items():
                schema = summary.schemas.get(ch.schema_id)
                topics[ch.topic] = {
                    "messages": int(summary.statistics.channel_message_counts.get(cid, 0)),
                    "schema": schema.name if schema else "",
                }
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return {"topics": dict(sorted(topics.items())), "metadata": metadata}


def read_messages(path: Path, topic: str | None = None) -> list[tuple[str, int, dict[str, Any]]]:
    """All JSON messages (topic, log_time, decoded) of one MCAP file, optionally one topic."""
    from mcap.reader import make_reader

    out = []
    with open(path, "rb") as f:
        reader = make_reader(f)
        topics = [topic] if topic else None
        for _, channel, message in reader.iter_messages(topics=topics):
            out.append((channel.topic, message.log_time, orjson.loads(message.data)))
    return out
