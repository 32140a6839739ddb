"""Exceptions shared by every layer; each message names the file, key or partition at fault."""

import errno

# OS errors that are the machine's state, not a bug: reported as one line, never a traceback.
ENVIRONMENT_ERRNOS = {errno.ENOSPC: "the disk is full: free space (e.g. `pipeline gc`) and rerun",
                      errno.EDQUOT: "the disk quota is exhausted: free space and rerun",
                      errno.EROFS: "the file system is read-only: use a writable --store",
                      errno.EACCES: "permission denied: use a --store you may write",
                      errno.EPERM: "permission denied: use a --store you may write"}


def describe_os_error(e: OSError, where: str) -> str | None:
    """One line for an OS error caused by the machine's state (full disk, read-only, permissions),
    naming the file when the OS says which, else ``where``; None for any other error."""
    hint = ENVIRONMENT_ERRNOS.get(e.errno or 0)
    if hint is None:
        return None
    return f"cannot write {e.filename or where}: {e.strerror} ({hint})"


class Vln3dError(Exception):
    """Base class: an error the CLI reports as one clear line (exit code 2)."""


class ConfigError(Vln3dError):
    """A config file or key is wrong (unknown key, wrong type, bad value)."""


class DagError(Vln3dError):
    """The stage graph is invalid (unknown input, cycle, type mismatch, duplicate name)."""


class StageError(Vln3dError):
    """A stage function failed or returned outputs that do not match its declaration."""


class CorruptObjectError(Vln3dError):
    """A stored object does not hash to its name, or is missing."""


class StoreError(Vln3dError):
    """A manifest or another file of the store cannot be read (corrupt, merge markers); names it."""


class SourceError(Vln3dError):
    """A declared external input (a file under --data-root, a model path) is missing or unreadable."""


class DataError(Vln3dError):
    """An input file is missing, unreadable or not in the documented format; names the file."""
