"""Every benchmark still runs (at its tiny size, benchmarks/tiny.py): `make bench` cannot rot.
No timing is asserted: the figures of a tiny run mean nothing."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / "benchmarks"
sys.path.insert(0, str(BENCH))
from tiny import SKIPPED, TINY, run  # noqa: E402


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(TINY))
def test_the_benchmark_runs_at_its_tiny_size(name: str) -> None:
    ok, _, tail = run(name)
    assert ok, tail


def test_every_benchmark_is_run_tiny_or_skipped_with_a_reason() -> None:
    scripts = {p.name for p in BENCH.glob("*.py")} - {"tiny.py", "timing.py", "noop_stages.py"}  # helpers
    assert scripts == set(TINY) | set(SKIPPED), scripts ^ (set(TINY) | set(SKIPPED))
