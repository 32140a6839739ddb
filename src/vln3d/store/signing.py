"""Run records bound to their writer: an HMAC with a team's key over what a record claims.

A reader of a remote recomputes a record's key from what the key is made of (stage, version,
partition, params, inputs, sources), so a record cannot claim another unit; but nothing in the
key covers the outputs. A team that shares a remote can sign what it pushes: the signature is an
HMAC-SHA256, with the key in ``$VLN3D_TEAM_KEY`` (never in a config or a store), over the
record's key and its outputs; a reader whose config sets ``remote.require_signed`` refuses a
record that is unsigned or signed with another key. docs/remote.md states the trust model.
"""

from __future__ import annotations

import hashlib
import hmac
import os
from collections.abc import Mapping
from typing import Any

import orjson

TEAM_KEY_ENV = "VLN3D_TEAM_KEY"
ALGORITHM = "hmac-sha256"


def team_key() -> bytes | None:
    """The team key from the environment (None when unset or empty)."""
    text = os.environ.get(TEAM_KEY_ENV, "")
    return text.encode() if text else None


def _signed_bytes(record: Mapping[str, Any]) -> bytes:
    return orjson.dumps({"key": record["key"], "outputs": record["outputs"]}, option=orjson.OPT_SORT_KEYS)


def _mac(record: Mapping[str, Any], key: bytes) -> str:
    return hmac.new(key, _signed_bytes(record), hashlib.sha256).hexdigest()


def signed(record: Mapping[str, Any], key: bytes) -> dict[str, Any]:
    """``record`` with its ``signature`` (replacing any it had)."""
    return {**record, "signature": {"alg": ALGORITHM, "value": _mac(record, key)}}


def unsigned(record: Mapping[str, Any]) -> dict[str, Any]:
    """``record`` without a signature: what two copies of one record are compared on."""
    return {k: v for k, v in record.items() if k != "signature"}


def signature_problem(record: Mapping[str, Any], key: bytes) -> str:
    """Why ``record`` is not signed with ``key`` ("" when it is)."""
    sig = record.get("signature")
    if not isinstance(sig, Mapping) or "value" not in sig:
        return "it is unsigned"
    if sig.get("alg") != ALGORITHM:
        return f"its signature is {sig.get('alg')!r}, not {ALGORITHM}"
    try:
        ok = hmac.compare_digest(str(sig["value"]), _mac(record, key))
    except (KeyError, TypeError, ValueError):
        return "its key or outputs cannot be read"
    return "" if ok else "its signature does not match its key and outputs under the team key (forged, or signed " \
                         "with another key)"
