"""R2R annotations (``R2R_<split>.json``), validated on load, and the official submission format.

An episode is ``{distance, scan, path_id, path[], heading, instructions[]}``; the test split has
no ``distance`` and its ``path`` holds only the start. Instruction ids are ``<path_id>_<k>``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vln3d.data.jsonfile import finite_number, read_json
from vln3d.errors import DataError
from vln3d.ids import check_id

SPLITS = ("train", "val_seen", "val_unseen", "test")


@dataclass(frozen=True)
class Episode:
    """One R2R path with its instructions."""

    path_id: int
    scan: str
    path: tuple[str, ...]
    heading: float
    instructions: tuple[str, ...]
    distance: float | None = None

    def instr_ids(self) -> list[str]:
        return [f"{self.path_id}_{k}" for k in range(len(self.instructions))]

    def to_json(self) -> dict[str, Any]:
        d: dict[str, Any] = {"scan": self.scan, "path_id": self.path_id, "path": list(self.path),
                             "heading": self.heading, "instructions": list(self.instructions)}
        if self.distance is not None:
            d["distance"] = self.distance
        return d


def parse_episodes(data: Any, where: str) -> list[Episode]:
    """Validate the R2R schema; each error names ``where`` and the entry's path_id."""
    if not isinstance(data, list):
        raise DataError(f"{where}: expected a JSON list of episodes")
    out, seen = [], set()
    for i, item in enumerate(data):
        at = f"{where}: entry {i}"
        if not isinstance(item, dict):
            raise DataError(f"{at}: expected an object")
        for k in ("scan", "path_id", "path", "heading", "instructions"):
            if k not in item:
                raise DataError(f"{at}: missing key {k!r}")
        at = f"{where}: path_id {item['path_id']}"
        if not isinstance(item["path_id"], int) or isinstance(item["path_id"], bool):
            raise DataError(f"{at}: 'path_id' must be an integer")
        if item["path_id"] in seen:
            raise DataError(f"{at}: duplicate path_id")
        seen.add(item["path_id"])
        try:
            check_id("scan", item["scan"])
            path = tuple(check_id("viewpoint", v) for v in item["path"])
        except (ValueError, TypeError) as e:
            raise DataError(f"{at}: {e}") from None
        if not path:
            raise DataError(f"{at}: empty path")
        instr = item["instructions"]
        if not (isinstance(instr, list) and instr and all(isinstance(s, str) and s.strip() for s in instr)):
            raise DataError(f"{at}: 'instructions' must be a non-empty list of non-empty strings")
        if not finite_number(item["heading"]):
            raise DataError(f"{at}: 'heading' must be a finite number (radians)")
        dist = item.get("distance")
        if dist is not None and not finite_number(dist):
            raise DataError(f"{at}: 'distance' must be a finite number (metres)")
        out.append(Episode(item["path_id"], item["scan"], path, float(item["heading"]), tuple(instr),
                           None if dist is None else float(dist)))
    return out


def load_episodes(path: Path) -> list[Episode]:
    """Read one R2R JSON file."""
    return parse_episodes(read_json(path, f"R2R annotations {path} do not exist"), str(path))


def split_path(r2r_dir: Path, split: str) -> Path:
    return Path(r2r_dir) / f"R2R_{split}.json"


def load_split(r2r_dir: Path, split: str) -> list[Episode]:
    """``<r2r_dir>/R2R_<split>.json``."""
    return load_episodes(split_path(r2r_dir, split))


def save_episodes(path: Path, episodes: list[Episode]) -> None:
    Path(path).write_text(json.dumps([e.to_json() for e in episodes], indent=1) + "\n")
