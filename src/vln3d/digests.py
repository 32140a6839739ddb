"""How a content digest is written: ``sha256:<64 hex>``, one helper for the engine, the store and
the CLI (the computing floors' own hashing is :mod:`vln3d.hashing`, part of the stages' code)."""

from __future__ import annotations

import re
from typing import Any

PREFIX = "sha256:"
_DIGEST_RE = re.compile(r"^sha256:[0-9a-f]{64}$")


def name(hexdigest: str | Any) -> str:
    """``sha256:<hex>`` of a hex string, or of a finished ``hashlib.sha256`` object."""
    return PREFIX + (hexdigest if isinstance(hexdigest, str) else hexdigest.hexdigest())


def hex_of(digest: str) -> str:
    """The hex part of ``sha256:<hex>`` (the text itself when it has no prefix)."""
    return digest.removeprefix(PREFIX)


def is_digest(text: object) -> bool:
    """True when ``text`` is written ``sha256:<64 hex>`` (not a placeholder such as machine-dependent)."""
    return isinstance(text, str) and bool(_DIGEST_RE.match(text))


def short(digest: object, n: int = 12) -> str:
    """``sha256:<n hex>...`` for messages; anything else as it is."""
    return f"{PREFIX}{hex_of(digest)[:n]}..." if is_digest(digest) else str(digest)
