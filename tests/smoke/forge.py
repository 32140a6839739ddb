"""Forge the smoke store's train_navigator record: its metrics say SR 0.99 (a real, hashed object).

    python tests/smoke/forge.py --store STORE

What a user who edits a result by hand, or a damaged writer, leaves behind: every object hashes
to its name and the record's key is right, so only recomputing the unit can tell.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from vln3d.store.objects import ObjectStore
from vln3d.store.records import RecordStore


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--store", required=True)
    root = Path(ap.parse_args().store)
    objects, records = ObjectStore(root), RecordStore(root)
    rec = next(r for r in records.iter_records() if r["stage"] == "train_navigator")
    meta = rec["outputs"]["metrics"]
    doc = json.loads(objects.path(meta["digest"], "json").read_bytes())
    for split in doc["final"].values():
        split["sr"] = 0.99
    tmp = root / "forged.json"
    tmp.write_text(json.dumps(doc))
    digest = objects.put_file(tmp, "json")
    records.write({**rec, "outputs": {**rec["outputs"], "metrics": {**meta, "digest": digest,
                                                                   "bytes": objects.size(digest, "json")}}})
    print(f"forged {rec['stage']}@{rec['partition']}: metrics {meta['digest']} -> {digest}")


if __name__ == "__main__":
    main()
