"""Scan and viewpoint ids: plain names, safe to use in paths and addresses."""

from __future__ import annotations

import re

from vln3d.errors import Vln3dError

_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_\-]*$")


class IdError(Vln3dError, ValueError):
    """An id that is not a plain name (a ValueError too, for callers that catch those)."""


def check_id(kind: str, value: str) -> str:
    """Return ``value`` if it is a valid id: letters, digits, '_' and '-', no separators or '..'."""
    if not isinstance(value, str) or not _ID_RE.match(value):
        raise IdError(f"invalid {kind} id {value!r}: use letters, digits, '_' and '-' only")
    return value
