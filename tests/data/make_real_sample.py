"""Rebuild tests/data/real_sample/ from a full copy of the public R2R + connectivity files.

    python tests/data/make_real_sample.py --full ../shared/data

The sample: four scans' connectivity graphs (the smallest that give every split an episode),
their R2R episodes (train, val_seen, val_unseen), and the shortest-path agent's val_unseen
submission for those episodes. Files keep the originals' JSON layout (one line each).
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

SCANS = ("8WUmhLawc2A", "8194nk5LbLH", "GdvgFV5R1Z5", "gZ6f7yhEvPG")
SPLITS = ("train", "val_seen", "val_unseen")
OUT = Path(__file__).with_name("real_sample")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--full", type=Path, required=True, help="folder with r2r/ and matterport/connectivity/")
    full = ap.parse_args().full
    (OUT / "connectivity").mkdir(parents=True, exist_ok=True)
    (OUT / "r2r" / "reference").mkdir(parents=True, exist_ok=True)
    for scan in SCANS:
        name = f"{scan}_connectivity.json"
        shutil.copyfile(full / "matterport" / "connectivity" / name, OUT / "connectivity" / name)
    (OUT / "connectivity" / "scans.txt").write_text("".join(s + "\n" for s in sorted(SCANS)))
    ids = set()
    for split in SPLITS:
        eps = [e for e in json.loads((full / "r2r" / f"R2R_{split}.json").read_text()) if e["scan"] in SCANS]
        (OUT / "r2r" / f"R2R_{split}.json").write_text(json.dumps(eps))
        if split == "val_unseen":
            ids = {f"{e['path_id']}_{k}" for e in eps for k in range(len(e["instructions"]))}
    sub = json.loads((full / "r2r" / "reference" / "val_unseen_shortest_agent.json").read_text())
    sub = [s for s in sub if s["instr_id"] in ids]
    (OUT / "r2r" / "reference" / "val_unseen_shortest_agent.json").write_text(json.dumps(sub))


if __name__ == "__main__":
    main()
