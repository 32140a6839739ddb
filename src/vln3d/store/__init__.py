"""Bytes on disk: content-addressed objects, run records, manifests. Knows nothing about stages."""

from vln3d.store.objects import ObjectStore, digest_bytes, digest_file, is_digest
from vln3d.store.records import RecordStore

__all__ = ["ObjectStore", "RecordStore", "digest_bytes", "digest_file", "is_digest"]
