"""The seven torch stages end to end on one device, against the same run on the CPU (baseline).

One synthetic scan (64 x 48 images, 8 episodes), tiny random models saved to a temp folder and
loaded through the real code paths (a 150-class SegFormer, a ResNet-18, a 2-layer BERT with a
vocabulary of the scan's words), the RGB pipeline with every stage's ``device`` set: segment
(learned), rgb_extract, pretrain, encode, encode_instructions, train_navigator (IL + A2C, both
branches fused as the paper does) and evaluate_navigator. Per stage: units, median seconds a unit
(run records), the device each record's ``runtime`` names. Tiny models: this checks that every
stage runs where it is told and records it, and shows fixed costs; it does not measure paper-size
throughput (benchmarks/navigator_paper.py, instructions.py, encoder.py, segment.py do).

    python benchmarks/devices_e2e.py [--device cuda]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "helpers"))

TORCH_STAGES = ("segment", "rgb_extract", "pretrain", "encode", "encode_instructions", "train_navigator",
                "evaluate_navigator")


def _models(root: Path, data: Path) -> dict[str, Path]:
    import torch
    from transformers import BertConfig, BertModel, BertTokenizerFast

    from tiny_models import tiny_segmenter
    from vln3d.models.resnet import ResNet

    torch.manual_seed(0)
    torch.save(ResNet("resnet18").state_dict(), root / "r18.pth")
    tiny_segmenter(root / "segmenter")
    words = sorted({w for f in (data / "r2r").glob("R2R_*.json") for e in json.loads(f.read_text())
                    for t in e["instructions"] for w in t.lower().replace(".", " . ").replace(",", " , ").split()})
    (root / "bert").mkdir()
    (root / "bert" / "vocab.txt").write_text("\n".join(["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", *words]) + "\n")
    BertTokenizerFast(str(root / "bert" / "vocab.txt")).save_pretrained(root / "bert")
    cfg = BertConfig(vocab_size=len(words) + 5, hidden_size=32, num_hidden_layers=2, num_attention_heads=2,
                     intermediate_size=64)
    BertModel(cfg).save_pretrained(root / "bert")
    return {"r18": root / "r18.pth", "segmenter": root / "segmenter", "bert": root / "bert"}


def _run(root: Path, data: Path, models: dict[str, Path], device: str) -> dict[str, dict]:
    from vln3d.config import Config, RunOptions
    from vln3d.pipeline import Engine, run
    from vln3d.stages import rgb_pipeline

    sections = {"segment": {"segmenter": "hf", "model_dir": str(models["segmenter"])},
                "pretrain": {"steps": 2, "eval_every": 2, "checkpoint_every": 2, "batch_size": 2,
                             "queries_per_viewpoint": 8, "encoder": {"widths": [8, 8, 8, 8, 8], "out_channels": 64},
                             "head": {"dim": 64, "heads": 4, "hidden": 32}},
                "rgb_extract": {"backbone": "resnet18", "weights": str(models["r18"]), "view_width": 40,
                                "view_height": 30, "input_size": 32},
                "encode_instructions": {"model_dir": str(models["bert"])},
                "train_navigator": {"visual": "f_sem+rgb", "fusion": "attention", "eval_splits": ["val_seen"],
                                    "model": {"hidden": 32, "heads": 2, "visual_dim": 64, "text_dim": 32},
                                    "schedule": {"iterations": 3, "batch_size": 4, "eval_every": 3,
                                                 "checkpoint_every": 3}},
                "evaluate_navigator": {"splits": ["val_seen"]}}
    for stage in TORCH_STAGES:
        sections.setdefault(stage, {})["device"] = device
    store = root / f"store-{device.replace(':', '')}"
    eng = Engine.from_config(Config(RunOptions(), sections, f"devices_e2e [{device}]"), pipeline=rgb_pipeline(),
                             store=str(store), manifests=str(store / "m"), data_root=str(data))
    report = run(eng, progress=False)
    if not report.ok:
        raise SystemExit(f"{device}: {report.failures}")
    out: dict[str, dict] = {}
    for p in sorted((store / "runs").glob("*/*.json")):
        rec = json.loads(p.read_text())
        if rec["stage"] in TORCH_STAGES:
            row = out.setdefault(rec["stage"], {"seconds": [], "devices": set()})
            row["seconds"].append(rec["timing"]["seconds"])
            row["devices"].add(rec.get("runtime", {}).get("device", "not recorded"))
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    from vln3d.data.synthetic.generate import SynthParams, generate

    root = Path(tempfile.mkdtemp(prefix="vln3d-devices-"))
    generate(root / "mp", SynthParams(scans=1, width=64, height=48, episodes_per_scan=8), progress=False)
    models = _models(root, root / "mp")
    devices = ["cpu"] if args.device == "cpu" else ["cpu", args.device]
    runs = {d: _run(root, root / "mp", models, d) for d in devices}
    head = " | ".join(f"{d} s / unit" for d in devices)
    print(f"| stage | units | {head} | vs cpu | recorded device |\n|---|---|" + "---|" * len(devices) + "---|---|")
    for stage in TORCH_STAGES:
        rows = [runs[d][stage] for d in devices]
        meds = [statistics.median(r["seconds"]) for r in rows]
        print(f"| {stage} | {len(rows[-1]['seconds'])} | " + " | ".join(f"{m:.3f}" for m in meds)
              + f" | {meds[-1] / meds[0]:.2f}x | {', '.join(sorted(rows[-1]['devices']))} |")


if __name__ == "__main__":
    main()
