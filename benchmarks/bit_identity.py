"""Every torch stage's CPU outputs, this code against a baseline commit's, bit for bit.

One small synthetic scan with tiny random models (a 150-class SegFormer, a ResNet-18); the RGB
pipeline's seven torch stages in eleven settings (3D; RGB; both fused by logits; RGB* and 3D + RGB*
distilled from the 3D run's export; the paper's attention fusion; token positions off; IL per
episode with the after-move bootstrap; the no-vision agent on the paper pipeline; the learned
segmenter up to F_sem), then the smoke config. Each code runs in its own process over its own
store on this machine; the baseline is ``git archive <baseline> src`` (default ac248c6, the code
before issue 27). Compared: the output digests of every unit, and the smoke store's full lock
files (every digest, machine-dependent ones included) but for their ``code`` lines. Units whose
key changed on purpose are listed apart. Exit 1 on any other difference.

    python benchmarks/bit_identity.py [--baseline ac248c6]     # about 4 minutes here
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# what changes on purpose: the RGB branch's view angles no longer follow positions (issue 27), so
# "nopos" trains and evaluates another unit; the paper pipeline's instruction cache is ragged, a
# stage version of its own, so this code has an encode_instructions unit the baseline lacks
ON_PURPOSE = ("nopos:",)
ONLY_OURS = ("encode_instructions@",)


def child(out: Path) -> None:
    """Run the settings with the code on PYTHONPATH; write {entry: {output: digest}} and the
    smoke store's lock files to ``out``."""
    import torch

    sys.path[:0] = [str(REPO / "tests" / "helpers"), str(REPO / "tests" / "func")]
    from test_navigation_pipeline import TINY_NAV, TINY_PRETRAIN

    from tiny_models import tiny_segmenter
    from vln3d.config import Config, RunOptions, load_config
    from vln3d.data.synthetic.generate import SynthParams, generate
    from vln3d.models.resnet import ResNet
    from vln3d.pipeline import Engine, run
    from vln3d.pipeline.read import outputs, unit_record
    from vln3d.stages import paper_pipeline, rgb_pipeline

    root = out / "w"
    generate(root / "mp", SynthParams(scans=1, width=48, height=40, episodes_per_scan=8), progress=False)
    torch.manual_seed(0)
    torch.save(ResNet("resnet18").state_dict(), root / "r18.pth")
    tiny_segmenter(root / "seg")
    pretrain, nav = TINY_PRETRAIN, TINY_NAV  # the tests' tiny sizes
    extract = {"backbone": "resnet18", "weights": str(root / "r18.pth"), "view_width": 40, "view_height": 30,
               "input_size": 32}
    found: dict[str, dict] = {}

    def engine(name: str, over: dict, pipeline, extra: dict | None = None) -> Engine:
        sec = {"pretrain": pretrain, "train_navigator": {**nav, **over}, **(extra or {})}
        if "rgb_extract" in pipeline.by_name:
            sec["rgb_extract"] = extract
        return Engine.from_config(Config(RunOptions(), sec, name), pipeline=pipeline, store=str(out / "store"),
                                  manifests=str(out / "m" / name), data_root=str(root / "mp"))

    def record(name: str, eng: Engine, stages: list[str]) -> None:
        rep = run(eng, stages=stages, progress=False)
        if not rep.ok:
            raise SystemExit(f"{name}: {rep.failures}")
        for stage in stages:
            _, rec = unit_record(eng, f"{stage}@*")
            found[f"{name}:{stage}"] = {k: v["digest"] for k, v in rec["outputs"].items()}

    both = ["train_navigator", "evaluate_navigator"]
    three_d = engine("3d", {"visual": "f_sem"}, rgb_pipeline())
    record("3d", three_d, both)
    teacher = out / "3d.safetensors"
    teacher.write_bytes(Path(outputs(three_d, "train_navigator@*")["weights"]).read_bytes())
    star = {**nav["schedule"], "distill_iterations": 2}
    for name, over in {"rgb": {"visual": "rgb"}, "fused": {"visual": "f_sem+rgb"},
                       "rgbstar": {"visual": "rgb", "init_weights": str(teacher), "schedule": star},
                       "fusedstar": {"visual": "f_sem+rgb", "init_weights": str(teacher), "schedule": star},
                       "shared": {"visual": "f_sem+rgb", "fusion": "attention", "init_weights": str(teacher),
                                  "schedule": star},
                       "nopos": {"visual": "f_sem+rgb", "model": {**nav["model"], "positions": False}},
                       "after_move": {"visual": "f_sem", "rl": {"bootstrap": "after_move"},
                                      "schedule": {**nav["schedule"], "il_norm": "episode"}}}.items():
        record(name, engine(name, over, rgb_pipeline()), both)
    record("blind", engine("blind", {"visual": "none"}, paper_pipeline()), both)
    hf = engine("hf", {"visual": "f_sem"}, rgb_pipeline(), {"segment": {"segmenter": "hf",
                                                                          "model_dir": str(root / "seg")}})
    if not run(hf, stages=["encode"], progress=False).ok:
        raise SystemExit("hf: the learned segmenter's run failed")
    for p in sorted((out / "store" / "runs").glob("*/*.json")):
        rec = json.loads(p.read_text())
        if rec["stage"] in ("pretrain", "encode", "encode_instructions", "rgb_extract", "rgb_features", "segment"):
            found[f"{rec['stage']}@{rec['partition']}:{rec['key'][:16]}"] = {
                k: v["digest"] for k, v in rec["outputs"].items()}
    smoke = Engine.from_config(load_config(REPO / "configs" / "smoke.yaml"), store=str(out / "smoke"),
                               manifests=str(out / "smoke-m"))
    if not run(smoke, progress=False).ok:
        raise SystemExit("the smoke config's run failed")
    locks = {}
    for p in sorted((out / "smoke" / "manifests").rglob("*.lock.json")):
        lines = [ln for ln in p.read_text().splitlines() if '"code":' not in ln]
        locks[str(p.relative_to(out / "smoke" / "manifests")).split("/", 1)[1]] = lines
    (out / "digests.json").write_text(json.dumps({"units": found, "smoke": locks}, sort_keys=True))


def _run(src: Path, out: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": str(src), "VLN3D_QUIET": "1"}
    done = subprocess.run([sys.executable, __file__, "--child", str(out)], env=env, capture_output=True, text=True)
    if done.returncode:
        raise SystemExit(f"{src}: the run failed:\n{done.stderr[-3000:]}")
    return json.loads((out / "digests.json").read_text())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--baseline", default="ac248c6")
    ap.add_argument("--child", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        return child(args.child)
    sys.path.insert(0, str(Path(__file__).parent))
    from navigator_paper import _baseline_src

    base_src = _baseline_src(args.baseline)
    if base_src is None:
        raise SystemExit(1)
    tmp = Path(tempfile.mkdtemp(prefix="vln3d-identity-"))
    base, ours = _run(base_src, tmp / "base"), _run(REPO / "src", tmp / "ours")
    same, purpose, differ = [], [], []
    for k in sorted(set(base["units"]) | set(ours["units"])):
        if base["units"].get(k) == ours["units"].get(k):
            same.append(k)
        elif k.startswith(ON_PURPOSE) or (k not in base["units"] and k.startswith(ONLY_OURS)):
            purpose.append(k)  # another unit (a key of its own), not another result
        else:
            differ.append(k)
    smoke_differ = [f for f in sorted(set(base["smoke"]) | set(ours["smoke"]))
                    if base["smoke"].get(f) != ours["smoke"].get(f)]
    print(f"against {args.baseline}'s code on this machine: {len(same)} units with every output digest the same, "
          f"{len(purpose)} changed on purpose ({', '.join(purpose) or 'none'}), "
          f"{len(differ)} different: {', '.join(differ) or 'none'}")
    print(f"the smoke store's full lock files, code lines left out: {len(base['smoke']) - len(smoke_differ)} of "
          f"{len(base['smoke'])} the same; different: {', '.join(smoke_differ) or 'none'}")
    sys.exit(1 if differ or smoke_differ else 0)


if __name__ == "__main__":
    main()
