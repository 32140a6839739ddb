"""Scan and viewpoint ids: plain names, safe to use in paths and addresses."""

from __future__ import annotations

import re

_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_\-]*$")


def check_id(kind: str, value: str) -> str:
    """Return ``value`` if it is a valid id: letters, digits, '_' and '-', no separators or '..'."""
    if not isinstance(value, str) or not _ID_RE.match(value):
        raise ValueError(f"invalid {kind} id {value!r}: use letters, digits, '_' and '-' only")
    return value
