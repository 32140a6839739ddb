"""How fast the face answers: `pipeline status`, `dag` and `--help` on the demo store (and, with
``--run``, a no-op `pipeline run` of the demo), each in a fresh interpreter (what a user types),
this checkout against a baseline commit, same run.

The baseline is another commit's `src/` (a git worktree; default f4eb153, the code before each
command imported only what it needs: issue 30, item 11; 2a267f3 is the one before the stages'
configs left the torch modules), run on the same store with the same config. Prints medians of
``--repeats`` wall times per command and the ratio baseline / now, and which heavy modules each
side loaded.

Python's bytecode cache is what a user's interpreter has: ``--bytecode cached`` (the default)
clears ``PYTHONDONTWRITEBYTECODE`` and warms each side once, so every timed call reads ``.pyc``
files; ``--bytecode none`` keeps the environment's setting (a machine that sets it, as this
project's CI machines do, compiles every module on every call).

    python benchmarks/face.py [--store store] [--manifests manifests] [--baseline f4eb153] [--repeats 5]
                              [--bytecode cached|none] [--run]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
HEAVY = ("torch", "open3d", "transformers", "numba", "scipy", "numpy", "mcap")
PROBE = """
import contextlib, io, sys
from vln3d.cli import main
with contextlib.redirect_stdout(io.StringIO()):
    try:
        main(sys.argv[2:])
    except SystemExit:
        pass
print(",".join(m for m in sys.argv[1].split(",") if m in sys.modules))
"""


def timed(src: Path, args: list[str], bytecode: str = "cached") -> tuple[float, str]:
    env = {**os.environ, "PYTHONPATH": str(src)}
    if bytecode == "cached":
        env.pop("PYTHONDONTWRITEBYTECODE", None)
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", PROBE, ",".join(HEAVY), *args], cwd=REPO, env=env,
                       capture_output=True, text=True, check=True)
    return time.perf_counter() - t0, r.stdout.strip().splitlines()[-1] if r.stdout.strip() else ""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--store", default="store")
    ap.add_argument("--manifests", default="manifests")
    ap.add_argument("--baseline", default="f4eb153")
    ap.add_argument("--bytecode", choices=("cached", "none"), default="cached",
                    help="cached: as a user's Python (.pyc written once, then read); none: as the environment says")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--run", action="store_true", help="also time a no-op `pipeline run` of the demo: each side on "
                    "a demo store its own code built (the baseline's is built first, a few minutes)")
    args = ap.parse_args()
    commands = {"status": ["status", "--store", args.store, "--manifests", args.manifests], "dag": ["dag"],
                "--help": ["--help"]}
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "base"
        subprocess.run(["git", "worktree", "add", "--detach", str(base), args.baseline], cwd=REPO, check=True,
                       capture_output=True)
        try:
            sides = {"baseline": base / "src", "now": REPO / "src"}
            per_side: dict[str, dict[str, list[str]]] = {}
            if args.run:  # a store made by other code is not fresh for this code: each side runs on its own
                own = ["run", "--quiet", "--store", str(Path(tmp) / "base-store"), "--manifests",
                       str(Path(tmp) / "base-manifests")]
                timed(sides["baseline"], own, args.bytecode)
                commands["run (no-op)"] = ["run", "--quiet", "--store", args.store, "--manifests", args.manifests]
                per_side["run (no-op)"] = {"baseline": own}
            out: dict[str, dict] = {}
            for name, cmd in commands.items():
                times: dict[str, list[float]] = {s: [] for s in sides}
                loaded: dict[str, str] = {}
                for side, src in sides.items():  # a warm-up: the .pyc files written (--bytecode cached), disk caches
                    timed(src, per_side.get(name, {}).get(side, cmd), args.bytecode)
                for _ in range(args.repeats):  # interleaved, so drift hits both sides alike
                    for side, src in sides.items():
                        t, loaded[side] = timed(src, per_side.get(name, {}).get(side, cmd), args.bytecode)
                        times[side].append(t)
                med = {s: statistics.median(v) for s, v in times.items()}
                out[name] = {"median_s": {s: round(v, 3) for s, v in med.items()}, "loaded": loaded,
                             "speedup": round(med["baseline"] / med["now"], 2)}
                print(f"{name:<12} baseline {args.baseline} {med['baseline']:.2f} s [{loaded['baseline']}]   "
                      f"now {med['now']:.2f} s [{loaded['now']}]   {med['baseline'] / med['now']:.2f}x")
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(base)], cwd=REPO, capture_output=True)
    print(json.dumps({"bytecode": args.bytecode, "commands": out}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
