"""Every benchmark in seconds: the same code paths at tiny sizes, so `make bench` cannot rot.

    python benchmarks/tiny.py [NAME ...]      # all (or the named), each in a subprocess; exit 1 on any failure

tests/func/test_benchmarks.py runs it in CI (marked slow). The figures it prints mean nothing
(sizes of a smoke test); docs/benchmarks.md has the real ones, from `make bench`. Benchmarks that
compare against an old commit's code (bit_identity, face, navigator_paper's baseline) or that take
minutes by nature (scaling, remote, full_resolution) run their own small path or are skipped here
with the reason.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

TINY: dict[str, list[str]] = {
    "features.py": ["--tiny"],
    "instructions.py": ["--tiny", "--threads", "1", "--repeats", "1"],
    "navigator_paper.py": ["--tiny", "--threads", "1", "--baseline", ""],
    "noop_overhead.py": ["--sizes", "10", "--repeats", "1", "--no-dvc"],
    "raycast.py": ["--repeats", "1", "--width", "64", "--height", "48"],
    "voxelize.py": ["--repeats", "1", "--width", "160", "--height", "128"],
    "encoder.py": ["--repeats", "1", "--cells", "500", "--batch", "1", "--no-dense"],
    "segment.py": ["--resolution", "64x48", "--views", "2", "--batches", "1", "--repeats", "1"],
}
SKIPPED = {
    "navigator.py": "evaluates whole real R2R splits at any training size: about 3 minutes (make bench)",
    "image_io.py": "decodes 1280 x 1024 JPEG / PNG, the size it measures: about 1 minute (make bench)",
    "devices_e2e.py": "the seven torch stages end to end: about 1 minute, and tests/func/test_devices.py runs them",
    "bit_identity.py": "runs ac248c6's code in a worktree for about 4 minutes (make bench)",
    "face.py": "times the commands against f4eb153's code in a git worktree (make bench)",
    "scaling.py": "4 scans at 640 x 512 under several executors: about 40 minutes (make bench)",
    "remote.py": "the demo, pushed and pulled through a folder and moto's S3: about 10 minutes (make bench)",
    "full_resolution.py": "one scan at 1280 x 1024: about 25 minutes, run on its own",
}


def run(name: str, timeout: float = 300.0) -> tuple[bool, float, str]:
    """(ok, seconds, the last lines of its output) of one benchmark at its tiny size."""
    t0 = time.perf_counter()
    try:
        p = subprocess.run([sys.executable, str(HERE / name), *TINY[name]], capture_output=True, text=True,
                           timeout=timeout, cwd=HERE.parent)
    except subprocess.TimeoutExpired:
        return False, time.perf_counter() - t0, f"timed out after {timeout:.0f} s"
    tail = "\n".join((p.stdout + p.stderr).strip().splitlines()[-6:])
    return p.returncode == 0, time.perf_counter() - t0, tail


def main(argv: list[str]) -> int:
    names = argv or sorted(TINY)
    unknown = [n for n in names if n not in TINY]
    if unknown:
        print(f"no tiny size for {unknown}: {', '.join(sorted(TINY))}; skipped: {', '.join(sorted(SKIPPED))}")
        return 2
    failed = []
    for name in names:
        ok, seconds, tail = run(name)
        print(f"{'ok  ' if ok else 'FAIL'} {name:<22} {seconds:6.1f} s")
        if not ok:
            failed.append(name)
            print("     " + tail.replace("\n", "\n     "))
    for name, why in sorted(SKIPPED.items()):
        print(f"skip {name:<22} {why}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
