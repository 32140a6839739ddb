"""Code digests that move only with code: recorded in each run record, reported as drift by status.

A stage's code is its function's module, the modules it declares (``Stage.code``) and every
vln3d module of the computing floors those import, transitively (so a helper missing from
``code=`` still counts). Each module is hashed as its token stream without comments, docstrings
or blank lines: a comment or docstring edit leaves the digest, the manifests and ``pipeline
status`` as they were; any change to what runs moves it. Tokens, not ``ast.unparse``, so the
digest does not depend on the Python version's unparser.
"""

from __future__ import annotations

import ast
import hashlib
import importlib
import importlib.util
import inspect
import io
import json
import os
import tokenize
from collections.abc import Callable, Sequence
from functools import cache, lru_cache
from importlib import resources
from pathlib import Path

# The floors whose modules compute what a stage returns: not the engine, store or CLI around it,
# not the pictures (viz: for inspect), not other stage modules (resolvers and dataset bindings).
CODE_FLOORS = ("data", "models", "nav", "formats", "hashing", "devices", "distributed", "checkpoint")


def _docstring_lines(tree: ast.AST) -> set[int]:
    lines: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            body = getattr(node, "body", [])
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
                    and isinstance(body[0].value.value, str):
                lines.update(range(body[0].lineno, (body[0].end_lineno or body[0].lineno) + 1))
    return lines


@lru_cache(maxsize=512)
def stripped(source: str) -> bytes:
    """The module's tokens without comments, docstrings and blank lines, as bytes to hash
    (memoised by the text itself: the stages share most modules, and an edit is a new text)."""
    doc = _docstring_lines(ast.parse(source))
    out, in_doc = [], False
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type in (tokenize.COMMENT, tokenize.NL, tokenize.ENCODING):
            continue
        if tok.type == tokenize.STRING and tok.start[0] in doc:
            in_doc = True  # the docstring's statement ends at the next NEWLINE: drop that too
            continue
        if tok.type == tokenize.NEWLINE and in_doc:
            in_doc = False
            continue
        out.append(f"{tok.type}:{tok.string}")
    return "\x00".join(out).encode()


def _floor(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == "vln3d" else ""


def _module_of(name: str) -> str | None:
    """``name`` if it is a module. Only a package's spec is asked for its submodules, so that
    finding ``vln3d.devices.torch_threads`` never runs ``vln3d.devices`` (nor the torch it imports)."""
    parent = name.rpartition(".")[0]
    try:
        if parent and parent != "vln3d":
            spec = importlib.util.find_spec(parent)
            if spec is None or spec.submodule_search_locations is None:
                return None  # a plain module has no submodules: the name is an attribute
        return name if importlib.util.find_spec(name) is not None else None
    except (ImportError, ValueError):
        return None


def source(module: str) -> str | None:
    """A module's source text, read from its file without importing (running) it; read afresh
    each time, so an edit is seen (as ``inspect.getsource`` did)."""
    try:
        spec = importlib.util.find_spec(module)
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.origin or not spec.origin.endswith(".py"):
        return None
    try:
        with open(spec.origin, encoding="utf-8") as f:
            return f.read()
    except OSError:
        return None


# What parsing found, by the sha256 of a module's text: its vln3d imports, and each stage's digest
# by the texts of its modules. Kept in the store (``cache/code.json``) by `pipeline run`, read by
# every command, so `pipeline status` does not parse 50 modules to learn the code is unchanged.
_KNOWN: dict[str, dict[str, object]] = {"imports": {}, "digests": {}}
_ADDED = [False]


def load_known(path: Path) -> None:
    """Take what an earlier run found (a missing or unreadable file: nothing; it is only a cache)."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return
    if isinstance(doc, dict) and doc.get("schema") == 1:
        for part in ("imports", "digests"):
            if isinstance(doc.get(part), dict):
                _KNOWN[part].update(doc[part])


def save_known(path: Path) -> None:
    """Keep what this process found for the next command (written only when something is new)."""
    if not _ADDED[0]:
        return
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(json.dumps({"schema": 1, **_KNOWN}, sort_keys=True))
        os.replace(tmp, path)
        _ADDED[0] = False
    except OSError:  # a read-only or full store: the cache is optional
        tmp.unlink(missing_ok=True)


def _text_key(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


@cache
def _imports(module: str) -> tuple[str, ...]:
    """The vln3d modules ``module`` imports (module level and inside functions)."""
    text = source(module)
    if text is None:
        return ()
    key = _text_key(text)
    known = _KNOWN["imports"].get(key)
    if isinstance(known, list):
        return tuple(known)
    found = _parsed_imports(text)
    _KNOWN["imports"][key], _ADDED[0] = list(found), True
    return found


def _parsed_imports(text: str) -> tuple[str, ...]:
    tree = ast.parse(text)
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module and node.module.startswith("vln3d"):
            for a in node.names:  # `from vln3d.data import layout` imports a module
                sub = _module_of(f"{node.module}.{a.name}")
                found.add(sub or node.module)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("vln3d."))
    return tuple(sorted(m for m in found if _floor(m) in CODE_FLOORS))


def code_modules(fn: Callable[..., object], declared: Sequence[str]) -> list[str]:
    """fn's module, then every declared module and the computing modules they import, transitively."""
    first = inspect.getmodule(fn)
    start = first.__name__ if first is not None else ""
    seen, todo = [start], [*declared, *_imports(start)]
    while todo:
        m = todo.pop(0)
        if m not in seen:
            seen.append(m)
            todo.extend(_imports(m))
    return [seen[0], *sorted(seen[1:])]


def code_digest(fn: Callable[..., object], declared: Sequence[str]) -> str:
    """sha256 over the stripped tokens of :func:`code_modules` (their names included)."""
    names = code_modules(fn, declared)
    texts = [source(name) for name in names]
    key = _text_key(json.dumps([[n, _text_key(t) if t is not None else None] for n, t in zip(names, texts, strict=True)]
                               + [getattr(fn, "__qualname__", "?")]))
    known = _KNOWN["digests"].get(key)
    if isinstance(known, str):
        return known
    h = hashlib.sha256()
    for name, text in zip(names, texts, strict=True):
        h.update(name.encode() + b"\x01")
        h.update(stripped(text) if text is not None else getattr(fn, "__qualname__", "?").encode())
    digest = "sha256:" + h.hexdigest()
    _KNOWN["digests"][key], _ADDED[0] = digest, True
    return digest


@cache
def equivalent_digests(stage: str) -> frozenset[str]:
    """Older digests of code that computes what this release's code computes (a migration table,
    ``vln3d/resources/code_equivalents.json``), so a digest change does not strand cached units."""
    doc = json.loads(resources.files("vln3d.resources").joinpath("code_equivalents.json").read_text())
    return frozenset(doc["stages"].get(stage, ()))


def legacy_code_digest(fn: Callable[..., object], declared: Sequence[str]) -> str:
    """The digest stores made before issue 17 recorded: the whole source of fn's module and of the
    declared modules, comments included. A record carrying it is still current while that source
    is unchanged, so the new digest does not strand every cached unit."""
    h = hashlib.sha256()
    first = inspect.getmodule(fn)
    for name in [first.__name__ if first is not None else "", *declared]:
        text = source(name) if name else None
        h.update(text.encode() if text is not None else getattr(fn, "__qualname__", "?").encode())
    return "sha256:" + h.hexdigest()
