"""Reading through a remote cache as a composition: the local store, then the remote behind it.

A :class:`TieredObjects` is the local object store with a remote cache fixed behind it at
construction: an object missing here but held there counts as reachable (for planning), and is
copied in, hashed on the way (:func:`vln3d.store.transfer.copy`), when something reads it. The
local :class:`~vln3d.store.objects.ObjectStore` itself never touches the network.
"""

from __future__ import annotations

from pathlib import Path

from vln3d.store.objects import ObjectStore
from vln3d.store.remote_cache import RemoteCache
from vln3d.store.transfer import copy


class TieredObjects(ObjectStore):
    """The local store first, then ``remote`` (read-only here: nothing is written to it)."""

    def __init__(self, root: Path, remote: RemoteCache) -> None:
        super().__init__(root)
        self._remote = remote

    @property
    def remote(self) -> RemoteCache:
        """The remote cache behind this store."""
        return self._remote

    def reachable(self, digest: str, ext: str) -> bool:
        """Here, or on the remote (copied in when read)."""
        return self.has(digest, ext) or self._remote.has(digest, ext)

    def check(self, digest: str, ext: str) -> Path:
        """The object's path after hashing it once per process; one that only the remote holds is
        copied in first (hashed on the way: a corrupt copy is refused, naming it)."""
        if not self.has(digest, ext) and self._remote.has(digest, ext):
            copy(self._remote, self, digest, ext)
        return super().check(digest, ext)
