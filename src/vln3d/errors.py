"""Exceptions shared by every layer; each message names the file, key or partition at fault."""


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
