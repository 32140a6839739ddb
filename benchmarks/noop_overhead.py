"""No-op overhead: the cost of deciding that nothing needs to run.

Six chained per-viewpoint stages of trivial work over N partitions (N = 100, 1,000, 10,000),
store populated once; then `pipeline run` again, which must do nothing. Timed in-process
(the Python API) and as the CLI (a fresh interpreter each time, as a user runs it). Baseline,
measured in the same run: `dvc repro` of the same DAG shape (6 foreach stages over 100 items,
each a trivial command with its deps and outs), also populated first.

    python benchmarks/noop_overhead.py [--sizes 100 1000 10000] [--repeats 5] [--no-dvc]

Prints medians, the ratio against DVC at N = 100 and the cost per unit for each N.
"""

from __future__ import annotations

import argparse
import itertools
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from vln3d.config import Config, RunOptions  # noqa: E402
from vln3d.pipeline import Engine, run  # noqa: E402

STAGES = 6


def engine(n: int, root: Path) -> Engine:
    cfg = Config(RunOptions(pipeline="noop_stages:PIPELINE"), {"dataset": {"viewpoints": n}})
    return Engine.from_config(cfg, store=str(root / "store"), manifests=str(root / "manifests"))


def timed(fn, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def bench_vln3d(n: int, repeats: int, root: Path) -> dict[str, float]:
    t0 = time.perf_counter()
    rep = run(engine(n, root), progress=False)
    populate = time.perf_counter() - t0
    assert rep.ok and sum(s.ran for s in rep.stages) == STAGES * n, rep.as_dict()

    def api() -> None:
        r = run(engine(n, root), progress=False)
        assert sum(s.ran for s in r.stages) == 0 and not r.manifests_changed

    cfg = root / "bench.yaml"
    cfg.write_text(f"run:\n  pipeline: noop_stages:PIPELINE\ndataset:\n  viewpoints: {n}\n")
    env = dict(os.environ, PYTHONPATH=str(HERE))
    cmd = [sys.executable, "-m", "vln3d", "run", "--quiet", "--json", "--config", str(cfg),
           "--store", str(root / "store"), "--manifests", str(root / "manifests")]

    def cli() -> None:
        subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL)

    return {"populate_s": populate, "api_s": statistics.median(timed(api, repeats)),
            "cli_s": statistics.median(timed(cli, repeats))}


def dvc_yaml(stages: int) -> str:
    lines = ["stages:"]
    for i in range(1, stages + 1):
        lines += [f"  s{i}:", "    foreach: ${items}", "    do:"]
        if i == 1:
            lines += ["      cmd: echo ${item} > out/s1/${item}.txt"]
        else:
            lines += [f"      cmd: cat out/s{i - 1}/${{item}}.txt > out/s{i}/${{item}}.txt",
                      "      deps:", f"        - out/s{i - 1}/${{item}}.txt"]
        lines += ["      outs:", f"        - out/s{i}/${{item}}.txt"]
    return "\n".join(lines) + "\n"


def bench_dvc(items: int, repeats: int, root: Path) -> dict[str, float]:
    dvc = shutil.which("dvc", path=str(Path(sys.executable).parent)) or shutil.which("dvc")
    if dvc is None:
        raise SystemExit("dvc is not installed: pip install -e '.[bench]' (or pass --no-dvc)")
    root.mkdir(parents=True, exist_ok=True)
    subprocess.run([dvc, "init", "--no-scm", "-q"], cwd=root, check=True)
    subprocess.run([dvc, "config", "core.analytics", "false"], cwd=root, check=True)
    (root / "params.yaml").write_text("items:\n" + "".join(f"  - v{i:04d}\n" for i in range(items)))
    (root / "dvc.yaml").write_text(dvc_yaml(STAGES))
    for i in range(1, STAGES + 1):
        (root / "out" / f"s{i}").mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    subprocess.run([dvc, "repro", "-q"], cwd=root, check=True, stdout=subprocess.DEVNULL)
    populate = time.perf_counter() - t0

    def noop() -> None:
        out = subprocess.run([dvc, "repro"], cwd=root, check=True, capture_output=True, text=True)
        assert "Running stage" not in out.stdout, out.stdout[:500]

    return {"populate_s": populate, "cli_s": statistics.median(timed(noop, repeats))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[100, 1000, 10000])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--dvc-items", type=int, default=100)
    ap.add_argument("--no-dvc", action="store_true")
    args = ap.parse_args()
    rows = {}
    with tempfile.TemporaryDirectory(prefix="vln3d-bench-") as tmp:
        for n in args.sizes:
            rows[n] = bench_vln3d(n, args.repeats, Path(tmp) / f"n{n}")
            print(f"vln3d N={n}: {rows[n]}", file=sys.stderr)
        dvc = None if args.no_dvc else bench_dvc(args.dvc_items, max(3, args.repeats // 2), Path(tmp) / "dvc")
        if dvc:
            print(f"dvc N={args.dvc_items}: {dvc}", file=sys.stderr)
    print(f"\nNo-op `pipeline run`, {STAGES} chained stages x N partitions; medians of {args.repeats}")
    print("| N | units | populate (s) | no-op API (s) | no-op CLI (s) | API us/unit | CLI vs dvc repro no-op |")
    print("|---|---|---|---|---|---|---|")
    for n, r in rows.items():
        ratio = f"{dvc['cli_s'] / r['cli_s']:.1f}x faster" if dvc and n == args.dvc_items else ""
        print(f"| {n:,} | {STAGES * n:,} | {r['populate_s']:.1f} | {r['api_s']:.3f} | {r['cli_s']:.3f} | "
              f"{1e6 * r['api_s'] / (STAGES * n):.1f} | {ratio} |")
    if dvc:
        print(f"| dvc repro, {args.dvc_items} items | {STAGES * args.dvc_items:,} | {dvc['populate_s']:.1f} | "
              f"| {dvc['cli_s']:.3f} | | baseline |")
    sizes = sorted(rows)
    for a, b in itertools.pairwise(sizes):
        print(f"growth N {a:,} -> {b:,} ({b / a:.0f}x units): API x{rows[b]['api_s'] / rows[a]['api_s']:.1f}, "
              f"CLI x{rows[b]['cli_s'] / rows[a]['cli_s']:.1f}")


if __name__ == "__main__":
    main()
