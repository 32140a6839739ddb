"""Code digests that move only with code: recorded in each run record, reported as drift by status.

A stage's code is its function's module, the modules it declares (``Stage.code``) and every
module under its code roots that those import, transitively (so a helper missing from
``code=`` still counts). The roots (``Stage.code_roots``) are the packages that compute what the
stage returns: the stage, or the pipeline it is in, declares them; the engine names none.
Each module is hashed as its token stream without comments, docstrings or blank lines: a
comment or docstring edit leaves the digest, the manifests and ``pipeline status`` as they were;
any change to what runs moves it. Tokens, not ``ast.unparse``, so the digest does not depend on
the Python version's unparser.
"""

from __future__ import annotations

import ast
import contextlib
import hashlib
import importlib
import importlib.util
import inspect
import io
import json
import os
import tokenize
from collections.abc import Callable, Iterator, Mapping, Sequence
from functools import lru_cache
from pathlib import Path
from typing import Any

from vln3d import digests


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


def _text_key(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def _under(module: str, roots: Sequence[str]) -> bool:
    return any(module == r or module.startswith(r + ".") for r in roots)


@lru_cache(maxsize=1024)
def _parsed_imports(text: str, roots: tuple[str, ...]) -> tuple[str, ...]:
    """The modules under ``roots`` that a module's text imports (module level and inside
    functions); memoised by the text itself, as :func:`stripped` is."""
    tree = ast.parse(text)
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module and _under(node.module, roots):
            for a in node.names:  # `from pkg import mod` imports a module
                sub = _module_of(f"{node.module}.{a.name}")
                found.add(sub or node.module)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names if _under(a.name, roots))
    return tuple(sorted(m for m in found if _under(m, roots)))


class CodeDigests:
    """One engine's code digests, and what parsing found to make them, by the sha256 of each
    module's text (its imports under the stage's code roots) and of each stage's module texts
    (its digest). Kept in the user's cache folder (``engine.code_cache``) by `pipeline run`, read by every
    command, so `pipeline status` does not parse 50 modules to learn the code is unchanged; an
    edited module is a new text, so it is parsed again. Without a ``path``, nothing is kept."""

    SCHEMA = 2

    def __init__(self, path: Path | None = None) -> None:
        self.path = Path(path) if path is not None else None
        self.imports: dict[str, list[str]] = {}
        self.digests: dict[str, str] = {}
        self._added = False
        self._steady: dict[int, str] | None = None  # within :meth:`steady`: each stage's digest, once
        if self.path is not None:
            self._load(self.path)

    def _load(self, path: Path) -> None:
        """Take what an earlier run found (a missing or unreadable file: nothing; it is only a cache)."""
        try:
            doc = json.loads(path.read_text())
        except (OSError, ValueError):
            return
        if isinstance(doc, dict) and doc.get("schema") == self.SCHEMA:
            for part, into in (("imports", self.imports), ("digests", self.digests)):
                if isinstance(doc.get(part), dict):
                    into.update(doc[part])

    def save(self, stages: Sequence[Any] = ()) -> None:
        """Digest ``stages`` (what status will ask about) and keep what this engine found for the
        next command (written only when something is new)."""
        for stage in stages:
            self.of(stage)
        if not self._added or self.path is None:
            return
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp.write_text(json.dumps({"schema": self.SCHEMA, "imports": self.imports, "digests": self.digests},
                                      sort_keys=True))
            os.replace(tmp, self.path)
            self._added = False
        except OSError:  # a read-only or full store: the cache is optional
            tmp.unlink(missing_ok=True)

    def _imports(self, module: str, roots: tuple[str, ...]) -> tuple[str, ...]:
        text = source(module)
        if text is None:
            return ()
        key = f"{_text_key(text)}:{','.join(roots)}"
        known = self.imports.get(key)
        if isinstance(known, list):
            return tuple(known)
        found = _parsed_imports(text, roots)
        self.imports[key], self._added = list(found), True
        return found

    def modules(self, fn: Callable[..., object], declared: Sequence[str], roots: Sequence[str] = ()) -> list[str]:
        """fn's module, then every declared module and the modules under ``roots`` they import,
        transitively."""
        first = inspect.getmodule(fn)
        start = first.__name__ if first is not None else ""
        roots = tuple(roots)
        seen, todo = [start], [*declared, *self._imports(start, roots)]
        while todo:
            m = todo.pop(0)
            if m not in seen:
                seen.append(m)
                todo.extend(self._imports(m, roots))
        return [seen[0], *sorted(seen[1:])]

    def digest(self, fn: Callable[..., object], declared: Sequence[str], roots: Sequence[str] = ()) -> str:
        """sha256 over the stripped tokens of :meth:`modules` (their names included)."""
        names = self.modules(fn, declared, roots)
        texts = [source(name) for name in names]
        key = _text_key(json.dumps([[n, _text_key(t) if t is not None else None]
                                    for n, t in zip(names, texts, strict=True)] + [getattr(fn, "__qualname__", "?")]))
        known = self.digests.get(key)
        if isinstance(known, str):
            return known
        h = hashlib.sha256()
        for name, text in zip(names, texts, strict=True):
            h.update(name.encode() + b"\x01")
            h.update(stripped(text) if text is not None else getattr(fn, "__qualname__", "?").encode())
        digest = digests.name(h)
        self.digests[key], self._added = digest, True
        return digest

    def of(self, stage: Any) -> str:
        """The digest of the code that computes ``stage`` now (its fn, ``code`` and ``code_roots``)."""
        if self._steady is None:
            return self.digest(stage.fn, stage.code, stage.code_roots)
        if id(stage) not in self._steady:
            self._steady[id(stage)] = self.digest(stage.fn, stage.code, stage.code_roots)
        return self._steady[id(stage)]

    @contextlib.contextmanager
    def steady(self) -> Iterator[None]:
        """Within it, each stage's code is read and digested once, not once per unit (`pipeline
        status` asks for every unit; the code does not change while one command reports)."""
        outer = self._steady
        self._steady = {} if outer is None else outer
        try:
            yield
        finally:
            self._steady = outer

    def is_current(self, stage: Any, recorded: str | None) -> bool:
        """Whether a run record's code digest names the code of ``stage`` as it is now (either way
        of digesting)."""
        # in order of cost: the legacy digest (only old stores carry it) is computed last
        return recorded == self.of(stage) or recorded == stage.legacy_code_digest


def code_modules(fn: Callable[..., object], declared: Sequence[str], roots: Sequence[str] = ()) -> list[str]:
    """:meth:`CodeDigests.modules`, parsed afresh (nothing kept)."""
    return CodeDigests().modules(fn, declared, roots)


def code_digest(fn: Callable[..., object], declared: Sequence[str], roots: Sequence[str] = ()) -> str:
    """:meth:`CodeDigests.digest`, parsed afresh (nothing kept)."""
    return CodeDigests().digest(fn, declared, roots)


def vouched(recorded: Mapping[str, Any], committed: Mapping[str, Any] | None, current: str) -> bool:
    """Whether a record made by other code is vouched for as the current code's: the manifests
    (``committed``: their entry of the same unit) say the current code made the same key with the
    same outputs, every output digest a real one (a machine-dependent one vouches for nothing).
    This is the rule for old code digests: a reader checks it by opening the manifest."""
    if committed is None or committed.get("code") != current or committed.get("key") != recorded.get("key"):
        return False
    if not digests.is_digest(committed.get("key")):
        return False
    ours, theirs = recorded.get("outputs", {}), committed.get("outputs", {})
    return set(ours) == set(theirs) and all(
        digests.is_digest(theirs[n].get("digest")) and theirs[n].get("digest") == ours[n].get("digest") for n in ours)


def legacy_code_digest(fn: Callable[..., object], declared: Sequence[str]) -> str:
    """The digest stores made before issue 17 recorded: the whole source of fn's module and of the
    declared modules, comments included. A record carrying it is still current while that source
    is unchanged, so the new digest does not strand every cached unit."""
    h = hashlib.sha256()
    first = inspect.getmodule(fn)
    for name in [first.__name__ if first is not None else "", *declared]:
        text = source(name) if name else None
        h.update(text.encode() if text is not None else getattr(fn, "__qualname__", "?").encode())
    return digests.name(h)
