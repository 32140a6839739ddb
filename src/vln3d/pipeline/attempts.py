"""What a resumable unit cost over every attempt, kills included.

A resumable stage (``Stage(resumable=True)``) that is killed resumes from its work folder's
checkpoint, so the attempt that finally commits did only part of the work. Each attempt is noted
in the work folder (``.attempts.json``, written atomically) when it starts; when
the next one starts, a killed attempt is closed at the last write anywhere in the work folder (its
last checkpoint or log line: what came after it was lost and is done again, so it is not counted).
The run record's ``timing.seconds`` is then the sum over the attempts and ``timing.attempts``
lists them. The note goes with the work folder when the unit commits (or ``pipeline gc`` drops it).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from vln3d.atomic import write_bytes

NOTE = ".attempts.json"


def attempts_path(workdir: Path) -> Path:
    """The note of a work folder's attempts (inside it, so it goes wherever the folder goes)."""
    return workdir / NOTE


def last_write(workdir: Path) -> float | None:
    """The newest modification time of anything the stage wrote under ``workdir`` (None when it
    wrote nothing)."""
    times = ([p.stat().st_mtime for p in workdir.rglob("*") if p.is_file() and p.name != NOTE]
             if workdir.is_dir() else [])
    return max(times, default=None)


def begin(workdir: Path, started: float) -> list[dict[str, Any]]:
    """Note an attempt starting at ``started`` (seconds since the epoch); return the earlier
    attempts, each ``{"started", "seconds"}``, the last of them closed at the work folder's last
    write. A note that cannot be read is set aside: its attempts are not counted, and it says so."""
    path = attempts_path(workdir)
    earlier: list[dict[str, Any]] = []
    if path.exists():
        try:
            earlier = _attempts(json.loads(path.read_text()))
        except (ValueError, UnicodeDecodeError) as e:
            earlier = [{"unreadable": f"{path.name}: {e}"}]
    if earlier and "seconds" not in earlier[-1] and "unreadable" not in earlier[-1]:
        last = last_write(workdir)
        begun = earlier[-1]["started"]
        earlier[-1] = {"started": begun, "seconds": round(max(0.0, (last or begun) - begun), 3)}
    write_bytes(path, json.dumps([*earlier, {"started": started}]).encode(), durable=False)
    return earlier


def _attempts(doc: Any) -> list[dict[str, Any]]:
    """The attempts of a note, or ValueError saying why it is not one."""
    if not isinstance(doc, list) or not all(
            isinstance(a, dict) and isinstance(a.get("started"), int | float)
            and isinstance(a.get("seconds", 0.0), int | float) for a in doc if "unreadable" not in a):
        raise ValueError("not a list of attempts with 'started' times and 'seconds' counts")
    return doc


def timing(earlier: list[dict[str, Any]], started: float, seconds: float) -> dict[str, Any]:
    """The run record's ``timing`` of a unit whose last attempt began at ``started`` and took
    ``seconds``: ``seconds`` summed over the attempts, ``attempts`` listed when there were earlier ones."""
    out: dict[str, Any] = {"started": _utc(started)}
    out["seconds"] = round(seconds + sum(float(a["seconds"]) for a in earlier if "seconds" in a), 6)
    if earlier:
        out["attempts"] = [{"started": _utc(a["started"]), "seconds": a["seconds"]} if "seconds" in a else a
                           for a in earlier] + [{"started": _utc(started), "seconds": round(seconds, 6)}]
    return out


def _utc(t: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t))

