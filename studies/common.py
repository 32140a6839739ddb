"""What the study scripts share: run one stage of a config (with --set overrides) through the
pipeline on a store, read a unit's metrics back, and the common command-line options."""

from __future__ import annotations

import argparse
from pathlib import Path

from vln3d.config import apply_overrides, load_config
from vln3d.pipeline import Engine, run
from vln3d.pipeline.read import outputs, unit_record

ROOT = Path(__file__).resolve().parents[1]


def engine(config: str, overrides: list[str], store: Path, manifests: Path) -> Engine:
    """An engine for ``configs/<config>`` plus overrides, on ``store`` with its own manifests."""
    cfg = apply_overrides(load_config(str(ROOT / "configs" / config)), overrides)
    return Engine.from_config(cfg, store=str(store), manifests=str(manifests))


def run_stage(name: str, eng: Engine, stage: str) -> dict:
    """Bring ``stage`` up to date (cached units are read back) and return its metrics."""
    report = run(eng, stages=[stage])
    if report.failures:
        raise SystemExit(f"{name}: {report.failures}")
    return metrics(eng, stage)


def metrics(eng: Engine, stage: str) -> dict:
    """The ``metrics`` output of a per-all stage's unit, from the engine's manifests."""
    return outputs(eng, f"{stage}@*")["metrics"]


def unit_seconds(eng: Engine, stage: str) -> float:
    """How long the per-all unit took when it was computed (from its run record, so a cached
    rerun of the study reports the same figure)."""
    _, rec = unit_record(eng, f"{stage}@*")
    return round(float(rec["timing"]["seconds"]), 1)


def learned_segmenter(store: Path) -> Path:
    """The learned segmenter of configs/segmenter.yaml (trained if its unit is not cached: about
    45 minutes here), exported once per unit key to ``<store>/models/segmenter-<key12>``, the
    folder ``segment.segmenter: hf`` loads."""
    from vln3d.models.seg_training import export_pretrained

    eng = engine("segmenter.yaml", [], store, ROOT / "manifests" / "segmenter")
    run_stage("segmenter", eng, "train_segmenter")
    _, rec = unit_record(eng, "train_segmenter@*")
    folder = store / "models" / f"segmenter-{rec['key'].split(':')[1][:12]}"
    if not (folder / "config.json").is_file():
        out = outputs(eng, "train_segmenter@*")
        folder.parent.mkdir(parents=True, exist_ok=True)
        export_pretrained(out["config"], Path(out["weights"]), folder)
    return folder


def learned_labels(store: Path) -> list[str]:
    """The overrides that make a config's segment stage run the learned segmenter."""
    return ["segment.segmenter=hf", f"segment.model_dir={learned_segmenter(store)}"]


def parser(doc: str) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=doc.split("\n", 1)[0])
    ap.add_argument("--store", type=Path, default=ROOT / "store")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results")
    return ap
