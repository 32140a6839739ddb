"""Real, public data for the tests: the full files when present, else the committed sample.

One setting: ``VLN3D_TEST_DATA`` names a folder laid out like ``../shared/data`` (``r2r/``,
``matterport/connectivity/``, ``matterport/sample/``) or as ``pipeline download r2r --out DIR``
writes it (``r2r/``, ``connectivity/``). Unset, ``../shared/data`` next to the clone is used when
it exists. Without either, tests run on tests/data/real_sample (four scans' graphs and their
R2R episodes), and those that need the full files skip with the reason below.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SAMPLE_ROOT = REPO / "tests" / "data" / "real_sample"
FULL_ROOT = Path(os.environ.get("VLN3D_TEST_DATA") or REPO.parent / "shared" / "data")
HOW = ("set VLN3D_TEST_DATA to a folder with the public R2R and connectivity files "
       "(`pipeline download r2r --out DIR`, docs/data.md), or run next to ../shared/data")


@dataclass(frozen=True)
class RealData:
    """Where the R2R files and the connectivity graphs are; ``full``: the whole release."""

    r2r: Path
    connectivity: Path
    full: bool


def _full() -> RealData | None:
    conn = FULL_ROOT / "matterport" / "connectivity"
    if not conn.is_dir():
        conn = FULL_ROOT / "connectivity"
    if (FULL_ROOT / "r2r" / "R2R_val_unseen.json").is_file() and conn.is_dir():
        return RealData(FULL_ROOT / "r2r", conn, True)
    return None


def real_data() -> RealData:
    """The full data when present, else the committed sample."""
    return _full() or RealData(SAMPLE_ROOT / "r2r", SAMPLE_ROOT / "connectivity", False)


def full_data() -> RealData:
    """The full data, or skip the test saying how to get it."""
    data = _full()
    if data is None:
        pytest.skip(f"needs the full R2R release: {HOW}")
    return data


def full_root(*parts: str) -> Path:
    """A path under the full data folder (``matterport/sample/...``), or skip the test."""
    path = FULL_ROOT.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"needs {'/'.join(parts)} of the shared test data: {HOW}")
    return path
