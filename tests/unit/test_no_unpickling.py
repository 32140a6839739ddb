"""Nothing read back from the store, the data root or a checkpoint is unpickled: a check over
the package's source (issue 16, item 5). torch.load must say weights_only=True, np.load
allow_pickle=False; the one pickle.load is the distributed launch's private folder."""

from __future__ import annotations

import ast
from pathlib import Path

import vln3d

SRC = Path(vln3d.__file__).parent
ALLOWED_PICKLE_LOADS = {"distributed.py"}  # rank 0's result, in a 0700 temp folder of the launch


def _calls(tree: ast.AST):
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            name = f"{f.value.id}.{f.attr}" if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) else ""
            yield name, {k.arg: k.value for k in node.keywords}, node.lineno


def _const(node: ast.AST | None) -> object:
    return node.value if isinstance(node, ast.Constant) else None


def test_no_reader_can_unpickle() -> None:
    bad = []
    for path in sorted(SRC.rglob("*.py")):
        rel = path.relative_to(SRC)
        for name, kw, line in _calls(ast.parse(path.read_text())):
            where = f"{rel}:{line}"
            if name in ("pickle.load", "pickle.loads") and str(rel) not in ALLOWED_PICKLE_LOADS:
                bad.append(f"{where}: {name}")
            if name == "torch.load" and _const(kw.get("weights_only")) is not True:
                bad.append(f"{where}: torch.load without weights_only=True")
            if name == "np.load" and _const(kw.get("allow_pickle")) is not False:
                bad.append(f"{where}: np.load without allow_pickle=False")
    assert not bad, bad
