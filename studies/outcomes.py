"""Per-instruction outcomes of navigation runs, kept in a committed JSON beside a study's table,
so that two runs can be paired (exact McNemar, SR and SPL differences) long after their units
have left the store (a new machine starts with an empty one).

The document::

    {"instructions": {split: [instr_id, ...]},          # every instruction the runs scored
     "runs": {run: {split: {instr_id: spl, ...}}}}       # the instructions a run solved, with their SPL

A failed instruction has SPL 0 and a solved one SPL > 0, so the solved instructions with their
SPL say everything the paired tests need.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from navigation import mcnemar, paired_difference

Doc = dict[str, Any]


def read_json(path: Path, empty: Any) -> Any:
    """A study's committed JSON at ``path`` (``empty`` if it does not exist yet); ValueError
    naming the file if it is not JSON."""
    try:
        return json.loads(path.read_text()) if path.exists() else empty
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not JSON ({e}): restore it (git checkout) or remove it") from None


def load(path: Path) -> Doc:
    """The outcomes document at ``path`` (empty if it does not exist yet); ValueError naming the
    file if it is not one."""
    doc = read_json(path, {})
    got = {"instructions": doc.get("instructions", {}), "runs": doc.get("runs", {})} if isinstance(doc, dict) else None
    if got is None or not all(isinstance(v, dict) for v in got.values()):
        raise ValueError(f"{path}: not an outcomes document (an object with 'instructions' and 'runs' objects)")
    return got


def save(doc: Doc, path: Path) -> None:
    """Write the document atomically (a killed run leaves the previous one whole)."""
    from vln3d.atomic import write_bytes

    path.parent.mkdir(parents=True, exist_ok=True)
    write_bytes(path, (json.dumps(doc, indent=0, sort_keys=True) + "\n").encode(), durable=False)


def record(doc: Doc, run: str, split: str, scores: dict) -> None:
    """Record a run's per-instruction ``scores`` (instr_id -> an object with ``sr`` and ``spl``)
    on ``split``. The split's instructions must be those already recorded; a run recorded before
    whose outcomes now differ (its unit was recomputed and did not reproduce) is reported and
    replaced by what the store holds now."""
    ids = sorted(scores)
    known = doc["instructions"].setdefault(split, ids)
    if known != ids:
        raise ValueError(f"{run}, {split}: scored {len(ids)} instructions, the recorded runs {len(known)} "
                         f"({len(set(ids) ^ set(known))} not in both): they cannot be paired")
    solved = {i: round(float(s.spl), 4) for i, s in scores.items() if s.sr}
    before = doc["runs"].get(run, {}).get(split)
    if before is not None and before != solved:
        print(f"{run}, {split}: the recomputed run differs from its recorded outcomes "
              f"({len(before)} solved before, {len(solved)} now); keeping the new ones", file=sys.stderr)
    doc["runs"].setdefault(run, {})[split] = solved


def has(doc: Doc, run: str, split: str) -> bool:
    return split in doc["runs"].get(run, {})


def paired(doc: Doc, a: str, b: str, split: str) -> dict[str, Any]:
    """Run ``a`` against run ``b`` on ``split``: exact McNemar on the instructions one solves and
    the other does not, the SR difference a - b and the SPL difference, each with its 95 % interval."""
    ids = doc["instructions"][split]
    sa, sb = doc["runs"][a][split], doc["runs"][b][split]
    spl_a, spl_b = ({i: s.get(i, 0.0) for i in ids} for s in (sa, sb))
    out = mcnemar({i: i in sa for i in ids}, {i: i in sb for i in ids})
    mean, lo, hi = paired_difference(spl_a, spl_b)
    return {**out, "spl_difference": mean, "spl_ci95": [lo, hi]}
