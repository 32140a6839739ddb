"""The house's floors hold: every import between vln3d's packages follows an allowed arrow.

Read from the source (ast; function-level and TYPE_CHECKING imports count too). The floors,
bottom up, and why (docs/architecture.md):
- leaves: errors, ids, hashing (canonical JSON, digests), digests (how a digest is written),
  formats (what stages declare and return: pure data), runtime (what a unit ran on), progress,
  cpuinfo, colours, config, devices, checkpoint, distributed;
- data: Matterport readers, geometry, the synthetic generator (knows nothing of caching);
- models, viz: tensors and pictures (see arrays, never files in the store); nav: the navigator;
- store: bytes on disk (knows nothing of stages, data or models);
- pipeline: the engine (loads stages by reference: never imports them);
- stages: the pure functions and their records (declare outputs, never touch the store);
- experiments: orchestrators of several runs; examples: pipelines built on the engine alone (its
  demo); the face: the CLI modules.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2] / "src" / "vln3d"
LEAVES = {"errors", "ids", "hashing", "digests", "formats", "progress", "cpuinfo", "colours", "resources", "atomic",
          "runtime", "log"}
ALLOWED: dict[str, set[str]] = {
    "errors": set(), "ids": {"errors"}, "hashing": set(), "digests": set(), "formats": set(), "progress": set(),
    "cpuinfo": set(),
    "colours": set(), "resources": set(), "atomic": set(), "runtime": set(), "log": set(), "config": {"errors"},
    "devices": {"errors"},
    "checkpoint": {"errors", "atomic"},
    "distributed": {"errors", "progress", "devices", "runtime"},
    "data": LEAVES,
    "viz": LEAVES | {"data"},
    "models": LEAVES | {"data", "devices", "distributed", "checkpoint"},
    "nav": LEAVES | {"data", "models", "devices", "distributed", "checkpoint"},
    "store": {"errors", "formats", "hashing", "digests", "atomic", "progress"},
    "pipeline": LEAVES | {"store", "config"},
    "stages": LEAVES | {"pipeline", "data", "models", "nav", "viz", "config", "devices", "distributed", "checkpoint"},
    "experiments": LEAVES | {"pipeline", "config", "store"},
    "examples": LEAVES | {"pipeline"},
}
FACE = {"cli", "__main__", "__init__"}


def _floor(parts: tuple[str, ...]) -> str:
    return parts[0] if parts else "__init__"


def _imports(path: Path) -> list[tuple[int, str]]:
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module == "vln3d":
                out += [(node.lineno, f"vln3d.{a.name}") for a in node.names]
            elif node.module.startswith("vln3d."):
                out.append((node.lineno, node.module))
        elif isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names if a.name.startswith("vln3d.")]
    return out


def arrows() -> list[tuple[str, int, str, str, str]]:
    """(file, line, from floor, to floor, module) of every import between floors."""
    found = []
    for path in sorted(ROOT.rglob("*.py")):
        src = _floor(path.relative_to(ROOT).with_suffix("").parts)
        for line, module in _imports(path):
            dst = module.split(".")[1]
            if dst != src:
                found.append((str(path.relative_to(ROOT.parents[1])), line, src, dst, module))
    return found


def test_every_import_follows_an_allowed_arrow() -> None:
    bad = [f"{f}:{line}: {src} -> {dst} ({module})" for f, line, src, dst, module in arrows()
           if src not in FACE and dst not in ALLOWED.get(src, set())]
    assert not bad, "imports the layering forbids:\n" + "\n".join(bad)


def test_every_floor_is_known() -> None:
    floors = {_floor(p.relative_to(ROOT).with_suffix("").parts) for p in ROOT.rglob("*.py")}
    assert floors <= set(ALLOWED) | FACE, f"new top-level modules need a floor: {sorted(floors - set(ALLOWED) - FACE)}"


def test_the_arrows_the_review_found_are_forbidden() -> None:
    """Each arrow issue 17 removed would fail the test above if it came back."""
    for src, dst in (("models", "store"), ("data", "pipeline"), ("stages", "store"), ("models", "nav"),
                     ("nav", "pipeline"), ("store", "data"), ("pipeline", "stages"), ("data", "viz")):
        assert dst not in ALLOWED[src], f"{src} -> {dst}"
