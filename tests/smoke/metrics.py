"""The smoke run's training metrics against tests/smoke/metrics.json, within stated tolerances.

Float training (pretrain, train_navigator) is deterministic on one machine but its bits may
differ on another CPU, so its manifests say ``machine-dependent`` where digests would be; what
it learned must still agree. Each metric has an absolute tolerance in metrics.json (with the
largest difference measured when CI forces other kernels, in ``observed``).

    python tests/smoke/metrics.py --store STORE [--config configs/smoke.yaml] [--write]

``--write`` records the store's values as the new reference (keeps the tolerances).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from vln3d.config import load_config
from vln3d.errors import Vln3dError
from vln3d.pipeline.engine import Engine
from vln3d.pipeline.read import outputs

REFERENCE = Path(__file__).with_name("metrics.json")
NAV_METRICS = ("sr", "spl", "osr", "ne", "tl", "ndtw")


def collect(engine: Engine) -> dict[str, float]:
    """Flat ``stage.split.metric`` -> value of the smoke run's two training stages."""
    out: dict[str, float] = {}
    m = outputs(engine, "pretrain@*")["metrics"]
    out["pretrain.loss_final"] = m["curve"][-1]["loss"]
    for split, vals in sorted(m["final"].items()):
        for k in ("acc", "bacc"):
            out[f"pretrain.{split}.{k}"] = vals[k]
    m = outputs(engine, "train_navigator@*")["metrics"]
    for split, vals in sorted(m["final"].items()):
        for k in NAV_METRICS:
            out[f"train_navigator.{split}.{k}"] = vals[k]
    return out


def compare(got: dict[str, float], ref: dict) -> list[str]:
    """One line per metric outside its tolerance, missing, or new."""
    bad = []
    for name in sorted(set(got) | set(ref["values"])):
        if name not in got or name not in ref["values"]:
            bad.append(f"{name}: {'missing from this run' if name not in got else 'not in the reference'}")
            continue
        tol = ref["tolerance"].get(name.rsplit(".", 1)[-1])
        if tol is None:
            bad.append(f"{name}: no tolerance for '{name.rsplit('.', 1)[-1]}' in {REFERENCE.name}")
            continue
        diff = abs(got[name] - ref["values"][name])
        if diff > tol:
            bad.append(f"{name}: {got[name]} vs reference {ref['values'][name]} (|diff| {diff:.4g} > {tol})")
    return bad


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--store", required=True)
    ap.add_argument("--config", default="configs/smoke.yaml")
    ap.add_argument("--write", action="store_true", help="make this store's values the reference")
    args = ap.parse_args(argv)
    try:
        engine = Engine.from_config(load_config(args.config), store=args.store)
        got = collect(engine)
    except Vln3dError as e:
        print(f"smoke metrics: {e}", file=sys.stderr)
        return 2
    ref = json.loads(REFERENCE.read_text())
    if args.write:
        ref["values"] = got
        REFERENCE.write_text(json.dumps(ref, indent=1, sort_keys=True) + "\n")
        print(f"smoke metrics: wrote {len(got)} values to {REFERENCE}")
        return 0
    bad = compare(got, ref)
    for line in bad:
        print(f"smoke metrics: {line}", file=sys.stderr)
    if bad:
        return 1
    print(f"smoke metrics: {len(got)} within tolerance of {REFERENCE.name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
